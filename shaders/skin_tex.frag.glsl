#version 330 core
// Textured skin and mouth parts: albedo from the atlas (an sRGB texture, so samples
// arrive linear), lit with the per-vertex rig lighting.
#include "lights.glsl"

uniform sampler2D u_atlas;

in vec3 v_light;
in vec3 v_spec;
in vec2 v_uv;
in vec4 v_fixed;

out vec4 f_color;

#include "mouth_clip.glsl"

void main() {
    if (outside_mouth(gl_FragCoord.xy)) {
        discard;
    }
    vec3 albedo = mix(texture(u_atlas, v_uv).rgb, v_fixed.rgb, v_fixed.a);
    f_color = vec4(to_srgb(albedo * v_light + v_spec), 1.0);
}
