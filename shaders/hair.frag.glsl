#version 330 core
// Procedural strands on hair cards: alpha from strands across the card (hashed per
// strand: width, tone, opacity), the gaps between strands shadowed; or, for coiled hair,
// from rings on a square grid of the card's texture.

uniform float u_strands;        // strands across one unit of u
uniform vec2 u_width;           // strand width range, a fraction of its cell
uniform bool u_curl;            // coiled hair (afro): rings on a square grid, not strands
uniform float u_opacity;        // the kind's overall opacity
uniform float u_min_alpha;      // alpha between strands (hair: dense; brows, lashes: open)
uniform float u_alpha_cut;      // the opaque pass keeps alpha >= cut, the blended pass the rest
uniform int u_pass;             // 0 opaque (depth written), 1 blended fringe, 2 alpha to coverage

in vec3 v_diffuse;
in vec3 v_spec;
in vec2 v_uv;
in float v_border;      // towards 1 at the card's border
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
    float id;
    float a;
    float width;
    if (u_curl) {
        // coils seen end-on, one per cell of a square grid: a ring of hashed radius
        // about a hashed centre, whatever way the card's texture runs
        vec2 q = v_uv * u_strands;
        vec2 cell = floor(q);
        id = cell.x * 37.0 + cell.y * 101.0;
        vec2 d = fract(q) - 0.5 - (vec2(hash(id + 5.0), hash(id + 9.0)) - 0.5) * 0.3;
        float r = length(d);
        float ring = mix(0.18, 0.32, hash(id));
        width = 0.5;
        a = 1.0 - smoothstep(0.06, 0.16, abs(r - ring));
        float fw = length(fwidth(q));
        a = mix(a, width, clamp(fw * 1.5 - 0.5, 0.0, 1.0));
    } else {
        id = floor(s);
        float f = fract(s);
        width = mix(u_width.x, u_width.y, hash(id));
        float edge = 0.3 * width;
        a = smoothstep(0.0, edge, f) * smoothstep(0.0, edge, width - f);
        // strands thinner than a pixel fade to their average coverage (no moire)
        float fw = fwidth(s);
        a = mix(a, width, clamp(fw * 1.5 - 0.5, 0.0, 1.0));
    }
    float alpha = mix(u_min_alpha, 1.0, a) * (0.85 + 0.15 * hash(id + 17.0)) * u_opacity;
    // coiled hair's cards fray out towards their borders (no hard card edge)
    if (u_curl) alpha *= 1.0 - smoothstep(0.2, 0.9, v_border);
    if (u_pass != 2 && (alpha < 0.03 || (u_pass == 0 ? alpha < u_alpha_cut : alpha >= u_alpha_cut))) discard;
    // tone 0.7..1.25 and the shadow between strands 0.55, in sRGB (their 1/2.2 powers)
    vec3 c = v_diffuse * mix(0.85, 1.1, hash(id + 3.0)) * mix(0.76, 1.0, a) + v_spec * a;
    // opaque pass: alpha 1; blended fringe: straight alpha (blended as premultiplied by the
    // blend function); alpha to coverage: the alpha sets the samples covered, and
    // GL_SAMPLE_ALPHA_TO_ONE makes each covered sample opaque
    f_color = vec4(c, u_pass == 0 ? 1.0 : alpha);
}
