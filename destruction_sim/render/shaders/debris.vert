#version 450
// Debris: the source element's cell mesh scaled by R / (2 r), posed by the debris'
// (tumbling) orientation.  One indirect draw per debris, instance data via baseInstance.
uniform mat4 u_vp;
in vec3 in_vert;          // cell vertex, owner frame
in vec3 i_pos;
in vec4 i_quat;
in float i_scale;
in vec3 i_color;
out vec3 v_world;
out vec3 v_color;

vec3 qrot(vec4 q, vec3 v) {
    vec3 t = 2.0 * cross(q.xyz, v);
    return v + q.w * t + cross(q.xyz, t);
}

void main() {
    vec3 p = i_pos + qrot(i_quat, i_scale * in_vert);
    v_world = p;
    v_color = i_color;
    gl_Position = u_vp * vec4(p, 1.0);
}
