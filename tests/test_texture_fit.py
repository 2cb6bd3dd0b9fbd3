"""Texture fitting from a photo and its feature-point texture coordinates."""
import json
import os

import numpy as np
import pytest
from conftest import DATA, load_png
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.face.head import MATERIALS
from mpeg4face.decoder.fdp.definition import load_references, FaceDefinition, parse_fdp, read_fdp
from mpeg4face.decoder.fdp.image_file import read_image
from mpeg4face.decoder.personalise.colour import rgb_to_hls, srgb_to_linear
from mpeg4face.decoder.personalise.cylindrical import head_cylinder
from mpeg4face.decoder.personalise.pipeline import personalise
from mpeg4face.decoder.personalise.texture_fit import (
    expanded_triangulation,
    fit_texture,
    load_texture_parts,
    recolour_eye,
    texture_labels,
)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(ROOT, "samples", "astronaut.json")


@pytest.fixture(scope="module")
def astronaut(head):
    fdp = read_fdp(SAMPLE)
    res = personalise(head, fdp)
    return fdp, res.head, read_image(fdp.texture_image)


def _atlas_px(tex, uv):
    h, w = tex.atlas.shape[:2]
    return uv * (w, h)


def test_every_vertex_has_coordinates_inside_the_atlas(astronaut):
    _, head, _ = astronaut
    t = head.texture
    assert np.all(np.isfinite(t.uv)) and t.uv.min() >= 0 and t.uv.max() <= 1
    assert set(np.unique(t.vertex)) == set(range(head.n_vertices))     # every vertex is drawn
    assert np.array_equal(t.vertex[t.triangles], head.triangles)       # same triangles, split only


def test_the_expanded_triangulation_covers_every_projected_vertex(astronaut):
    fdp, head, _ = astronaut
    # (the lower inner lip points meet the upper ones on the closed head: left out here)
    labels = [k for k in texture_labels(head, fdp.texture_coords) if k not in ("2.3", "2.8", "2.9")]
    fp = head.feature_point_positions()
    cyl = head_cylinder(head.positions)
    P = cyl.project(np.array([fp[k] for k in labels]))
    T = np.array([fdp.texture_coords[k] for k in labels])
    et = expanded_triangulation(P, T, 2 * np.pi * cyl.radius)
    assert et.covers(cyl.project(head.positions)).all()
    # the given points keep their coordinates exactly, copies continue them
    assert np.abs(et.interpolate(P) - T).max() < 1e-9
    # without copies the photo's few points would leave most of the head uncovered
    from scipy.spatial import Delaunay
    skin = cyl.project(head.positions[head.part("skin")])
    assert (Delaunay(P).find_simplex(skin) < 0).mean() > 0.3


def test_orthographic_expansion_covers_the_front_view(head):
    fp = head.feature_point_positions()
    labels = ["3.5", "3.6", "9.3", "8.3", "8.4", "2.1", "11.1", "4.5", "4.6"]
    P = np.array([fp[k][:2] for k in labels])
    T = (P - P.min(0)) / np.ptp(P, axis=0) * 0.6 + 0.2
    et = expanded_triangulation(P, T, None)
    assert et.covers(head.positions[:, :2]).all()
    assert np.abs(et.interpolate(P) - T).max() < 1e-9


def test_feature_points_land_on_their_texture_coordinates(astronaut):
    """The atlas position under each feature point (through its anchor triangle's render
    vertices) is where the FDP put it in the photo, within a pixel of the photo."""
    fdp, head, img = astronaut
    t = head.texture
    fps = head.feature_points
    ih, iw = img.shape[:2]
    # atlas px of photo px: a translation (the canvas is at the photo's scale here)
    vert_uv = {}
    photo = t.chart == 0
    for k, v in zip(t.vertex[photo], _atlas_px(t, t.uv)[photo]):
        vert_uv.setdefault(int(k), v)                                   # the copy on this side of the wrap
    offsets = []
    for label in texture_labels(head, fdp.texture_coords):
        i = fps.index(label)
        w = fps.weights[i]
        if label in ("3.5", "3.6"):
            continue
        a = sum(wk * vert_uv[int(vk)] for vk, wk in zip(fps.vertices[i], w) if wk)
        u, v = fdp.texture_coords[label]
        offsets.append(a - (u * iw, (1 - v) * ih))
    offsets = np.array(offsets)
    shift = np.median(offsets, axis=0)
    errs = np.linalg.norm(offsets - shift, axis=1)
    assert np.median(errs) < 0.1 and errs.max() < 2.5, errs


