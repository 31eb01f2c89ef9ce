#version 450
uniform mat4 u_vp;
uniform vec3 u_floor_center;
uniform float u_floor_half;
in vec2 in_xy;               // [-1, 1]^2
out vec3 v_world;
void main() {
    v_world = vec3(u_floor_center.xy + in_xy * u_floor_half, u_floor_center.z);
    gl_Position = u_vp * vec4(v_world, 1.0);
}
