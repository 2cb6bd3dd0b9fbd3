#version 330 core
// Hair, eyebrow and eyelash cards (MakeHuman proxies): positions, strand tangents and
// card normals arrive per frame.  Lit per vertex (the cards are dense, and software GL
// pays per fragment for every layer of hair): Kajiya-Kay diffuse from the tangent, and
// two shifted specular lobes (a white primary, a tinted secondary) from the key light.
#include "lights.glsl"

uniform mat4 u_view;
uniform mat4 u_proj;
uniform vec3 u_color;           // linear RGB base colour
uniform float u_shine;          // specular strength

in vec3 in_position;    // model units
in vec3 in_tangent;     // unit strand direction, model space
in vec3 in_normal;      // unit card normal, model space
in vec2 in_uv;

out vec3 v_diffuse;     // linear light on the strand (times the base colour later)
out vec3 v_spec;        // linear specular
out vec2 v_uv;

void main() {
    vec4 p = u_view * vec4(in_position, 1.0);
    vec3 t = normalize(mat3(u_view) * in_tangent);
    vec3 n = normalize(mat3(u_view) * in_normal);
    vec3 v = normalize(-p.xyz);
    n = dot(n, v) < 0.0 ? -n : n;               // cards are seen from both sides
    vec3 light = rig_ambient(n) * 0.8;
    for (int i = 0; i < N_LIGHTS; ++i) {
        float tl = dot(t, L_DIR[i]);
        float wrap = max(dot(n, L_DIR[i]) * 0.5 + 0.5, 0.0);
        light += L_COL[i] * sqrt(max(1.0 - tl * tl, 0.0)) * wrap * 0.8;
    }
    vec3 hv = normalize(L_DIR[0] + v);
    float th1 = dot(normalize(t + 0.08 * n), hv);
    float th2 = dot(normalize(t - 0.12 * n), hv);
    float lit = max(dot(n, L_DIR[0]) * 0.5 + 0.5, 0.0);
    v_spec = L_COL[0] * lit * u_shine * (pow(sqrt(max(1.0 - th1 * th1, 0.0)), 120.0) * 0.10
                                         + pow(sqrt(max(1.0 - th2 * th2, 0.0)), 40.0) * 0.12 * u_color * 6.0);
    v_diffuse = light;
    v_uv = in_uv;
    gl_Position = u_proj * p;
}