def test_the_photo_shows_only_inside_its_feature_points_and_skin_fills_the_rest(astronaut):
    fdp, head, img = astronaut
    t = head.texture
    px = _atlas_px(t, t.uv)
    atlas = t.atlas.astype(float) / 255
    skin_srgb = t.atlas[np.clip(px[:, 1].astype(int), 0, t.atlas.shape[0] - 1),
                        np.clip(px[:, 0].astype(int), 0, t.atlas.shape[1] - 1)]
    # the back of the head is the photo's skin colour, not its background (grey, flag, hair)
    back = t.vertex[(head.positions[t.vertex, 2] < head.positions[:, 2].min() + 0.3)
                    & (head.material[t.vertex] == MATERIALS["skin"])]
    assert len(back) > 50
    sel = np.isin(t.vertex, back)
    colours = srgb_to_linear(skin_srgb[sel] / 255.0)
    assert np.abs(colours - t.skin_color).max(axis=1).mean() < 0.03
    # the skin colour is a skin colour of this photo (warm, mid lightness)
    h, l, s = rgb_to_hls(skin_srgb[sel].mean(0) / 255.0)
    assert (h < 0.12 or h > 0.95) and 0.45 < l < 0.9 and s > 0.15
    # and the nose tip shows the photo's own nose-tip pixel
    i = int(np.argmax(head.positions[:4375, 2]))
    k = np.flatnonzero(t.vertex == i)[0]
    u, v = fdp.texture_coords["9.3"]
    photo = img[int((1 - v) * img.shape[0]), int(u * img.shape[1])] / 255.0
    assert np.abs(atlas[int(px[k, 1]), int(px[k, 0])] - photo).max() < 0.12


def _inside_polygon(pts, poly):
    x, y = pts[:, 0], pts[:, 1]
    inside = np.zeros(len(pts), bool)
    j = len(poly) - 1
    for i in range(len(poly)):
        xi, yi = poly[i]
        xj, yj = poly[j]
        cross = ((yi > y) != (yj > y)) & (x < (xj - xi) * (y - yi) / (yj - yi + 1e-300) + xi)
        inside ^= cross
        j = i
    return inside


def test_teeth_between_parted_lips_are_not_mapped(astronaut):
    fdp, head, img = astronaut
    t = head.texture
    ih, iw = img.shape[:2]
    order = ["2.5", "2.7", "2.2", "2.6", "2.4", "2.8", "2.3", "2.9"]         # the inner lip contour
    poly_px = np.array([(fdp.texture_coords[k][0] * iw, (1 - fdp.texture_coords[k][1]) * ih) for k in order])
    # atlas px -> photo px: the canvas is the photo translated (same scale)
    fps = head.feature_points
    px = _atlas_px(t, t.uv)
    first = {}
    for r, v in enumerate(t.vertex):
        first.setdefault(int(v), r)
    i = fps.index("9.3")
    anchor = int(fps.vertices[i][np.argmax(fps.weights[i])])
    u, v = fdp.texture_coords["9.3"]
    shift = np.array([u * iw, (1 - v) * ih]) - px[first[anchor]]
    skin_rows = np.array([first[v] for v in range(head.part("skin").stop)
                          if head.material[v] == MATERIALS["skin"]])
    photo_px = px[skin_rows] + shift
    # no skin vertex samples the photo inside the opening, more than a pixel from its edge
    inside = _inside_polygon(photo_px, poly_px)
    a, b = poly_px, np.roll(poly_px, -1, axis=0)
    d = b - a
    t_ = np.clip(np.einsum("nke,ke->nk", photo_px[:, None] - a[None], d) / (d * d).sum(1), 0, 1)
    edge = np.linalg.norm(photo_px[:, None] - (a[None] + t_[..., None] * d[None]), axis=2).min(axis=1)
    assert np.sum(inside & (edge > 1.0)) == 0, photo_px[inside & (edge > 1.0)]
    assert np.ptp(poly_px[:, 1]) > 5          # the sample's photo really shows parted lips


