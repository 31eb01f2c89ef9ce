#version 450
// The floor from its cached colour (floor.frag's output with the same camera, drawn alone once):
// the same quad and depth, one texel fetch per pixel instead of the checker's arithmetic.
uniform sampler2D u_floor_color;
in vec3 v_world;
out vec4 f_color;
void main() {
    f_color = texelFetch(u_floor_color, ivec2(gl_FragCoord.xy), 0);
}
