#version 450
// Flat-shaded Lambert + hemisphere ambient + a little Blinn-Phong; the face normal comes from
// screen-space derivatives of the world position, so it follows the eq. (8) deformation.
uniform vec3 u_eye;
uniform vec3 u_light_dir;     // towards the light, unit
uniform vec3 u_light_color;
uniform vec3 u_sky_color;
uniform vec3 u_ground_color;
uniform float u_specular;
uniform float u_shininess;
uniform float u_tint = 1.0;   // multiplier on the base colour (the interior run of a split draw)
#ifdef TRI_KIND
// the lookup is compiled in only when asked for: llvmpipe pays for it even when u_use_tri_kind is 0
uniform int u_use_tri_kind;   // 1: tint interior (fracture) faces, looked up by gl_PrimitiveID
uniform sampler2D u_tri_kind;
uniform int u_tri_kind_width;
uniform float u_interior_tint;
#endif
in vec3 v_world;
in vec3 v_color;
out vec4 f_color;

void main() {
    vec3 n = normalize(cross(dFdx(v_world), dFdy(v_world)));
    vec3 vdir = normalize(u_eye - v_world);
    if (dot(n, vdir) < 0.0) n = -n;
    vec3 base = v_color * u_tint;
#ifdef TRI_KIND
    if (u_use_tri_kind != 0) {
        int t = gl_PrimitiveID;
        float kind = texelFetch(u_tri_kind, ivec2(t % u_tri_kind_width, t / u_tri_kind_width), 0).r;
        base *= mix(1.0, u_interior_tint, kind);
    }
#endif
    float ndl = max(dot(n, u_light_dir), 0.0);
    vec3 amb = mix(u_ground_color, u_sky_color, 0.5 + 0.5 * n.z);
    vec3 h = normalize(u_light_dir + vdir);
    float spec = (ndl > 0.0) ? u_specular * pow(max(dot(n, h), 0.0), u_shininess) : 0.0;
    vec3 c = base * (amb + u_light_color * ndl) + u_light_color * spec;
    f_color = vec4(clamp(c, 0.0, 1.0), 1.0);
}