def test_no_triangle_stretches_the_photo_across_the_atlas(astronaut):
    """Texture seams are split: no triangle maps onto a long strip of the photo.  Long
    triangles exist only where the azimuth means little (the crown, the neck cap) and
    the atlas there is the plain skin fill."""
    _, head, _ = astronaut
    t = head.texture
    px = _atlas_px(t, t.uv)
    c = px[t.triangles]
    span = np.ptp(c, axis=1).max(1)
    photo = np.all(t.chart[t.triangles] == 0, axis=1)
    long = photo & (span > 0.1 * max(t.atlas.shape[:2]))
    fill = np.round(np.clip(np.asarray(t.skin_color), 0, 1) ** (1 / 2.2) * 255)
    w = np.linspace(0, 1, 9)
    for tri in c[long]:
        pts = np.concatenate([(1 - w)[:, None] * tri[a] + w[:, None] * tri[b] for a, b in ((0, 1), (1, 2), (2, 0))])
        cols = t.atlas[np.clip(pts[:, 1].astype(int), 0, t.atlas.shape[0] - 1),
                       np.clip(pts[:, 0].astype(int), 0, t.atlas.shape[1] - 1)].astype(float)
        assert np.abs(cols - fill).max() < 12, "a long triangle crosses the photo"
    assert long.sum() < 0.01 * photo.sum()
    # every other chart is compact
    other = ~np.any(t.chart[t.triangles] == 0, axis=1)
    assert span[other].max() < 0.25 * max(t.atlas.shape[:2])


def test_iris_colour_is_taken_from_the_photo_and_the_eye_picture_recoloured(astronaut):
    _, head, img = astronaut
    t = head.texture
    assert any("iris colour from the" in n for n in t.notes)
    h, l, s = rgb_to_hls(np.clip(np.asarray(t.iris_color), 0, 1) ** (1 / 2.2))
    assert h < 0.15 and l < 0.5                                       # her eyes are brown, not blue-grey
    x0, y0, x1, y1 = np.round(np.array(t.eye_rect) * np.tile(t.atlas.shape[1::-1], 2)).astype(int)
    eye = t.atlas[y0:y1, x0:x1].astype(float) / 255
    n = eye.shape[0]
    yy, xx = np.mgrid[0:n, 0:n]
    r = np.hypot((xx + 0.5) / n * 2 - 1, 1 - (yy + 0.5) / n * 2) * t.eye_theta_max
    ring = (r > t.eye_pupil_angle * 1.3) & (r < t.eye_iris_angle * 0.8)
    got = rgb_to_hls(eye[ring].mean(0))
    want = rgb_to_hls(np.clip(np.asarray(t.iris_color), 0, 1) ** (1 / 2.2))
    assert abs((got[0] - want[0] + 0.5) % 1 - 0.5) < 0.04


def test_recolour_eye_keeps_the_sclera_and_hits_the_target():
    parts = load_texture_parts()
    pic, layout = parts["eye_picture"], parts["eye"]
    green = np.array([0.08, 0.20, 0.06])
    out = recolour_eye(pic, layout, green)
    n = pic.shape[0]
    yy, xx = np.mgrid[0:n, 0:n]
    r = np.hypot((xx + 0.5) / n * 2 - 1, 1 - (yy + 0.5) / n * 2) * layout["theta_max"]
    sclera = r > layout["iris_angle"] * 1.1
    assert np.array_equal(out[sclera], pic[sclera])
    iris = (r > layout["pupil_angle"] * 1.2) & (r < layout["iris_angle"] * 0.9)
    hue = rgb_to_hls(out[iris].astype(float).mean(0) / 255)[0]
    assert abs(hue - rgb_to_hls(green ** (1 / 2.2))[0]) < 0.03


