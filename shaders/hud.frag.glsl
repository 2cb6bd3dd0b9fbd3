#version 330 core
// The on-screen overlay: a premultiplied-alpha RGBA texture.
in vec2 v_uv;
uniform sampler2D u_image;
out vec4 f_color;
void main() {
    f_color = texture(u_image, v_uv);
}
