#version 450
// Checker floor for scale: tiles of u_tile metres, a darker line every metre,
// fading into the background far from the scene.
uniform vec3 u_eye;
uniform vec3 u_light_dir;
uniform vec3 u_light_color;
uniform vec3 u_sky_color;
uniform vec3 u_floor_center;
uniform float u_floor_half;
uniform float u_tile;
uniform vec3 u_floor_a;
uniform vec3 u_floor_b;
uniform vec3 u_background;
in vec3 v_world;
out vec4 f_color;
void main() {
    vec2 q = floor(v_world.xy / u_tile);
    float checker = mod(q.x + q.y, 2.0);
    vec3 c = mix(u_floor_a, u_floor_b, checker);
    vec2 m = abs(fract(v_world.xy + 0.5) - 0.5);        // distance to the nearest metre line
    vec2 fw = fwidth(v_world.xy);
    float line = 1.0 - min(min(m.x / max(fw.x, 1e-6), m.y / max(fw.y, 1e-6)), 1.0);
    c = mix(c, c * 0.55, line);
    float ndl = max(u_light_dir.z, 0.0);
    c = c * (0.55 * u_sky_color + u_light_color * ndl * 0.6);
    float r = length(v_world.xy - u_floor_center.xy) / u_floor_half;
    float fade = smoothstep(0.55, 1.0, r);
    f_color = vec4(mix(clamp(c, 0.0, 1.0), u_background, fade), 1.0);
}
