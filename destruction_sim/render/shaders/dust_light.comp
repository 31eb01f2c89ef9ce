#version 450
// Self-shadowing of the dust: for every grid cell, the transmittance towards the (directional)
// light, by marching the density from the cell centre to the grid boundary.  Computed once per
// frame at grid resolution, so the view march pays one extra fetch per sample for it.
layout(local_size_x = 4, local_size_y = 4, local_size_z = 4) in;
layout(r32f, binding = 0) uniform writeonly image3D u_out;
uniform sampler3D u_density;
uniform ivec3 u_dims;          // end (exclusive) of the light cells computed
uniform ivec3 u_base;          // first light cell computed (the others keep old values: never read)
uniform vec3 u_light_dir;      // towards the light, unit, grid axes = world axes
uniform float u_sigma_cell;    // extinction per unit density over one cell length
uniform int u_steps;           // max steps (light cells)
uniform int u_down;            // density cells per light cell (1 or 2)
uniform sampler3D u_occ;       // brick occupancy of the view march (1: the brick or a neighbour holds dust)
uniform int u_brick;           // density cells per brick edge
uniform int u_skip;            // 1: cells in empty bricks are not marched (the view march never reads them)
uniform vec3 u_box_lo;         // occupied box in density cells, widened by one cell: a sample
uniform vec3 u_box_hi;         // beyond it reads only empty cells (exactly 0)
uniform int u_clip;            // 1: stop the march past the box

void main() {
    ivec3 c = ivec3(gl_GlobalInvocationID) + u_base;
    if (any(greaterThanEqual(c, u_dims))) return;
    // u_dims: light grid; positions in density cells, steps of u_down cells
    vec3 fine = vec3(textureSize(u_density, 0));
    vec3 inv = 1.0 / fine;
    float st = float(u_down);
    vec3 p = (vec3(c) + 0.5) * st;
    // the view march reads this texture only where the trilinear density is > 0, i.e. within
    // 1 + u_down density cells of a dusty cell; an empty brick is farther than that (renderer checks
    // u_brick > 1 + u_down), so its value is never seen
    if (u_skip != 0 && texelFetch(u_occ, min(ivec3(p) / u_brick, textureSize(u_occ, 0) - 1), 0).r < 0.5) {
        imageStore(u_out, c, vec4(1.0));
        return;
    }
    float tau = 0.0;
    // past the box's far side along the light the ray never comes back into it: every sample
    // after that adds 0, so the march stops there with the same tau
    vec3 sgn = sign(u_light_dir);
    vec3 far = mix(u_box_lo, u_box_hi, greaterThan(u_light_dir, vec3(0.0)));
    // start half a cell out so the cell's own density counts half
    for (int i = 0; i < u_steps; ++i) {
        float h = (i == 0 ? 0.5 : 1.0) * st;
        p += u_light_dir * h;
        if (any(lessThan(p, vec3(0.0))) || any(greaterThan(p, fine))) break;
        if (u_clip != 0 && any(greaterThan(sgn * p, sgn * far))) break;
        tau += texture(u_density, p * inv).r * h;
    }
    imageStore(u_out, c, vec4(exp(-u_sigma_cell * tau)));
}
