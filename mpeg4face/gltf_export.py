"""glTF 2.0 export: the (personalised) head with its FAPs as morph targets and joints,
optionally with a FAP stream as an animation, for glTF viewers, three.js, Blender,
Unity and Unreal.

What the file holds (built with ``pygltflib``; one binary buffer):

* **One mesh** of every part of the head (one primitive; vertex colours, or the texture
  atlas of a textured head), with normals; with a look, one more primitive per hair,
  eyebrow and eyelash proxy (:func:`_proxy_primitives`).
* **Joints** for what the rig does rigidly (:func:`~.decoder.personalise.bake.sample_rig`):
  ``head_yaw`` at 7.1 (FAP 49) with ``head_pitch_roll`` under it (48 then 50, so the head
  turns as ``yaw @ pitch @ roll``), ``eye_l`` / ``eye_r`` at the eyeball centres (yaw
  then pitch; thrust as translation) and ``jaw`` at the chin 2.1 (open_jaw turns it
  about x; open_jaw, thrust_jaw and shift_jaw translate it), all under ``root``.  Every
  vertex is bound to one joint with weight 1: skin and upper teeth to
  ``head_pitch_roll``, eyes to theirs, lower teeth and tongue to ``jaw``.
* **Morph targets** for everything else, named by the standard: a FAP whose field is
  linear (the lips, brows, cheeks, nose, ears) is one target, ``raise_b_midlip``, at
  FAP value 1024 (weight = value / 1024, negative for negative values).  A FAP that
  moves vertices nonlinearly (the eyelids over the eyeballs, the jaw's pull on the
  skin, the tongue's roll, the lower neck that turns less than the head) is one target
  per sampled interval, ``close_t_l_eyelid[0:270]``, whose weight runs 0..1 across it.
  After them come **Apple ARKit's 52 blendshapes** (``jawOpen``, ``eyeBlinkLeft``, ... in
  Apple's spelling), each the rig's pose for the FAP vector the ARKit table gives it
  (``docs/arkit.md``), so the head drops into any ARKit-driven tool; the FAP animation
  leaves their weights at 0.  ``mesh.extras.targetNames`` lists the names (three.js and
  Blender read them); ``mesh.extras.mpeg4face`` says which FAP and interval each is.
* **An animation** (``--fap``): morph weights and joint rotations / translations per
  frame, linear between frames, from the stream as the player resolves it.

Units: model units (decimetres for the generic head), radians; +y up, +z forward.
"""
from __future__ import annotations

import base64
import json

import numpy as np

from .decoder.face import tables

__all__ = ["JOINTS", "LINEAR_WEIGHT_SCALE", "build_gltf", "gltf_bytes", "head_glb", "viewer_look"]

#: a linear FAP's morph target is its displacement at this FAP value (FAP units)
LINEAR_WEIGHT_SCALE = 1024.0
#: the joints: name -> (the rig transform it carries, its parent); the root carries none
JOINTS = {"root": (None, None), "head_yaw": ("HeadYaw", "root"), "head_pitch_roll": ("HeadPitchRoll", "head_yaw"),
          "eye_l": ("EyeL", "head_pitch_roll"), "eye_r": ("EyeR", "head_pitch_roll"),
          "jaw": ("Jaw", "head_pitch_roll")}
#: the joint each part is bound to
_PART_JOINT = {"skin": "head_pitch_roll", "teeth_upper": "head_pitch_roll", "eye_l": "eye_l", "eye_r": "eye_r",
               "teeth_lower": "jaw", "tongue": "jaw"}
#: sampling of the nonlinear FAPs for morph targets: the bound (fraction of the head's height), splits per FAP
GLTF_TOLERANCE = 5e-4
GLTF_SPLITS = 10
#: a FAP's two sides are one linear target when they differ by less than this over the range
#: (a fraction of the head's height)
LINEAR_MERGE = 2e-6
#: the head rotations' morph targets (the lower neck's) cover +-60 degrees, where heads turn
#: (beyond it the neck keeps the last interval's shape while the joints turn on)
HEAD_TURN_LIMIT = np.pi / 3


def _quaternion(R: np.ndarray) -> list[float]:
    """(x, y, z, w) of a rotation matrix."""
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q, float)
    q /= np.linalg.norm(q)
    return (q if q[3] >= 0 else -q).tolist()


