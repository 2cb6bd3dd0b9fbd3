#version 330 core
// Hair, eyebrow and eyelash cards (MakeHuman proxies): positions and strand tangents
// arrive per frame; lighting is per fragment (Kajiya-Kay, from the tangent alone).
uniform mat4 u_view;
uniform mat4 u_proj;

in vec3 in_position;    // model units
in vec3 in_tangent;     // unit strand direction, model space
in vec3 in_normal;      // unit card normal, model space
in vec2 in_uv;

out vec3 v_view;        // view-space position
out vec3 v_tangent;
out vec3 v_normal;
out vec2 v_uv;

void main() {
    vec4 p = u_view * vec4(in_position, 1.0);
    v_view = p.xyz;
    v_tangent = mat3(u_view) * in_tangent;
    v_normal = mat3(u_view) * in_normal;
    v_uv = in_uv;
    gl_Position = u_proj * p;
}
