#version 450
// Upsampling of the low-resolution dust layer (L, T), blended ONE, SRC_ALPHA.
// u_depth_aware 0: nearest.  1: bilinear among the 4 nearest dust pixels while their ray-stop
// depths agree with this pixel's opaque depth (within u_depth_tol, relative, linear depth);
// across a depth edge, the dust pixel whose depth is closest (no dust bleeds over silhouettes).
// GATHER (RenderParams.dust_gather): the 4 dust pixels and their depths by textureGather (the
// textures clamp to the edge as the texelFetch path clamps its indices: the same values), and a
// block without dust writes (0, 0, 0, 1), which blends to the pixel as it was, where the other
// path discards: llvmpipe ran the shader with a discard in it ~20 % slower. Same pixels.
uniform sampler2D u_lo;
uniform sampler2D u_lo_depth;
uniform sampler2D u_depth;
uniform int u_scale;
uniform int u_depth_aware;
uniform float u_near;
uniform float u_far;
uniform float u_depth_tol;
out vec4 f_color;

float linear_depth(float d) {
    return u_near * u_far / (u_far - d * (u_far - u_near));
}

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    if (u_depth_aware == 0) {
        f_color = texelFetch(u_lo, px / u_scale, 0);
        return;
    }
    ivec2 lo_max = textureSize(u_lo, 0) - 1;
    vec2 q = (vec2(px) + 0.5) / float(u_scale) - 0.5;
    ivec2 b = ivec2(floor(q));
    vec2 f = q - vec2(b);
    vec4 s4[4];
    float d4[4];
#ifdef GATHER
    // the corner the texels b and b + 1 share: its 2 x 2 footprint is theirs;
    // gather order: x (0, 1), y (1, 1), z (1, 0), w (0, 0); here k = (k & 1, k >> 1)
    vec2 uv = (vec2(b) + 1.0) / vec2(lo_max + 1);
    vec4 R = textureGather(u_lo, uv, 0), G = textureGather(u_lo, uv, 1);
    vec4 B = textureGather(u_lo, uv, 2), A = textureGather(u_lo, uv, 3);
    s4[0] = vec4(R.w, G.w, B.w, A.w);
    s4[1] = vec4(R.z, G.z, B.z, A.z);
    s4[2] = vec4(R.x, G.x, B.x, A.x);
    s4[3] = vec4(R.y, G.y, B.y, A.y);
    // no dust in any of the 4: bilinear and nearest both give (0, 0, 0, 1), which blends to nothing
    if (A == vec4(1.0) && R == vec4(0.0) && G == vec4(0.0) && B == vec4(0.0)) {
        f_color = vec4(0.0, 0.0, 0.0, 1.0);
        return;
    }
    vec4 D = textureGather(u_lo_depth, uv, 0);
    d4[0] = D.w;
    d4[1] = D.z;
    d4[2] = D.x;
    d4[3] = D.y;
#else
    bool clear_ = true;
    for (int k = 0; k < 4; ++k) {
        s4[k] = texelFetch(u_lo, clamp(b + ivec2(k & 1, k >> 1), ivec2(0), lo_max), 0);
        clear_ = clear_ && s4[k] == vec4(0.0, 0.0, 0.0, 1.0);
    }
    // no dust in any of the 4: bilinear and nearest both give (0, 0, 0, 1), which blends to nothing
    if (clear_) discard;
    for (int k = 0; k < 4; ++k)
        d4[k] = texelFetch(u_lo_depth, clamp(b + ivec2(k & 1, k >> 1), ivec2(0), lo_max), 0).r;
#endif
    float z = linear_depth(texelFetch(u_depth, px, 0).r);
    vec4 acc = vec4(0.0);
    float wsum = 0.0;
    float best = 1e30;
    vec4 nearest = vec4(0.0, 0.0, 0.0, 1.0);
    bool edge = false;
    for (int k = 0; k < 4; ++k) {
        ivec2 o = ivec2(k & 1, k >> 1);
        vec4 s = s4[k];
        float dz = abs(linear_depth(d4[k]) - z) / z;
        float w = (o.x == 1 ? f.x : 1.0 - f.x) * (o.y == 1 ? f.y : 1.0 - f.y);
        acc += w * s;
        wsum += w;
        if (dz > u_depth_tol) edge = true;
        if (dz < best) { best = dz; nearest = s; }
    }
    f_color = edge ? nearest : acc / max(wsum, 1e-6);
}