def _morphs(sampled, height: float) -> list[dict]:
    """Morph targets: name, FAP, kind ("linear": weight = value / scale; "interval":
    weight 0..1 across [lo, hi]), and the (N, 3) displacement."""
    out = []
    for fap, fs in sorted(sampled.faps.items()):
        name = tables.fap(fap).name
        b, slopes = fs.borders, fs.slopes
        pos = b[:-1] >= 0
        # one field on both sides (to the rig's float32 rounding over the range): one target
        reach = float(np.abs(b).max())
        if np.abs(slopes - slopes[:, -1:]).max() * reach <= LINEAR_MERGE * height:
            out.append({"name": name, "fap": fap, "kind": "linear", "scale": LINEAR_WEIGHT_SCALE,
                        "target": slopes[:, -1] * LINEAR_WEIGHT_SCALE})
            continue
        for i in range(len(b) - 1):
            lo, hi = float(b[i]), float(b[i + 1])
            width = hi - lo
            # from 0 outwards: a positive interval's target is the motion from lo to hi, a
            # negative one's from hi down to lo (both weights then run 0..1)
            target = slopes[:, i] * (width if pos[i] else -width)
            out.append({"name": f"{name}[{lo:g}:{hi:g}]", "fap": fap, "kind": "interval", "lo": lo, "hi": hi,
                        "target": target})
    return out


def morph_weights(morphs: list[dict], values: np.ndarray) -> np.ndarray:
    """``(F, M)`` morph weights for ``(F, 68)`` clamped FAP values."""
    v = np.atleast_2d(values)
    w = np.zeros((len(v), len(morphs)), np.float32)
    for k, m in enumerate(morphs):
        if m["kind"] == "arkit":
            continue                                 # driven by ARKit coefficients, not by FAPs
        f = v[:, m["fap"] - 1]
        if m["kind"] == "linear":
            w[:, k] = f / m["scale"]
        elif m["lo"] >= 0:
            w[:, k] = (np.clip(f, m["lo"], m["hi"]) - m["lo"]) / (m["hi"] - m["lo"])
        else:
            w[:, k] = (m["hi"] - np.clip(f, m["lo"], m["hi"])) / (m["hi"] - m["lo"])
    return w


def joint_pose(sampled, values: np.ndarray, rest: dict) -> dict:
    """Each joint's local (translation (3,), rotation (3, 3)) for one frame's clamped FAP
    values (``rest``: the joints' rest translations)."""
    out = {}
    for name, (tname, _) in JOINTS.items():
        if tname is None:
            out[name] = (rest[name], np.eye(3))
            continue
        R, shift = sampled.transforms[tname].motion(values)
        out[name] = (rest[name] + shift, R)
    return out


def _joint_spec(sampled, rest: dict) -> dict:
    """How each joint follows the FAPs, for players that drive the file with FAP values
    (the browser viewer): its rest translation (model units), its rotations (FAP, unit
    axis, radians per FAP unit; composed in FAP order) and translations (FAP, model
    units per FAP unit; added to the rest); an empty list is left out of the file.
    :func:`joint_pose` in data."""
    out = {}
    for name, (tname, _) in JOINTS.items():
        if tname is None:
            continue
        t = sampled.transforms[tname]
        out[name] = {"rest": [float(c) for c in rest[name]],
                     "rotations": [[int(f), *(float(a) for a in axis), float(rate)]
                                   for f, axis, rate in sorted(t.rotations, key=lambda r: r[0])],
                     "translations": [[int(f), *(float(c) for c in d)] for f, d in t.translations]}
    return out


def _feature_point_spec(head, vmap: np.ndarray) -> dict:
    """The feature points on the file's vertices: label -> vertices (indices into the
    file's vertex list), weights and offset (model units), so a player can follow them
    (a point off the surface along its normal is given at its surface anchor)."""
    first = np.full(head.n_vertices, -1, np.int64)
    first[vmap[::-1]] = np.arange(len(vmap))[::-1]
    fp = head.feature_points
    out = {}
    for k, label in enumerate(fp.labels):
        w = fp.weights[k]
        used = w != 0
        out[label] = {"vertices": [int(first[v]) for v in fp.vertices[k][used]],
                      "weights": [float(x) for x in w[used]], "offset": [float(c) for c in fp.offsets[k]]}
    return out


