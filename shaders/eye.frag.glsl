#version 330 core
// Eyeballs, from the direction in the eye's own frame (so they turn with the eyeball);
// the pupil radius follows FAPs 29/30.  Untextured heads draw a procedural sclera, iris
// and pupil; textured heads sample the (recoloured) polar eye picture of their atlas,
// stretched radially so that its pupil and iris edges meet this head's.
#include "lights.glsl"
in vec3 v_normal;
in vec3 v_diffuse;
in float v_ao;
in vec4 v_eye;

uniform float u_iris_cos;        // cos of the iris angular radius on the eyeball
uniform vec2 u_pupil_cos;        // cos of the pupil angular radius, left / right eye
uniform vec3 u_iris_color;       // linear RGB

uniform bool u_textured;
uniform sampler2D u_atlas;
uniform vec4 u_eye_rect;         // (u0, v0, u1, v1) of the eye picture in the atlas
uniform vec3 u_eye_angles;       // the picture's theta_max, iris and pupil angles (radians)

out vec4 f_color;

vec3 procedural(vec3 d, float pupil_cos, float aa) {
    float c = d.z;                                 // cos of the angle from the gaze axis
    float phi = atan(d.y, d.x);
    float t = clamp((c - u_iris_cos) / max(pupil_cos - u_iris_cos, 1e-4), 0.0, 1.0);  // 0 limbus .. 1 pupil
    float stri = 0.82 + 0.18 * sin(phi * 41.0 + 3.0 * sin(phi * 7.0)) * (0.6 + 0.4 * sin(phi * 13.0));
    vec3 iris = u_iris_color * stri * mix(0.45, 1.0, smoothstep(0.0, 0.25, t));
    iris = mix(iris, u_iris_color * 1.5 + vec3(0.05, 0.03, 0.0), smoothstep(0.65, 0.95, t) * 0.5);
    vec3 sclera = vec3(0.66, 0.62, 0.58) * mix(1.0, 0.75, smoothstep(0.7, 0.1, c));
    vec3 albedo = mix(sclera, iris, smoothstep(u_iris_cos - aa, u_iris_cos + aa, c));
    return mix(albedo, vec3(0.012), smoothstep(pupil_cos - aa, pupil_cos + aa, c));
}

vec3 pictured(vec3 d, float pupil_cos, float side) {
    float theta = acos(clamp(d.z, -1.0, 1.0));
    float th_iris = acos(u_iris_cos);
    float th_pupil = acos(pupil_cos);
    float tmax = u_eye_angles.x, pic_iris = u_eye_angles.y, pic_pupil = u_eye_angles.z;
    float r;                                       // angle in the picture
    if (theta < th_pupil) r = theta / max(th_pupil, 1e-4) * pic_pupil;
    else if (theta < th_iris) r = mix(pic_pupil, pic_iris, (theta - th_pupil) / max(th_iris - th_pupil, 1e-4));
    else r = mix(pic_iris, tmax, clamp((theta - th_iris) / max(tmax - th_iris, 1e-4), 0.0, 1.0));
    float phi = atan(d.y, d.x * side);
    vec2 q = 0.5 + 0.5 * (r / tmax) * vec2(cos(phi), -sin(phi));
    return texture(u_atlas, mix(u_eye_rect.xy, u_eye_rect.zw, q)).rgb;
}

void main() {
    vec3 d = normalize(v_eye.xyz);
    float pupil_cos = v_eye.w > 0.0 ? u_pupil_cos.x : u_pupil_cos.y;
    float aa = fwidth(d.z) * 1.2 + 1e-5;
    vec3 albedo = u_textured ? pictured(d, pupil_cos, v_eye.w) : procedural(d, pupil_cos, aa);
    vec3 n = normalize(v_normal);
    vec3 col = albedo * (v_diffuse * mix(0.35, 1.0, v_ao) + rig_ambient(n) * v_ao);
    f_color = vec4(to_srgb(col), 1.0);
}
