# State of every EDEM element at one frame. Published by edem_node on
# /edem/element_states. Units SI, frame `world` (REP 103: z up, right-handed).
# N = count. Flat arrays; "3N" means x0 y0 z0 x1 y1 z1 ..., "4N" x0 y0 z0 w0 x1 ...
# Element i of every array describes the same element; ids[i] indexes the static
# ElementGeometry message.

std_msgs/Header header          # stamp: simulation time of this frame; frame_id: world
uint64 frame                    # frame index since the start of the run (0 = initial state)
uint32 count                    # N, number of elements in this message
uint32 spring_breaks_in_frame   # breaks published for this frame on /edem/spring_breaks (0 = no message)
uint32 fractures_in_frame       # fractures published for this frame on /edem/element_fractures (0 = no message)

uint32[] ids                    # N, element id (index into ElementGeometry arrays)
uint32[] object_ids             # N, id of the object (wall, ball, ...) the element belongs to
float32[] positions             # 3N, m, element centre in world
float32[] orientations          # 4N, unit quaternion x y z w, element frame -> world
float32[] linear_velocities     # 3N, m/s, world; or empty (edem_node publish_velocities false, the default)
float32[] angular_velocities    # 3N, rad/s, world axes; or empty, as linear_velocities
float32[] radii                 # N, m, sphere radius
uint8[] active                  # N, 1 = simulated by EDEM, 0 = fractured into debris/dust (left EDEM)
