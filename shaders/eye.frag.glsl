#version 330 core
// Eyeballs: procedural sclera, iris and pupil from the direction in the eye's own
// frame (so they turn with the eyeball); the pupil radius follows FAPs 29/30.
#include "lights.glsl"
in vec3 v_normal;
in vec3 v_diffuse;
in float v_ao;
in vec4 v_eye;

uniform float u_iris_cos;        // cos of the iris angular radius on the eyeball
uniform vec2 u_pupil_cos;        // cos of the pupil angular radius, left / right eye
uniform vec3 u_iris_color;       // linear RGB

out vec4 f_color;

void main() {
    vec3 d = normalize(v_eye.xyz);
    float c = d.z;                                 // cos of the angle from the gaze axis
    float pupil_cos = v_eye.w > 0.0 ? u_pupil_cos.x : u_pupil_cos.y;
    float aa = fwidth(c) * 1.2 + 1e-5;
    float phi = atan(d.y, d.x);
    float t = clamp((c - u_iris_cos) / max(pupil_cos - u_iris_cos, 1e-4), 0.0, 1.0);  // 0 limbus .. 1 pupil
    float stri = 0.82 + 0.18 * sin(phi * 41.0 + 3.0 * sin(phi * 7.0)) * (0.6 + 0.4 * sin(phi * 13.0));
    vec3 iris = u_iris_color * stri * mix(0.45, 1.0, smoothstep(0.0, 0.25, t));
    iris = mix(iris, u_iris_color * 1.5 + vec3(0.05, 0.03, 0.0), smoothstep(0.65, 0.95, t) * 0.5);
    vec3 sclera = vec3(0.66, 0.62, 0.58) * mix(1.0, 0.75, smoothstep(0.7, 0.1, c));
    vec3 albedo = mix(sclera, iris, smoothstep(u_iris_cos - aa, u_iris_cos + aa, c));
    albedo = mix(albedo, vec3(0.012), smoothstep(pupil_cos - aa, pupil_cos + aa, c));
    vec3 n = normalize(v_normal);
    vec3 col = albedo * (v_diffuse * mix(0.35, 1.0, v_ao) + rig_ambient(n) * v_ao);
    f_color = vec4(to_srgb(col), 1.0);
}
