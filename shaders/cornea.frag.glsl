#version 330 core
// Cornea: drawn additively over the eyeball, without depth writes; only the wet
// catch-light of the key light and a faint sky reflection, limited to the cornea cap.
#include "lights.glsl"
in vec3 v_pos;
in vec3 v_normal;
in float v_ao;
in vec4 v_eye;

out vec4 f_color;

void main() {
    vec3 n = normalize(v_normal);
    vec3 v = normalize(-v_pos);
    vec3 h = normalize(L_DIR[0] + v);
    vec3 s = L_COL[0] * pow(max(dot(n, h), 0.0), 400.0) * 6.0;
    float fres = 0.02 + 0.5 * pow(1.0 - max(dot(n, v), 0.0), 5.0);
    float on_cornea = smoothstep(0.88, 0.95, normalize(v_eye.xyz).z);
    f_color = vec4((s + SKY * fres) * v_ao * on_cornea, 1.0);
}
