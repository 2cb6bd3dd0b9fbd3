#version 330 core
// Hair, eyebrow and eyelash cards (MakeHuman proxies), posed here on the head: each
// vertex is tied to a triangle of the head (three vertices, read from the head's
// positions texture each frame) by barycentric weights and an offset in the triangle's
// own frame (rows: unit edge a->b, the in-plane normal to it, the unit normal), as
// decoder.face.proxies.Proxy.pose does in numpy.  Its strand tangent and card normal are
// kept in the same frame, so a pose only rotates them.
// Lit and sRGB-encoded per vertex (the cards are dense, and software GL pays per fragment
// for every layer of hair): Kajiya-Kay diffuse from the tangent, and two shifted specular
// lobes (a white primary, a tinted secondary) from the key light.
#include "lights.glsl"

uniform mat4 u_view;
uniform mat4 u_proj;
uniform sampler2D u_head;       // head vertex k at texel (k % width, k / width): model units
uniform float u_scale;          // the head's growth since the generic head (scales offsets)
uniform vec3 u_color;           // linear RGB base colour
uniform float u_shine;          // specular strength
uniform bool u_curl;            // coiled hair: no strand direction

in ivec3 in_refs;       // the head vertices of the base triangle
in vec3 in_weights;     // barycentric weights on it
in vec3 in_offset;      // offset in its frame (model units on the generic head)
in vec3 in_tangent;     // unit strand direction, in its frame
in vec3 in_normal;      // unit card normal, in its frame
in float in_border;     // 1 on the card's border
in vec2 in_uv;

out vec3 v_model;       // the posed position, model units (read back by the tests)
out vec3 v_diffuse;     // sRGB: the base colour lit (a strand's tone and shadow scale it)
out vec3 v_spec;        // sRGB: what the highlight adds on a strand
out vec2 v_uv;
out float v_border;

vec3 head_vertex(int k) {
    int w = textureSize(u_head, 0).x;
    return texelFetch(u_head, ivec2(k % w, k / w), 0).xyz;
}

vec3 unit(vec3 v) {
    return v / max(length(v), 1e-30);
}

void main() {
    vec3 a = head_vertex(in_refs.x);
    vec3 b = head_vertex(in_refs.y);
    vec3 c = head_vertex(in_refs.z);
    vec3 e = unit(b - a);
    vec3 fn = unit(cross(b - a, c - a));
    mat3 frame = mat3(e, cross(fn, e), fn);          // columns: the frame's rows
    vec3 model = in_weights.x * a + in_weights.y * b + in_weights.z * c + u_scale * (frame * in_offset);
    v_model = model;
    vec4 p = u_view * vec4(model, 1.0);
    vec3 t = normalize(mat3(u_view) * (frame * in_tangent));
    vec3 n = normalize(mat3(u_view) * (frame * in_normal));
    vec3 v = normalize(-p.xyz);
    n = dot(n, v) < 0.0 ? -n : n;               // cards are seen from both sides
    vec3 light = rig_ambient(n) * 0.8;
    for (int i = 0; i < N_LIGHTS; ++i) {
        float tl = dot(t, L_DIR[i]);
        float wrap = max(dot(n, L_DIR[i]) * 0.5 + 0.5, 0.0);
        // coils have no one direction: wrapped Lambert instead of Kajiya-Kay
        light += L_COL[i] * (u_curl ? wrap * wrap : sqrt(max(1.0 - tl * tl, 0.0)) * wrap) * 0.8;
    }
    vec3 hv = normalize(L_DIR[0] + v);
    float th1 = dot(normalize(t + 0.08 * n), hv);
    float th2 = dot(normalize(t - 0.12 * n), hv);
    float lit = max(dot(n, L_DIR[0]) * 0.5 + 0.5, 0.0);
    vec3 spec = L_COL[0] * lit * u_shine * (pow(sqrt(max(1.0 - th1 * th1, 0.0)), 120.0) * 0.10
                                            + pow(sqrt(max(1.0 - th2 * th2, 0.0)), 40.0) * 0.12 * u_color * 6.0);
    // encoded here, not per fragment: the per-strand factors then scale the encoded
    // colour by their own 1/2.2 powers
    vec3 lit_base = u_color * light;
    v_diffuse = to_srgb(lit_base);
    v_spec = to_srgb(lit_base + spec) - v_diffuse;
    v_uv = in_uv;
    v_border = in_border;
    gl_Position = u_proj * p;
}
