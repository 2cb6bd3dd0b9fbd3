#version 330 core
// Fast approximate anti-aliasing of a finished sRGB image (a cheap alternative to
// multisampling on software GL).  Where the local luma contrast is high, the pixel is
// replaced by samples taken along the edge direction (the gradient's perpendicular);
// the wider average is used unless it leaves the local luma range.
in vec2 v_uv;
uniform sampler2D u_image;
uniform vec2 u_texel;          // 1 / image size
out vec4 f_color;

const vec3 LUMA = vec3(0.299, 0.587, 0.114);
const float EDGE_MIN = 1.0 / 32.0;
const float EDGE_REL = 1.0 / 8.0;
const float SPAN = 8.0;

void main() {
    vec3 c = texture(u_image, v_uv).rgb;
    float l = dot(c, LUMA);
    float lnw = dot(texture(u_image, v_uv + vec2(-1.0, -1.0) * u_texel).rgb, LUMA);
    float lne = dot(texture(u_image, v_uv + vec2(1.0, -1.0) * u_texel).rgb, LUMA);
    float lsw = dot(texture(u_image, v_uv + vec2(-1.0, 1.0) * u_texel).rgb, LUMA);
    float lse = dot(texture(u_image, v_uv + vec2(1.0, 1.0) * u_texel).rgb, LUMA);
    float lo = min(l, min(min(lnw, lne), min(lsw, lse)));
    float hi = max(l, max(max(lnw, lne), max(lsw, lse)));
    if (hi - lo < max(EDGE_MIN, hi * EDGE_REL)) {
        f_color = vec4(c, 1.0);
        return;
    }
    // direction along the edge (perpendicular to the luma gradient)
    vec2 dir = vec2(-((lnw + lne) - (lsw + lse)), (lnw + lsw) - (lne + lse));
    float reduce = max((lnw + lne + lsw + lse) * 0.03125, 1.0 / 128.0);
    float scale = 1.0 / (min(abs(dir.x), abs(dir.y)) + reduce);
    dir = clamp(dir * scale, -SPAN, SPAN) * u_texel;
    vec3 near = 0.5 * (texture(u_image, v_uv - dir / 6.0).rgb + texture(u_image, v_uv + dir / 6.0).rgb);
    vec3 far = 0.5 * near + 0.25 * (texture(u_image, v_uv - dir * 0.5).rgb + texture(u_image, v_uv + dir * 0.5).rgb);
    float lf = dot(far, LUMA);
    f_color = vec4((lf < lo || lf > hi) ? near : far, 1.0);
}
