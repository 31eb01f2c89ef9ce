#version 450
// Cells from the cached eq. (8) positions (vertex_cache.py): xyz, w = owner active.
uniform mat4 u_vp;
in vec4 in_pos;
in vec3 in_color;
out vec3 v_world;
out vec3 v_color;

void main() {
    v_world = in_pos.xyz;
    v_color = in_color;
    gl_Position = (in_pos.w < 0.5) ? vec4(0.0, 0.0, 2.0, 1.0) : u_vp * vec4(in_pos.xyz, 1.0);
}
