#version 330 core
// Procedural strands on hair cards: alpha from thin strands across the card (hashed
// per strand), colour varied per strand, Kajiya-Kay diffuse and two shifted specular
// lobes (a white primary, a tinted secondary) from the key light of the portrait rig.
#include "lights.glsl"

uniform vec3 u_color;           // linear RGB base colour
uniform float u_strands;        // strands across one unit of u
uniform float u_alpha_cut;      // the opaque pass keeps alpha >= cut, the blended pass the rest
uniform int u_pass;             // 0 opaque (depth written), 1 blended fringe
uniform float u_shine;          // specular strength
uniform float u_opacity;        // the kind's overall opacity
uniform float u_min_alpha;      // alpha between strands (hair: dense; brows, lashes: open)

in vec3 v_view;
in vec3 v_tangent;
in vec3 v_normal;
in vec2 v_uv;
out vec4 f_color;

float hash(float x) { return fract(sin(x * 127.1) * 43758.5453); }

void main() {
    float s = v_uv.x * u_strands;
    float id = floor(s);
    float f = fract(s);
    float h = hash(id);
    // a strand is a soft bar across part of its cell; neighbours overlap the gaps
    float width = mix(0.55, 0.95, h);
    float a = smoothstep(0.0, 0.12, f) * smoothstep(0.0, 0.12, width - f);
    float alpha = mix(u_min_alpha, 1.0, a) * (0.85 + 0.15 * hash(id + 17.0)) * u_opacity;
    if (alpha < 0.03 || (u_pass == 0 ? alpha < u_alpha_cut : alpha >= u_alpha_cut)) discard;
    vec3 t = normalize(v_tangent);
    vec3 n = normalize(v_normal) * (gl_FrontFacing ? 1.0 : -1.0);
    vec3 v = normalize(-v_view);
    // strands differ in tone, and the gaps between them are shadowed
    vec3 base = u_color * mix(0.7, 1.25, hash(id + 3.0)) * mix(0.55, 1.0, a);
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
    vec3 spec = L_COL[0] * lit * (pow(sqrt(max(1.0 - th1 * th1, 0.0)), 120.0) * 0.10
                                  + pow(sqrt(max(1.0 - th2 * th2, 0.0)), 40.0) * 0.12 * u_color * 6.0);
    vec3 c = base * light + spec * u_shine;
    f_color = vec4(to_srgb(c), u_pass == 0 ? 1.0 : alpha);
}
