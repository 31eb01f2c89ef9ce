# Dust injected by element fractures during one frame (Sect. 3.3, eqs. 6-7).
# Published by debris_node on /dust/sources (reliable, keep_all). K = count.

std_msgs/Header header          # stamp: simulation time; frame_id: world
uint64 frame                    # frame index

uint32 count                    # K
uint32[] source_elements        # K, fractured element
float32[] positions             # 3K, m, element centre, world
float32[] velocities            # 3K, m/s, element velocity, world
float32[] masses                # K, kg, dust mass = P * element mass
float32[] fractions             # K, 1, dust fraction P = (R_dust / R_max)^m
