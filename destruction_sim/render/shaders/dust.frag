#version 450
// Volumetric dust: ray march of the density grid from the eye, stopped at the opaque depth,
// single scattering of a directional light with self-shadowing (u_light_tr from dust_light.comp),
// a sky ambient term, and the advected-texture detail (Neyret-style, ref. [21] of the paper):
// a tiling noise sampled at the advected coordinates modulates the density.
// Output (L, T): premultiplied in-scattered radiance and view transmittance, blended ONE, SRC_ALPHA.
uniform sampler3D u_density;
uniform sampler3D u_light_tr;
uniform sampler3D u_detail0;
uniform sampler3D u_detail1;
uniform sampler3D u_noise;
uniform int u_detail_layers;      // 0, 1 or 2
uniform float u_detail_w0;
uniform float u_detail_w1;
uniform float u_detail_strength;
uniform float u_noise_period;     // cells per noise tile
uniform sampler2D u_depth;
uniform mat4 u_inv_vp;
uniform vec3 u_eye;
uniform vec3 u_grid_lo;
uniform vec3 u_grid_hi;
uniform vec3 u_box_lo;            // occupied part of the grid (rays are clipped to it)
uniform vec3 u_box_hi;
uniform int u_depth_scale;        // full-res pixels per dust pixel (1, 2 or 4): nearest of the footprint
uniform sampler3D u_occ;          // 1 where a brick (or a neighbour) holds dust: empty-space skip
uniform int u_brick;              // density cells per brick edge
uniform int u_skip;               // 1: jump over empty bricks (on the step lattice: same samples)
uniform float u_step;             // m
uniform int u_max_steps;
uniform float u_sigma;            // extinction per unit density, 1/m per (kg/m^3)
uniform vec3 u_albedo;
uniform vec3 u_light_dir;
uniform vec3 u_light_color;
uniform vec3 u_ambient;
uniform float u_g;                // Henyey-Greenstein asymmetry
in vec2 v_ndc;
layout(location = 0) out vec4 f_color;
layout(location = 1) out float f_depth;   // where the ray stopped (NDC depth 0..1), for the upsample

float hash12(vec2 p) {
    vec3 p3 = fract(vec3(p.xyx) * 0.1031);
    p3 += dot(p3, p3.yzx + 33.33);
    return fract((p3.x + p3.y) * p3.z);
}

void main() {
    vec4 a = u_inv_vp * vec4(v_ndc, -1.0, 1.0);
    vec4 b = u_inv_vp * vec4(v_ndc, 1.0, 1.0);
    vec3 dir = normalize(b.xyz / b.w - a.xyz / a.w);
    // slab test against the grid box
    vec3 inv = 1.0 / dir;
    vec3 t0 = (u_box_lo - u_eye) * inv, t1 = (u_box_hi - u_eye) * inv;
    vec3 tmin = min(t0, t1), tmax = max(t0, t1);
    float tn = max(max(max(tmin.x, tmin.y), tmin.z), 0.0);
    float tf = min(min(tmax.x, tmax.y), tmax.z);
    ivec2 base = ivec2(gl_FragCoord.xy) * u_depth_scale;
    ivec2 dmax = textureSize(u_depth, 0) - 1;
    float d = 1.0;
    for (int j = 0; j < u_depth_scale; ++j)
        for (int i = 0; i < u_depth_scale; ++i)
            d = min(d, texelFetch(u_depth, min(base + ivec2(i, j), dmax), 0).r);
    if (d < 1.0) {
        vec4 w = u_inv_vp * vec4(v_ndc, d * 2.0 - 1.0, 1.0);
        tf = min(tf, dot(w.xyz / w.w - u_eye, dir));
    }
    f_depth = d;
    if (tf <= tn) { f_color = vec4(0.0, 0.0, 0.0, 1.0); return; }
    vec3 size = u_grid_hi - u_grid_lo;
    vec3 dims = vec3(textureSize(u_density, 0));
    float cosang = dot(dir, u_light_dir);
    float g2 = u_g * u_g;
    float phase = (1.0 - g2) / (12.566371 * pow(1.0 + g2 - 2.0 * u_g * cosang, 1.5));
    vec3 L = vec3(0.0);
    float T = 1.0;
    float t = tn + u_step * hash12(gl_FragCoord.xy);
    vec3 h = size / dims;
    ivec3 nb = textureSize(u_occ, 0);
    for (int i = 0; i < u_max_steps && t < tf; ++i) {
        vec3 p = u_eye + dir * t;
        vec3 uvw = (p - u_grid_lo) / size;
        if (u_skip != 0) {
            ivec3 b = clamp(ivec3(floor(uvw * dims / float(u_brick))), ivec3(0), nb - 1);
            if (texelFetch(u_occ, b, 0).r < 0.5) {
                // no sample in this brick can see dust (trilinear reach included): skip to its
                // exit, rounded up to the step lattice so the samples after it are the full march's
                vec3 blo = u_grid_lo + vec3(b) * float(u_brick) * h;
                vec3 bhi = blo + float(u_brick) * h;
                vec3 te = (mix(blo, bhi, greaterThan(dir, vec3(0.0))) - u_eye) * inv;
                float t_exit = min(min(te.x, te.y), te.z);
                float n = max(ceil((t_exit - t) / u_step), 1.0);
                t += n * u_step;
                i += int(n) - 1;
                continue;
            }
        }
        float rho = texture(u_density, uvw).r;
        if (rho > 0.0) {
            if (u_detail_layers > 0) {
                float n = u_detail_w0 * texture(u_noise, texture(u_detail0, uvw).xyz / u_noise_period).r;
                if (u_detail_layers > 1)
                    n += u_detail_w1 * texture(u_noise, texture(u_detail1, uvw).xyz / u_noise_period).r;
                n /= max(u_detail_w0 + (u_detail_layers > 1 ? u_detail_w1 : 0.0), 1e-6);
                rho *= max(1.0 + u_detail_strength * (2.0 * n - 1.0), 0.0);
            }
            float dt = min(u_step, tf - t);
            float ext = u_sigma * rho;
            float a_step = 1.0 - exp(-ext * dt);
            float tl = texture(u_light_tr, uvw).r;
            vec3 S = u_albedo * (u_light_color * tl * phase * 12.566371 + u_ambient);
            L += T * S * a_step;
            T *= 1.0 - a_step;
            if (T < 0.003) { T = 0.0; break; }
        }
        t += u_step;
    }
    f_color = vec4(L, T);
}
