#version 330 core
// Skin, mouth interior, teeth, gums and tongue: lit per vertex (the head is dense
// enough for its broad highlights), so that the fragment shader only blends the lip
// border and encodes the colour.  Positions and normals arrive per frame.
#include "lights.glsl"

uniform mat4 u_view;
uniform mat4 u_proj;
uniform vec3 u_lip_color;       // linear RGB

in vec3 in_position;    // model units
in vec3 in_normal;      // unit, model space
in vec3 in_albedo;      // linear RGB
in float in_ao;         // baked ambient occlusion, 1 = open
in float in_material;   // material id (see decoder.head.MATERIALS)
in float in_lip;        // lip weight; the 0.5 iso-line is the vermilion border

out vec3 v_color;       // sRGB, lit, as skin (or as the part's own material)
out vec3 v_color_lip;   // sRGB, lit, as lip
out float v_lip;

void main() {
    vec4 p = u_view * vec4(in_position, 1.0);
    vec3 n = normalize(mat3(u_view) * in_normal);
    vec3 v = normalize(-p.xyz);
    int m = int(in_material + 0.5);
    float ao = in_ao;
    float wrap = m == 0 ? 0.35 : 0.3;
    vec3 light = rig_diffuse(n, wrap, m == 0 ? 1.0 : 0.0) * mix(0.2, 1.0, ao) + rig_ambient(n) * ao;
    float spec_k = m == 0 ? 0.10 : (m == 4 ? 0.35 : 0.3);
    float shin = m == 0 ? 18.0 : (m == 4 ? 40.0 : 35.0);
    // encoded per vertex: the fragment shader then only blends (cheap on software GL)
    v_color = to_srgb(in_albedo * light + key_specular(n, v, shin) * spec_k * ao);
    v_color_lip = to_srgb(u_lip_color * light + key_specular(n, v, 28.0) * 0.25 * ao);
    v_lip = in_lip;
    gl_Position = u_proj * p;
}
