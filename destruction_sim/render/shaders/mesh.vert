#version 450
//#include eq8.glsl
uniform mat4 u_vp;
in uvec4 in_elems;
in int in_owner_slot;
in vec3 in_rel0;
in vec3 in_rel1;
in vec3 in_rel2;
in vec3 in_rel3;
in vec3 in_color;
out vec3 v_world;
out vec3 v_color;

void main() {
    vec3 rel[4] = vec3[4](in_rel0, in_rel1, in_rel2, in_rel3);
    vec4 p = eq8_position(in_elems, in_owner_slot, rel, gl_VertexID);
    v_world = p.xyz;
    v_color = in_color;
    // inactive (fractured) owner: every vertex of the cell beyond the far plane -> clipped away
    gl_Position = (p.w < 0.5) ? vec4(0.0, 0.0, 2.0, 1.0) : u_vp * vec4(p.xyz, 1.0);
}