def _normals(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    p = positions[triangles]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    out = np.zeros_like(positions)
    for k in range(3):
        np.add.at(out, triangles[:, k], n)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.where(length > 0, out / np.maximum(length, 1e-30), np.array([0.0, 0.0, 1.0]))


#: the weight at which a proxy's linear morph target is taken (FAP value 200 / 1024)
PROXY_SECANT = 200.0 / LINEAR_WEIGHT_SCALE
#: the strand textures of the proxies' materials: texels per strand, and rows
STRAND_TEXELS = 4
STRAND_ROWS = 4


def _strand_png(kind: str) -> tuple[bytes, float]:
    """A strand texture for one kind of proxy (the renderer's procedural strands, baked:
    ``render.proxies`` widths, opacities and the same hash), RGBA PNG bytes, and the
    factor its tone was divided by (texture values stay within 1)."""
    import io

    from PIL import Image

    from .decoder.personalise.colour import linear_to_srgb
    from .render import proxies as rp

    strands = round(rp.STRANDS[kind])
    w = 1 << int(np.ceil(np.log2(strands * STRAND_TEXELS)))
    s = (np.arange(w) + 0.5) / w * strands
    ident = np.floor(s)
    f = s - ident

    def h(p):
        p = np.modf(p * 0.1031)[0]
        p = p * (p + 33.33)
        p = p * (p + p)
        return np.modf(p)[0]

    lo, hi = rp.WIDTH[kind]
    width = lo + (hi - lo) * h(ident)
    edge = 0.3 * width
    a = np.clip(f / edge, 0, 1) ** 2 * (3 - 2 * np.clip(f / edge, 0, 1))
    b = np.clip((width - f) / edge, 0, 1) ** 2 * (3 - 2 * np.clip((width - f) / edge, 0, 1))
    cover = a * b
    alpha = (rp.MIN_ALPHA[kind] + (1 - rp.MIN_ALPHA[kind]) * cover) * (0.85 + 0.15 * h(ident + 17.0)) * rp.OPACITY[kind]
    tone = (0.7 + 0.55 * h(ident + 3.0)) * (0.55 + 0.45 * cover)        # linear, as the shader's
    top = 1.25
    rgb = linear_to_srgb(np.clip(tone / top, 0, 1))
    row = np.c_[np.repeat(rgb[:, None], 3, axis=1), alpha[:, None]]
    img = np.repeat(row[None], STRAND_ROWS, axis=0)
    png = io.BytesIO()
    Image.fromarray((np.clip(img, 0, 1) * 255).round().astype(np.uint8), "RGBA").save(png, format="PNG")
    return png.getvalue(), top


def _proxy_primitives(doc, g, view, accessor, head, look, morphs: list[dict], joint: int) -> list:
    """One primitive per proxy of ``look`` (fitted to ``head``): its drawn vertices at
    rest, bound to ``joint`` (the head's), with a morph target for every one of the
    head's (``morphs``): the proxy posed on the head moved by that target, less its rest
    (so the brows ride the brow FAPs and the lashes the lids); a material of the kind's
    colour and a baked strand texture (alpha masked)."""
    from .decoder.face.proxies import ProxySet

    proxies = look.proxies(head)
    rest = np.asarray(head.positions, np.float64)
    pset = ProxySet(proxies)
    at_rest = pset.pose(rest)[0]
    # the offsets keep their rest scale: a target that moves a scale reference vertex
    # (the jaw) must not move every vertex of the cut a little
    scales = [p.scale(rest) for p in proxies]
    # a card held away from the skin swings with its triangle's turn, not in proportion
    # to the weight: a linear target (weight = value / 1024) is the secant at a typical
    # weight (FAP value 200), an interval's (a short stretch the head's field is linear
    # on) and an ARKit shape's at weight 1
    moved = [None] * len(morphs)
    chains = {}
    for k, m in enumerate(morphs):
        if m["kind"] == "interval":
            # a FAP's intervals follow each other outwards from 0: each one's target is
            # the step from where the ones before it left the proxy
            chains.setdefault((m["fap"], m["lo"] >= 0), []).append(k)
            continue
        t = PROXY_SECANT if m["kind"] == "linear" else 1.0
        moved[k] = (pset.pose(rest + t * np.asarray(m["target"], np.float64), scales)[0] - at_rest) / t
    for (_, positive), ks in chains.items():
        ks.sort(key=lambda k: morphs[k]["lo"] if positive else -morphs[k]["hi"])
        head_at = rest.copy()
        before = at_rest
        for k in ks:
            head_at = head_at + np.asarray(morphs[k]["target"], np.float64)
            after = pset.pose(head_at, scales)[0]
            moved[k] = after - before
            before = after
    out = []
    kinds = {}
    for p, rng in zip(proxies, pset.ranges):
        if p.kind not in kinds:
            png, top = _strand_png(p.kind)
            doc.images.append(g.Image(bufferView=view(png), mimeType="image/png"))
            # no mipmaps: a mip level averages the strands' alpha with the gaps between
            # them, below the cutoff at a face's size on screen, and brows and lashes
            # vanish; sampled without, each pixel is a strand or a gap, as the renderer's
            # procedural strands are
            doc.samplers.append(g.Sampler(magFilter=g.LINEAR, minFilter=g.LINEAR))
            doc.textures.append(g.Texture(sampler=len(doc.samplers) - 1, source=len(doc.images) - 1))
            colour = [float(min(1.0, c * top)) for c in look.color_of(p, head.texture)]
            from .render.proxies import ALPHA_CUT, SHINE

            pbr = g.PbrMetallicRoughness(baseColorFactor=[*colour, 1.0], metallicFactor=0.0,
                                         roughnessFactor=float(0.75 - 0.25 * SHINE[p.kind]),
                                         baseColorTexture=g.TextureInfo(index=len(doc.textures) - 1))
            doc.materials.append(g.Material(name=p.kind, pbrMetallicRoughness=pbr, alphaMode=g.MASK,
                                            alphaCutoff=ALPHA_CUT, doubleSided=p.kind != "hair"))
            kinds[p.kind] = len(doc.materials)             # the face's material is inserted at 0 later
        pos = at_rest[rng]
        tri = np.asarray(p.triangles, np.int64)
        n = len(pos)
        attrs = g.Attributes(
            POSITION=accessor(pos.astype(np.float32), g.VEC3, g.FLOAT, g.ARRAY_BUFFER, True),
            NORMAL=accessor(_normals(pos, tri).astype(np.float32), g.VEC3, g.FLOAT, g.ARRAY_BUFFER),
            TEXCOORD_0=accessor(np.c_[p.uv[:, 0], 1.0 - p.uv[:, 1]].astype(np.float32), g.VEC2, g.FLOAT,
                                g.ARRAY_BUFFER),
            JOINTS_0=accessor(np.tile(np.array([joint, 0, 0, 0], np.uint8), (n, 1)), g.VEC4, g.UNSIGNED_BYTE,
                              g.ARRAY_BUFFER),
            WEIGHTS_0=accessor(np.tile(np.array([1, 0, 0, 0], np.float32), (n, 1)), g.VEC4, g.FLOAT,
                               g.ARRAY_BUFFER))
        targets = []
        for d in moved:
            dd = d[rng].astype(np.float32)
            dd[np.abs(dd) < 1e-7] = 0.0
            idx = np.flatnonzero(np.abs(dd).max(axis=1) > 0).astype(np.uint16 if n < 65536 else np.uint32)
            # the bounds of what the target holds: its zeros count unless every vertex moves
            zero = 0.0 if len(idx) < n else np.inf
            acc = g.Accessor(componentType=g.FLOAT, count=n, type=g.VEC3,
                             min=np.minimum(dd.min(axis=0), zero).astype(float).tolist(),
                             max=np.maximum(dd.max(axis=0), -zero).astype(float).tolist())
            acc.byteOffset = None
            if len(idx):
                acc.sparse = g.Sparse(count=len(idx),
                                      indices=g.AccessorSparseIndices(bufferView=view(idx.tobytes()),
                                                                      componentType=g.UNSIGNED_SHORT if n < 65536
                                                                      else g.UNSIGNED_INT),
                                      values=g.AccessorSparseValues(bufferView=view(np.ascontiguousarray(
                                          dd[idx]).tobytes())))
            doc.accessors.append(acc)
            targets.append(g.Attributes(POSITION=len(doc.accessors) - 1))
        prim = g.Primitive(attributes=attrs, indices=accessor(tri.astype(np.uint32).ravel(), g.SCALAR, g.UNSIGNED_INT,
                                                              g.ELEMENT_ARRAY_BUFFER, True),
                           material=kinds[p.kind], mode=g.TRIANGLES, extras={"proxy": p.name, "kind": p.kind})
        prim.targets = targets
        out.append(prim)
    return out


def build_gltf(head, rig, values: np.ndarray | None = None, fps: float = 25.0, name: str = "mpeg4face head",
               look=None, arkit: bool = True):
    """A ``pygltflib.GLTF2`` of ``head`` and its :class:`~.decoder.face.rig.FaceRig`;
    with ``values`` ``(F, 68)`` (FAP units, as :func:`~.decoder.stream.high_level.resolve_sequence`
    gives them) an animation of them at ``fps``; with ``look`` (a
    :class:`~.decoder.face.proxies.Look`) its hair, eyebrows and eyelashes as more
    primitives of the mesh (:func:`_proxy_primitives`); ``arkit=False`` leaves out
    ARKit's blendshapes (for a player that drives the file by FAP values alone)."""
    import pygltflib as g

    from .decoder.personalise.bake import eye_uv, sample_rig, vertex_colors
    from .decoder.personalise.colour import srgb_to_linear

    height = float(np.ptp(head.positions[:, 1]))
    turn = HEAD_TURN_LIMIT / tables.AU
    sampled = sample_rig(head, rig, GLTF_TOLERANCE * height, GLTF_SPLITS, {f: (-turn, turn) for f in (48, 49, 50)})
    morphs = _morphs(sampled, height)
    # the second set: Apple ARKit's 52 blendshapes, each the rig's pose for its FAP vector
    # (tables.arkit_faps) less the rest pose, so ARKit-driven tools drive the head directly
    rest_positions = np.asarray(head.positions, np.float64)
    for shape, row in zip(tables.ARKIT_NAMES, tables.arkit_faps()) if arkit else ():
        target = (np.asarray(rig.pose(row).positions, np.float64) - rest_positions) if row.any() \
            else np.zeros_like(rest_positions)
        target[np.abs(target) < 1e-6] = 0.0
        morphs.append({"name": shape, "fap": None, "kind": "arkit", "target": target})
    tex = head.texture
    if tex is not None:
        vmap = np.asarray(tex.vertex, np.int64)
        triangles = np.asarray(tex.triangles, np.uint32)
        uv = np.asarray(tex.uv, np.float64).copy()
        for part in ("eye_l", "eye_r"):
            a, b = head.part_ranges[part]
            sel = (vmap >= a) & (vmap < b)
            uv[sel] = eye_uv(head, slice(0, head.n_vertices), tex.eye_rect, float(tex.eye_theta_max),
                             float(tex.eye_iris_angle), float(tex.eye_pupil_angle))[vmap[sel]]
    else:
        vmap = np.arange(head.n_vertices)
        triangles = np.asarray(head.triangles, np.uint32)
        uv = None
    positions = np.asarray(head.positions, np.float64)[vmap]
    normals = _normals(positions, triangles.astype(np.int64))
    joint_names = list(JOINTS)
    part_of = np.empty(head.n_vertices, np.int64)
    for part, joint in _PART_JOINT.items():
        a, b = head.part_ranges[part]
        part_of[a:b] = joint_names.index(joint)
    joints = np.zeros((len(vmap), 4), np.uint8)
    joints[:, 0] = part_of[vmap]
    weights = np.zeros((len(vmap), 4), np.float32)
    weights[:, 0] = 1.0
    # joint positions at rest (world) and their local translations
    world = {"root": np.zeros(3)}
    for jname, (tname, _) in JOINTS.items():
        if tname is not None:
            world[jname] = np.asarray(sampled.transforms[tname].center, float)
    rest = {j: world[j] - (world[p] if p else 0.0) for j, (_, p) in JOINTS.items()}

    blob = bytearray()
    doc = g.GLTF2(asset=g.Asset(generator="mpeg4face", version="2.0"))

    def view(data: bytes, target=None) -> int:
        while len(blob) % 4:
            blob.append(0)
        doc.bufferViews.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data), target=target))
        blob.extend(data)
        return len(doc.bufferViews) - 1

    def accessor(array: np.ndarray, kind: str, ctype: int, target=None, minmax: bool = False) -> int:
        a = np.ascontiguousarray(array)
        acc = g.Accessor(bufferView=view(a.tobytes(), target), componentType=ctype, count=len(a), type=kind)
        if minmax:
            acc.min = np.atleast_1d(a.min(axis=0)).astype(float).tolist()
            acc.max = np.atleast_1d(a.max(axis=0)).astype(float).tolist()
        doc.accessors.append(acc)
        return len(doc.accessors) - 1

    attrs = g.Attributes(
        POSITION=accessor(positions.astype(np.float32), g.VEC3, g.FLOAT, g.ARRAY_BUFFER, True),
        NORMAL=accessor(normals.astype(np.float32), g.VEC3, g.FLOAT, g.ARRAY_BUFFER),
        JOINTS_0=accessor(joints, g.VEC4, g.UNSIGNED_BYTE, g.ARRAY_BUFFER),
        WEIGHTS_0=accessor(weights, g.VEC4, g.FLOAT, g.ARRAY_BUFFER))
    if uv is not None:
        attrs.TEXCOORD_0 = accessor(uv.astype(np.float32), g.VEC2, g.FLOAT, g.ARRAY_BUFFER)
    else:
        colors = srgb_to_linear(vertex_colors(head))[vmap]
        attrs.COLOR_0 = accessor(colors.astype(np.float32), g.VEC3, g.FLOAT, g.ARRAY_BUFFER)
    # morph targets: sparse accessors (only the vertices a target moves)
    targets = []
    index_type = g.UNSIGNED_SHORT if len(vmap) < 65536 else g.UNSIGNED_INT
    for m in morphs:
        d = np.asarray(m["target"], np.float32)[vmap]
        moved = np.flatnonzero(np.abs(d).max(axis=1) > 0).astype(np.uint16 if index_type == g.UNSIGNED_SHORT
                                                                  else np.uint32)
        acc = g.Accessor(componentType=g.FLOAT, count=len(vmap), type=g.VEC3,
                         min=np.minimum(d.min(axis=0), 0).astype(float).tolist(),
                         max=np.maximum(d.max(axis=0), 0).astype(float).tolist())
        acc.byteOffset = None                            # no bufferView: zeros, then the sparse values
        if len(moved):
            acc.sparse = g.Sparse(count=len(moved),
                                  indices=g.AccessorSparseIndices(bufferView=view(moved.tobytes()), componentType=index_type),
                                  values=g.AccessorSparseValues(bufferView=view(np.ascontiguousarray(d[moved]).tobytes())))
        doc.accessors.append(acc)
        targets.append({"POSITION": len(doc.accessors) - 1})
    prim = g.Primitive(attributes=attrs, indices=accessor(triangles.ravel(), g.SCALAR, g.UNSIGNED_INT,
                                                          g.ELEMENT_ARRAY_BUFFER, True),
                       material=0, mode=g.TRIANGLES)
    prim.targets = [g.Attributes(POSITION=t["POSITION"]) for t in targets]
    primitives = [prim]
    if look is not None and look.proxies() and look.fits(head):
        primitives += _proxy_primitives(doc, g, view, accessor, head, look, morphs, joint_names.index("head_pitch_roll"))
    names = [m["name"] for m in morphs]
    info = [{k: m[k] for k in ("fap", "kind", "scale", "lo", "hi") if k in m and m[k] is not None} for m in morphs]
    extras = {"targets": info, "units": head.units, "joints": _joint_spec(sampled, rest),
              "featurePoints": _feature_point_spec(head, vmap)}
    doc.meshes.append(g.Mesh(name="head", primitives=primitives, weights=[0.0] * len(morphs),
                             extras={"targetNames": names, "mpeg4face": extras}))
    pbr = g.PbrMetallicRoughness(baseColorFactor=[1, 1, 1, 1], metallicFactor=0.0, roughnessFactor=0.6)
    if tex is not None:
        import io

        from PIL import Image

        png = io.BytesIO()
        Image.fromarray(np.asarray(tex.atlas, np.uint8)).save(png, format="PNG")
        doc.images.append(g.Image(bufferView=view(png.getvalue()), mimeType="image/png"))
        doc.samplers.append(g.Sampler(magFilter=g.LINEAR, minFilter=g.LINEAR_MIPMAP_LINEAR))
        doc.textures.append(g.Texture(sampler=len(doc.samplers) - 1, source=len(doc.images) - 1))
        pbr.baseColorTexture = g.TextureInfo(index=len(doc.textures) - 1)
    doc.materials.insert(0, g.Material(name="face", pbrMetallicRoughness=pbr, doubleSided=True))
    # nodes: 0 the mesh, then the joints
    doc.nodes.append(g.Node(name="head", mesh=0, skin=0))
    jindex = {}
    for jname in joint_names:
        jindex[jname] = len(doc.nodes)
        doc.nodes.append(g.Node(name=jname, translation=rest[jname].tolist()))
    for jname, (_, parent) in JOINTS.items():
        if parent is not None:
            doc.nodes[jindex[parent]].children.append(jindex[jname])
    ibm = np.zeros((len(joint_names), 4, 4), np.float32)
    for k, jname in enumerate(joint_names):
        m = np.eye(4)
        m[:3, 3] = -world[jname]
        ibm[k] = m.T                                     # glTF matrices are column-major
    doc.skins.append(g.Skin(name="rig", joints=[jindex[j] for j in joint_names], skeleton=jindex["root"],
                            inverseBindMatrices=accessor(ibm.reshape(-1, 16), g.MAT4, g.FLOAT)))
    doc.scenes.append(g.Scene(name=name, nodes=[0, jindex["root"]]))
    doc.scene = 0
    if values is not None and len(values):
        clamped = np.stack([rig.clamp(np.asarray(v, float)) for v in values])
        times = (np.arange(len(clamped)) / float(fps)).astype(np.float32)
        t_acc = accessor(times, g.SCALAR, g.FLOAT, minmax=True)
        anim = g.Animation(name="FAP stream")
        w = morph_weights(morphs, clamped)
        anim.samplers.append(g.AnimationSampler(input=t_acc, output=accessor(w.ravel(), g.SCALAR, g.FLOAT),
                                                interpolation="LINEAR"))
        anim.channels.append(g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=0, path="weights")))
        poses = [joint_pose(sampled, v, rest) for v in clamped]
        for jname in joint_names[1:]:
            rot = np.asarray([_quaternion(p[jname][1]) for p in poses], np.float32)
            trans = np.asarray([p[jname][0] for p in poses], np.float32)
            for path, data, kind in (("rotation", rot, g.VEC4), ("translation", trans, g.VEC3)):
                if np.ptp(data, axis=0).max() == 0:
                    continue                             # this joint never moves this way
                anim.samplers.append(g.AnimationSampler(input=t_acc, output=accessor(data, kind, g.FLOAT),
                                                        interpolation="LINEAR"))
                anim.channels.append(g.AnimationChannel(sampler=len(anim.samplers) - 1,
                                                        target=g.AnimationChannelTarget(node=jindex[jname],
                                                                                        path=path)))
        doc.animations.append(anim)
    doc.buffers.append(g.Buffer(byteLength=len(blob)))
    doc.set_binary_blob(bytes(blob))
    return doc


