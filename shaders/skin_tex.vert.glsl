#version 330 core
// Textured heads (photo + eye and mouth pictures in one atlas): skin, mouth interior,
// teeth, gums and tongue.  Lighting is evaluated per vertex as for untextured heads;
// the fragment shader multiplies it with the texture.
#include "lights.glsl"

uniform mat4 u_view;
uniform mat4 u_proj;

in vec3 in_position;    // model units
in vec3 in_normal;      // unit, model space
in float in_ao;         // baked ambient occlusion, 1 = open
in float in_material;   // material id (see decoder.head.MATERIALS)
in vec2 in_uv;          // atlas coordinates, (0, 0) = top-left of the atlas image
in vec3 in_albedo;      // linear RGB of the head's own material (the teeth take it)

out vec3 v_light;       // diffuse irradiance (linear, AO applied)
out vec3 v_spec;        // specular radiance (linear)
out vec2 v_uv;
out vec4 v_fixed;       // rgb: a material's own albedo (linear), a: 1 where it replaces the atlas

void main() {
    vec4 p = u_view * vec4(in_position, 1.0);
    vec3 n = normalize(mat3(u_view) * in_normal);
    vec3 v = normalize(-p.xyz);
    int m = int(in_material + 0.5);
    float ao = in_ao;
    float wrap = m == 0 ? 0.35 : 0.3;
    v_light = rig_diffuse(n, wrap, m == 0 ? 1.0 : 0.0) * mix(0.2, 1.0, ao) + rig_ambient(n) * ao;
    float spec_k = m == 0 ? 0.08 : (m == 4 ? 0.35 : 0.3);
    float shin = m == 0 ? 18.0 : (m == 4 ? 40.0 : 35.0);
    v_spec = key_specular(n, v, shin) * spec_k * ao;
    v_uv = in_uv;
    // teeth keep their ivory material: a photo's mouth picture tints them grey-green
    v_fixed = vec4(in_albedo, m == 4 ? 1.0 : 0.0);
    gl_Position = u_proj * p;
}
