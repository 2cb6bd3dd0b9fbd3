// The portrait light rig, in view space (shared by the head shaders).
// Symmetric about the vertical plane through the camera: a key light above the camera,
// two side fills and two rim lights, plus a sky/ground ambient term.
const int N_LIGHTS = 5;
const vec3 L_DIR[N_LIGHTS] = vec3[](
    vec3(0.0, 0.574, 0.819),      // key, 35 degrees above the camera (unit vectors)
    vec3(0.909, -0.045, 0.414),   // fill, right of camera
    vec3(-0.909, -0.045, 0.414),  // fill, left of camera
    vec3(0.631, 0.276, -0.710),   // rim
    vec3(-0.631, 0.276, -0.710)); // rim
const vec3 L_COL[N_LIGHTS] = vec3[](
    vec3(1.00, 0.96, 0.90) * 1.30,
    vec3(0.80, 0.86, 1.00) * 0.24,
    vec3(0.80, 0.86, 1.00) * 0.24,
    vec3(1.00, 0.95, 0.90) * 0.55,
    vec3(1.00, 0.95, 0.90) * 0.55);
const vec3 SKY = vec3(0.25, 0.28, 0.33);
const vec3 GROUND = vec3(0.14, 0.11, 0.10);

// Wrapped Lambert diffuse from all lights; `sss` tints the terminator red (skin).
vec3 rig_diffuse(vec3 n, float wrap, float sss) {
    vec3 d = vec3(0.0);
    for (int i = 0; i < N_LIGHTS; ++i) {
        float ndl = dot(n, L_DIR[i]);
        float w = max((ndl + wrap) / (1.0 + wrap), 0.0);
        vec3 tint = mix(vec3(1.0), vec3(1.0, 0.55, 0.45), clamp(wrap - ndl, 0.0, 1.0) * 0.6 * sss);
        d += L_COL[i] * w * tint;
    }
    return d;
}

vec3 rig_ambient(vec3 n) {
    return mix(GROUND, SKY, 0.5 + 0.5 * n.y);
}

// Normalised Blinn-Phong highlight of the key light only (the fills add little).
vec3 key_specular(vec3 n, vec3 v, float shininess) {
    vec3 h = normalize(L_DIR[0] + v);
    float ndl = max(dot(n, L_DIR[0]), 0.0);
    return L_COL[0] * pow(max(dot(n, h), 0.0), shininess) * (shininess + 8.0) / 25.0 * ndl;
}

vec3 to_srgb(vec3 linear_rgb) {
    vec3 c = linear_rgb / (1.0 + 0.15 * linear_rgb);   // soft shoulder
    return pow(clamp(c, 0.0, 1.0), vec3(1.0 / 2.2));
}