def test_textured_render_matches_its_reference(ctx, astronaut):
    from mpeg4face.render.offscreen import OffscreenRenderer

    _, head, _ = astronaut
    r = OffscreenRenderer((256, 256), samples=4, head=head, ctx=ctx)
    try:
        img = r.render(view="front")
        untextured = OffscreenRenderer((256, 256), samples=4, head=_untextured(head), ctx=ctx)
        plain = untextured.render(view="front")
        untextured.release()
    finally:
        r.release()
    ref = load_png(os.path.join(DATA, "textured_astronaut_front_256.png"))
    d = np.abs(img.astype(int) - ref.astype(int))
    assert d.mean() < 2.0 and np.percentile(d, 99) < 40, d.mean()
    # the texture shows: the face differs from the untextured head, the eyes are brown
    assert np.abs(img.astype(int) - plain.astype(int)).mean() > 3


def _untextured(head):
    from dataclasses import replace

    return replace(head, texture=None, _cache={})


@pytest.mark.parametrize("case, words", [
    ("few", "at least 4"),
    ("no image", "no texture image"),
    ("missing image", "not found"),
    ("not an image", "not an image"),
])
def test_bad_texture_input(head, tmp_path, case, words):
    pts = {k: v for k, v in head.feature_point_positions().items() if k in ("2.1", "9.3", "3.5", "3.6", "8.3", "8.4")}
    tex = {k: np.array([0.5, 0.5]) + 0.01 * np.arange(2) * i for i, k in enumerate(pts)}
    image = None
    if case == "few":
        tex = dict(list(tex.items())[:3])
        image = str(tmp_path / "ok.png")
        from PIL import Image
        Image.new("RGB", (64, 64)).save(image)
    elif case == "missing image":
        image = str(tmp_path / "none.png")
    elif case == "not an image":
        image = str(tmp_path / "face.png")
        (tmp_path / "face.png").write_text("not a PNG")
    fdp = FaceDefinition(dict(pts), "face.json", texture_coords=tex, texture_image=image)
    with pytest.raises(InputError, match=words):
        personalise(head, load_references(fdp))       # the image is read first, then fitted


def test_texture_coordinates_outside_the_unit_square_are_rejected():
    with pytest.raises(InputError, match=r"outside \[0, 1\]") as e:
        parse_fdp('{"feature_points": {"2.1": [0,0,0], "2.2": [1,0,0], "9.3": [0,1,0], "3.5": [0,0,1]},'
                  ' "texture": {"image": "x.png", "coords": {"2.1": [0.5, 1.2]}}}', "t.json")
    assert e.value.source == "t.json"
    vrml = ("FDP { featurePointsCoord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0, 0 0 1 ] }\n"
            " textureCoord TextureCoordinate { point [ 0.5 0.5,\n -0.2 0.5 ] } }")
    with pytest.raises(InputError, match="feature point 2.2") as e:
        parse_fdp(vrml, "t.wrl")
    assert e.value.line == 3


def test_vrml_fdp_with_an_image_texture_in_the_scene_graph():
    fdp = read_fdp(os.path.join(ROOT, "samples", "astronaut.wrl"))
    assert fdp.texture_image.endswith(os.path.join("samples", "astronaut.png"))
    assert len(fdp.texture_coords) == len(read_fdp(SAMPLE).texture_coords)
    assert not fdp.use_ortho_texture


