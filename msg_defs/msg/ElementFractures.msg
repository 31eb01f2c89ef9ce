# Elements that left EDEM during one frame because Bond's law gave a maximum
# fragment size R_max = (C_B / W_I)^2 below the element radius (Sect. 3.2, eqs. 3-4).
# Published by edem_node on /edem/element_fractures (reliable, keep_all). K = count.

std_msgs/Header header          # stamp: simulation time of the frame; frame_id: world
uint64 frame                    # frame index

uint32 count                    # K
float64[] times                 # K, s, simulation time of the fracture
uint32[] elements               # K, element id
uint32[] object_ids             # K
float32[] fracture_energies     # K, J, W_I of eq. (3)
float32[] specific_energies     # K, J/kg, W_I / element mass (what Bond's law takes, see README)
float32[] r_max                 # K, m, eq. (4)
float32[] r_dust                # K, m, dust size limit of the element's material
float32[] gs_modulus            # K, 1, Gaudin-Schuhmann modulus m of the element's material
float32[] masses                # K, kg
float32[] positions             # 3K, m, centre at fracture, world
float32[] velocities            # 3K, m/s, world
float32[] orientations          # 4K, quaternion x y z w at fracture
uint32[] face_counts            # K, faces of the element's Voronoi cell (= debris count N)
