#version 330 core
// Head vertex shader, shared by the skin, eye and cornea programs.  Positions and
// normals arrive per frame (the mesh deforms); albedo, ambient occlusion, material,
// eye direction and lip weight are static per vertex.  Diffuse lighting is evaluated
// here (it varies slowly over the surface); highlights are per fragment.
#include "lights.glsl"

uniform mat4 u_view;
uniform mat4 u_proj;

in vec3 in_position;    // model units
in vec3 in_normal;      // unit, model space
in vec3 in_albedo;      // linear RGB
in float in_ao;         // baked ambient occlusion, 1 = open
in float in_material;   // material id (see decoder.head.MATERIALS)
in vec4 in_eye;         // xyz: direction from the eyeball centre in the eye's own frame; w: +1 left, -1 right
in float in_lip;        // lip weight; the 0.5 iso-line is the vermilion border

out vec3 v_pos;         // view space
out vec3 v_normal;      // view space
out vec3 v_albedo;
out vec3 v_diffuse;     // diffuse irradiance from the rig (AO applied in the fragment shader)
out float v_ao;
flat out int v_material;
out vec4 v_eye;
out float v_lip;

void main() {
    vec4 p = u_view * vec4(in_position, 1.0);
    v_pos = p.xyz;
    vec3 n = normalize(mat3(u_view) * in_normal);
    v_normal = n;
    v_albedo = in_albedo;
    v_ao = in_ao;
    int m = int(in_material + 0.5);
    v_material = m;
    v_eye = in_eye;
    v_lip = in_lip;
    float wrap = m == 0 ? 0.35 : (m == 2 ? 0.2 : 0.3);
    v_diffuse = rig_diffuse(n, wrap, m == 0 ? 1.0 : 0.0);
    gl_Position = u_proj * p;
}
