#version 450
//#include eq8.glsl
in uvec4 in_elems;
in int in_owner_slot;
in vec3 in_rel0;
in vec3 in_rel1;
in vec3 in_rel2;
in vec3 in_rel3;
out vec4 out_pos;

void main() {
    vec3 rel[4] = vec3[4](in_rel0, in_rel1, in_rel2, in_rel3);
    out_pos = eq8_position(in_elems, in_owner_slot, rel, gl_VertexID);
}
