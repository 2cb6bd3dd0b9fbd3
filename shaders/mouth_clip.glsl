// The mouth's solid parts (teeth, gums, tongue) show only through the mouth's opening:
// a fragment outside the inner lip contour, projected to window pixels, is discarded
// (where a strong pose pushes a tooth through the skin, the skin shows, not the tooth).
#define MOUTH_CLIP_MAX 48             // render/scene.py MOUTH_CLIP_MAX
uniform int u_clip_n;                  // points of the contour; 0: no clipping
uniform vec2 u_clip[MOUTH_CLIP_MAX];   // the contour, window pixels

bool outside_mouth(vec2 p) {
    if (u_clip_n < 3) {
        return false;
    }
    bool inside = false;
    int j = u_clip_n - 1;
    for (int i = 0; i < u_clip_n; i++) {
        vec2 a = u_clip[i];
        vec2 b = u_clip[j];
        if ((a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x) {
            inside = !inside;
        }
        j = i;
    }
    return !inside;
}
