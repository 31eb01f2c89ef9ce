# Pore springs that broke during one frame, batched. Published by edem_node on
# /edem/spring_breaks (reliable, keep_all) for every frame with at least one break.
# M = count. Units SI, frame world.

std_msgs/Header header          # stamp: simulation time of the frame; frame_id: world
uint64 frame                    # frame index

uint8 CAUSE_STRETCH = 1         # relative displacement |dx| exceeded the distance threshold
uint8 CAUSE_ROTATION = 2        # relative rotation exceeded the orientation threshold
uint8 CAUSE_ELEMENT_FRACTURE = 3  # an end element left EDEM (fractured into debris and dust)

uint32 count                    # M
float64[] times                 # M, s, simulation time of the substep in which it broke
uint32[] springs                # M, spring id (index into ElementGeometry spring arrays)
uint32[] elements_a             # M, first element of the pair
uint32[] elements_b             # M, second element of the pair
float32[] positions             # 3M, m, midpoint of the two centres at the break, world
float32[] stretches             # M, m, |dx|: change of relative position from the initial state
float32[] rotations             # M, rad, relative rotation angle of the two elements
float32[] energies              # M, J, spring energy k_p/2 |dx|^2 at the break
uint8[] causes                  # M, CAUSE_*
