# Live fine-debris particles at one frame (Sect. 3.2, 4.2). Published by debris_node
# on /debris/states. Point particles; size is for drawing (cell mesh scaled by R / 2r).
# D = count.

std_msgs/Header header          # stamp: simulation time; frame_id: world
uint64 frame                    # frame index (same as the ElementStates it follows)

uint32 count                    # D
uint32 dust_sources_in_frame    # sources published for this frame on /dust/sources (0 = no message)
uint64 spawned_total            # debris created since the start
uint64 retired_total            # resting debris removed to honour the live cap since the start
uint32[] ids                    # D, unique debris id
uint32[] source_elements        # D, element the debris came from (its cell is the mesh to draw)
float32[] positions             # 3D, m, world
float32[] velocities            # 3D, m/s, world
float32[] orientations          # 4D, quaternion x y z w (tumbling, drawing only)
float32[] sizes                 # D, m, debris size R of eq. (5)
float32[] masses                # D, kg
uint8[] sleeping                # D, 1 = at rest on the floor
