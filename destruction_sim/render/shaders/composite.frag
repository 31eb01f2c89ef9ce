#version 450
// Nearest upsampling of the low-resolution dust layer (L, T), blended ONE, SRC_ALPHA.
uniform sampler2D u_lo;
uniform int u_scale;
out vec4 f_color;
void main() {
    f_color = texelFetch(u_lo, ivec2(gl_FragCoord.xy) / u_scale, 0);
}
