# Dust density on a regular grid (Sect. 3.3, 4.3). Published by dust_node on /dust/grid.
# Cell (i, j, k) has centre origin + (i + 0.5, j + 0.5, k + 0.5) * cell_size; data is
# stored x fastest: index = i + nx * (j + ny * k).

std_msgs/Header header          # stamp: simulation time; frame_id: world
uint64 frame                    # frame index

float64[3] origin               # m, world position of the grid's min corner
float64 cell_size               # m, edge of a cubic cell
uint32[3] dims                  # nx ny nz

uint8 ENCODING_FLOAT32 = 0      # data = little-endian float32, kg/m^3
uint8 ENCODING_UINT8 = 1        # data = uint8 q, density = q * scale kg/m^3
uint8 ENCODING_FLOAT16 = 2      # data = little-endian IEEE half, kg/m^3
uint8 encoding
float32 scale                   # kg/m^3 per unit of q (ENCODING_UINT8 only)
uint8[] data                    # nx*ny*nz values in the encoding above

float64 total_mass              # kg, dust mass in the grid (sum of density * cell volume)
float64 max_divergence          # 1/s, max |div u| after the pressure projection this frame

# Fine detail (advected texture coordinates, ref. [21]): empty, or 3 * nx*ny*nz
# float16 values (u v w per cell, in cells, x fastest) the renderer samples noise with.
uint8[] detail
