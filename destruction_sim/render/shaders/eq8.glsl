// Eq. (8) of Imagire et al. 2009, read with orientation (Sect. 4.4, Fig. 5):
//   p_A = sum_J w_J (x_J + R_J rel_AJ) / sum_J w_J
// Element poses live in u_pose (RGBA32F, 2 texels per element: (x y z active), (qx qy qz qw)),
// the connectivity weights in u_weights (RGBA8, one texel per vertex, channel k = slot k).
// Slots are uploaded sorted by element id so that every copy of a shared vertex sums the same
// terms in the same order: copies joined by intact springs land on bit-identical positions.
uniform sampler2D u_pose;
uniform sampler2D u_weights;
uniform int u_pose_width;
uniform int u_weight_width;
uniform int u_naive;            // 1: draw each cell rigidly with its owner's pose (Fig. 3)

const uint NO_ELEMENT = 0xFFFFFFFFu;

vec3 qrot(vec4 q, vec3 v) {
    precise vec3 t = 2.0 * cross(q.xyz, v);
    precise vec3 r = v + q.w * t + cross(q.xyz, t);
    return r;
}

vec4 pose_pos(uint e) {
    int t = int(e) * 2;
    return texelFetch(u_pose, ivec2(t % u_pose_width, t / u_pose_width), 0);
}

vec4 pose_rot(uint e) {
    int t = int(e) * 2 + 1;
    return texelFetch(u_pose, ivec2(t % u_pose_width, t / u_pose_width), 0);
}

// xyz: world position of vertex vid; w: 1 if its owner is active (drawn), else 0.
vec4 eq8_position(uvec4 elems, int owner_slot, vec3 rel[4], int vid) {
    uint owner = elems[owner_slot];
    vec4 po = pose_pos(owner);
    if (u_naive != 0) {
        return vec4(po.xyz + qrot(pose_rot(owner), rel[owner_slot]), po.w);
    }
    vec4 w = texelFetch(u_weights, ivec2(vid % u_weight_width, vid / u_weight_width), 0);
    precise vec3 acc = vec3(0.0);
    float ws = 0.0;
    for (int k = 0; k < 4; ++k) {
        uint e = elems[k];
        if (e == NO_ELEMENT || w[k] < 0.5) continue;
        vec4 pk = (k == owner_slot) ? po : pose_pos(e);
        if (k != owner_slot && pk.w < 0.5) continue;   // a fractured neighbour anchors nothing
        acc += pk.xyz + qrot(pose_rot(e), rel[k]);
        ws += 1.0;
    }
    precise vec3 p = acc / max(ws, 1.0);
    return vec4(p, po.w);
}