def test_orthographic_texture_is_honoured(head):
    fdp = read_fdp(SAMPLE)
    img = read_image(fdp.texture_image)
    cyl = fit_texture(head, fdp.texture_coords, img, ortho=False)
    ortho = fit_texture(head, fdp.texture_coords, img, ortho=True)
    assert not np.allclose(cyl.uv[: len(ortho.uv)], ortho.uv[: len(cyl.uv)])
    # no wrap in the orthographic view: no vertex is split for a seam at the back
    assert len(ortho.vertex) < len(cyl.vertex)


def test_animated_textured_head_renders_with_multisampling(tmp_path):
    """Frame 24 of the speech sample on the astronaut head once made llvmpipe spin for
    minutes (anisotropic filtering of a sliver triangle under 4x MSAA)."""
    from conftest import run_cli

    out = tmp_path / "f24.png"
    neutral = tmp_path / "f0.png"
    for frame, path in ((24, out), (0, neutral)):
        proc = run_cli("render", "--fdp", SAMPLE, "--fap", os.path.join(ROOT, "samples", "speech.fap"),
                       "--frame", str(frame), "--samples", "4", "--out", str(path), timeout=60)
        assert proc.returncode == 0, proc.stderr
    a, b = load_png(str(out)).astype(int), load_png(str(neutral)).astype(int)
    h, w = a.shape[:2]
    mouth = (slice(int(0.62 * h), int(0.78 * h)), slice(int(0.35 * w), int(0.65 * w)))
    assert np.abs(a[mouth] - b[mouth]).mean() > 5       # the lips moved on the textured face


@pytest.mark.parametrize("texture, words", [
    ({"image": 5, "coords": {}}, "must be a file name"),
    ({"image": "x.png", "coords": [[0.5, 0.5]]}, "must be {"),
    ({"image": "x.png", "coords": {}, "orthographic": "false"}, "true or false"),
])
def test_malformed_json_texture_sections(texture, words):
    doc = {"feature_points": {"2.1": [0, 0, 0], "2.2": [1, 0, 0], "9.3": [0, 1, 0], "3.5": [0, 0, 1]},
           "texture": texture}
    with pytest.raises(InputError, match=words) as e:
        parse_fdp(json.dumps(doc), "t.json")
    assert e.value.source == "t.json"


@pytest.mark.parametrize("spread", ["point", "line"])
def test_degenerate_texture_coordinates_are_an_error_naming_the_fdp(head, spread):
    fdp = read_fdp(SAMPLE)
    labels = list(fdp.texture_coords)
    for i, k in enumerate(labels):
        fdp.texture_coords[k] = np.array([0.5, 0.5]) if spread == "point" else np.array([0.2 + 0.6 * i / len(labels)] * 2)
    with pytest.raises(InputError, match="one place or on one line") as e:
        personalise(head, fdp)
    assert e.value.source == fdp.source


def test_coordinates_far_outside_the_photo_keep_the_atlas_small(head):
    """Four points at the corners of the image around the mouth: the affine continuation
    runs far out, but the atlas stays bounded (the fill beyond the photo is skin)."""
    fdp = read_fdp(SAMPLE)
    fdp.texture_coords = {"2.4": np.array([0.0, 0.0]), "2.5": np.array([1.0, 1.0]), "2.2": np.array([0.0, 1.0]),
                          "2.3": np.array([1.0, 0.0])}
    img = read_image(fdp.texture_image)
    out = personalise(head, fdp).head.texture
    assert max(out.atlas.shape[:2]) <= 3 * max(img.shape[:2])
    assert np.isfinite(out.uv).all() and (out.uv >= 0).all() and (out.uv <= 1).all()


def test_sixteen_bit_greyscale_images_keep_their_tones(tmp_path):
    from PIL import Image

    grey = np.asarray(Image.open(read_fdp(SAMPLE).texture_image).convert("L"))
    path = tmp_path / "g16.png"
    Image.fromarray(grey.astype(np.uint16) * 257).save(path)
    assert Image.open(path).mode.startswith("I")
    got = read_image(str(path))
    assert got.shape == grey.shape + (3,)
    assert np.abs(got[..., 0].astype(int) - grey).max() <= 1
