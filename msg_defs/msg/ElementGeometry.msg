# Static geometry of all elements, published once by edem_node on
# /edem/element_geometry (reliable, transient_local: late joiners get it).
# It carries each element's Voronoi cell clipped to its object's surface (Sect. 3.4)
# and the pore-spring network, i.e. what debris_node (face count, face normals) and
# render_node (eq. 8 crack-free meshes) need.
# Units SI. "Element frame": axes of the element at t = 0 (identity orientation),
# origin at its centre; element rotation maps it to world.
# N = element_count, V = vertex count, F = face count, S = spring_count, O = object count.

std_msgs/Header header              # stamp: simulation time at publication; frame_id: world

uint32 element_count                # N
uint32[] object_ids                 # N, object of each element
float32[] radii                     # N, m
float32[] masses                    # N, kg
float32[] initial_positions         # 3N, m, centres at t = 0, world
float32[] cell_volumes              # N, m^3, volume of the clipped Voronoi cell

string[] object_names               # O, names as in the scene (index = object id)
string[] object_materials           # O, material preset name

# Cells as polygon meshes. Every element owns its own copy of its cell's vertices.
uint32[] cell_vertex_offsets        # N+1, element i owns vertices [off[i], off[i+1])
float32[] vertex_positions          # 3V, m, vertex offset from its owner's centre, owner frame
uint32[] cell_face_offsets          # N+1, element i owns faces [off[i], off[i+1])
uint32[] face_vertex_offsets        # F+1, face f uses face_vertex_indices[off[f]:off[f+1]]
uint32[] face_vertex_indices        # global vertex indices (into the 3V array), counter-clockwise seen from outside
float32[] face_normals              # 3F, unit outward normal, owner frame
int32[] face_neighbors              # F, element on the other side of the face, -1 = object surface
int32[] face_springs                # F, pore spring across the face, -1 = none

# Eq. (8): each vertex is shared by at most 4 elements (owner first).
uint32 NO_ELEMENT = 4294967295      # marker for an unused slot
uint32[] vertex_elements            # 4V, sharing elements, slot 0 = owner, NO_ELEMENT = unused
float32[] vertex_relative           # 12V, m, vertex offset from each sharing element's centre in that element's frame (3 per slot)

# Pore springs (Delaunay edges, Sect. 3.1.1)
uint32 spring_count                 # S
uint32[] spring_elements            # 2S, element pair (a0 b0 a1 b1 ...)
float32[] spring_rest_lengths       # S, m, centre distance at t = 0
