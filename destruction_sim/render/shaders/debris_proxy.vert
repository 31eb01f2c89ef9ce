#version 450
// Debris a few pixels across: an icosahedron fitted to the source cell (vertex k at the cell's
// support distance along direction k), scaled by R / (2 r) and posed like the full mesh
// (debris.vert). One instanced draw for all of them.
uniform mat4 u_vp;
in vec3 in_dir;           // unit direction k of the icosahedron
in vec3 i_pos;
in vec4 i_quat;
in float i_scale;
in vec3 i_color;
in vec4 i_support0;       // support distances 0..11, owner frame
in vec4 i_support1;
in vec4 i_support2;
out vec3 v_world;
out vec3 v_color;

vec3 qrot(vec4 q, vec3 v) {
    vec3 t = 2.0 * cross(q.xyz, v);
    return v + q.w * t + cross(q.xyz, t);
}

void main() {
    int k = gl_VertexID % 12;
    vec4 s = (k < 4) ? i_support0 : ((k < 8) ? i_support1 : i_support2);
    vec3 p = i_pos + qrot(i_quat, i_scale * s[k % 4] * in_dir);
    v_world = p;
    v_color = i_color;
    gl_Position = u_vp * vec4(p, 1.0);
}
