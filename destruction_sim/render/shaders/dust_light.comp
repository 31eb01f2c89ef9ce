#version 450
// Self-shadowing of the dust: for every grid cell, the transmittance towards the (directional)
// light, by marching the density from the cell centre to the grid boundary.  Computed once per
// frame at grid resolution, so the view march pays one extra fetch per sample for it.
layout(local_size_x = 4, local_size_y = 4, local_size_z = 4) in;
layout(r32f, binding = 0) uniform writeonly image3D u_out;
uniform sampler3D u_density;
uniform ivec3 u_dims;
uniform vec3 u_light_dir;      // towards the light, unit, grid axes = world axes
uniform float u_sigma_cell;    // extinction per unit density over one cell length
uniform int u_steps;           // max steps (cells)

void main() {
    ivec3 c = ivec3(gl_GlobalInvocationID);
    if (any(greaterThanEqual(c, u_dims))) return;
    vec3 inv = 1.0 / vec3(u_dims);
    vec3 p = (vec3(c) + 0.5);              // in cells
    float tau = 0.0;
    // start half a cell out so the cell's own density counts half
    for (int i = 0; i < u_steps; ++i) {
        p += u_light_dir * (i == 0 ? 0.5 : 1.0);
        if (any(lessThan(p, vec3(0.0))) || any(greaterThan(p, vec3(u_dims)))) break;
        tau += texture(u_density, p * inv).r * (i == 0 ? 0.5 : 1.0);
    }
    imageStore(u_out, c, vec4(exp(-u_sigma_cell * tau)));
}
