#version 330 core
// Procedural strands on hair cards: alpha from strands across the card (hashed per
// strand: width, tone, opacity), the gaps between strands shadowed.

uniform float u_strands;        // strands across one unit of u
uniform vec2 u_width;           // strand width range, a fraction of its cell
uniform float u_opacity;        // the kind's overall opacity
uniform float u_min_alpha;      // alpha between strands (hair: dense; brows, lashes: open)
uniform float u_alpha_cut;      // the opaque pass keeps alpha >= cut, the blended pass the rest
uniform int u_pass;             // 0 opaque (depth written), 1 blended fringe, 2 alpha to coverage

in vec3 v_diffuse;
in vec3 v_spec;
in vec2 v_uv;
out vec4 f_color;

// a sine-free hash (cheap on software GL)
float hash(float p) {
    p = fract(p * 0.1031);
    p *= p + 33.33;
    p *= p + p;
    return fract(p);
}

void main() {
    float s = v_uv.x * u_strands;
    float id = floor(s);
    float f = fract(s);
    float h = hash(id);
    float width = mix(u_width.x, u_width.y, h);
    float edge = 0.3 * width;
    float a = smoothstep(0.0, edge, f) * smoothstep(0.0, edge, width - f);
    // strands thinner than a pixel fade to their average coverage (no moire)
    float fw = fwidth(s);
    a = mix(a, width, clamp(fw * 1.5 - 0.5, 0.0, 1.0));
    float alpha = mix(u_min_alpha, 1.0, a) * (0.85 + 0.15 * hash(id + 17.0)) * u_opacity;
    if (u_pass != 2 && (alpha < 0.03 || (u_pass == 0 ? alpha < u_alpha_cut : alpha >= u_alpha_cut))) discard;
    // tone 0.7..1.25 and the shadow between strands 0.55, in sRGB (their 1/2.2 powers)
    vec3 c = v_diffuse * mix(0.85, 1.1, hash(id + 3.0)) * mix(0.76, 1.0, a) + v_spec * a;
    // opaque pass: alpha 1; blended fringe: straight alpha (blended as premultiplied by the
    // blend function); alpha to coverage: the alpha sets the samples covered, and
    // GL_SAMPLE_ALPHA_TO_ONE makes each covered sample opaque
    f_color = vec4(c, u_pass == 0 ? 1.0 : alpha);
}