def gltf_bytes(doc, binary: bool = True) -> bytes:
    """The document as a ``.glb`` (``binary``) or a ``.gltf`` with its buffer as a data URI."""
    if binary:
        return b"".join(doc.save_to_bytes())
    blob = doc.binary_blob()
    text = json.loads(doc.to_json())
    text["buffers"] = [{"byteLength": len(blob),
                        "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}]
    return json.dumps(text, separators=(",", ":")).encode()


def viewer_look(head):
    """The look a head wears in the viewer: its FDP's (``head.look``), else the default
    :class:`~.decoder.face.proxies.Look`, as the room window draws it
    (:mod:`.render.embed`); a substitute model's own mesh wears none
    (:meth:`~.decoder.face.proxies.Look.fits`)."""
    from .decoder.face.proxies import Look

    return getattr(head, "look", None) or Look()


def head_glb(head, rig) -> bytes:
    """``head`` and its rig as a ``.glb`` without animation (what the browser viewer
    loads): the head in its look (:func:`viewer_look`: hair, brows and lashes as in the
    room window), with the FAP targets and joints and without ARKit's blendshapes, which
    the page does not drive (they would add a sixth to the file)."""
    return gltf_bytes(build_gltf(head, rig, name="mpeg4face viewer", look=viewer_look(head), arkit=False))
