#version 330 core
// Skin, mouth interior, teeth, gums and tongue (lit and sRGB-encoded in skin.vert):
// sharpen the lip border out of the interpolated lip weight.
in vec3 v_color;
in vec3 v_color_lip;
in float v_lip;

out vec4 f_color;

#include "mouth_clip.glsl"

void main() {
    if (outside_mouth(gl_FragCoord.xy)) {
        discard;
    }
    float aa = fwidth(v_lip) * 0.75 + 1e-4;
    float lip = smoothstep(0.5 - aa, 0.5 + aa, v_lip);
    f_color = vec4(mix(v_color, v_color_lip, lip), 1.0);
}
