"""A small glTF 2.0 evaluator for the tests: reads accessors (sparse ones too), plays
an animation's keyframes and skins the mesh, from the file alone."""
import numpy as np

_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def _blob(doc) -> bytes:
    blob = doc.binary_blob()
    if blob is None:                                 # a .gltf: the buffer as a data URI
        import base64

        blob = base64.b64decode(doc.buffers[0].uri.split(",", 1)[1])
    return blob


def accessor(doc, k: int) -> np.ndarray:
    blob = _blob(doc)
    a = doc.accessors[k]
    n = _SIZES[a.type]
    if a.bufferView is not None:
        v = doc.bufferViews[a.bufferView]
        out = np.frombuffer(blob, _DTYPES[a.componentType], a.count * n, v.byteOffset + (a.byteOffset or 0))
        out = out.reshape(a.count, n).astype(np.float64)
    else:
        out = np.zeros((a.count, n))
    if a.sparse is not None:
        s = a.sparse
        iv, vv = doc.bufferViews[s.indices.bufferView], doc.bufferViews[s.values.bufferView]
        idx = np.frombuffer(blob, _DTYPES[s.indices.componentType], s.count, iv.byteOffset + (s.indices.byteOffset or 0))
        val = np.frombuffer(blob, _DTYPES[a.componentType], s.count * n, vv.byteOffset + (s.values.byteOffset or 0))
        out[idx.astype(np.int64)] = val.reshape(s.count, n)
    return out


def _matrix(t, q) -> np.ndarray:
    x, y, z, w = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = t
    return M


def _axis_angle(axis, angle) -> np.ndarray:
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    return np.r_[a * np.sin(angle / 2), np.cos(angle / 2)]


def _qmul(p, q) -> np.ndarray:
    x1, y1, z1, w1 = p
    x2, y2, z2, w2 = q
    return np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])


def driven(doc, values) -> tuple[np.ndarray, dict]:
    """Morph weights and joint (translation, quaternion) for FAP values ``values`` (68,)
    from the file's ``mesh.extras.mpeg4face`` alone: what a player that drives the file
    with FAP values (the browser viewer) computes."""
    ex = doc.meshes[0].extras["mpeg4face"]
    v = np.asarray(values, float)
    w = np.zeros(len(ex["targets"]))
    for k, t in enumerate(ex["targets"]):
        if t["kind"] == "linear":
            w[k] = v[t["fap"] - 1] / t["scale"]
        elif t["kind"] == "interval":
            f = np.clip(v[t["fap"] - 1], t["lo"], t["hi"])
            w[k] = (f - t["lo"]) / (t["hi"] - t["lo"]) if t["lo"] >= 0 else (t["hi"] - f) / (t["hi"] - t["lo"])
    joints = {}
    for name, j in ex["joints"].items():
        q = np.array([0.0, 0.0, 0.0, 1.0])
        for fap, ax, ay, az, rate in j.get("rotations", ()):
            if v[fap - 1]:
                q = _qmul(q, _axis_angle((ax, ay, az), rate * v[fap - 1]))
        t = np.asarray(j["rest"], float).copy()
        for fap, dx, dy, dz in j.get("translations", ()):
            t += v[fap - 1] * np.array([dx, dy, dz])
        joints[name] = (t, q)
    return w, joints


def pose(doc, frame: int | None = None, values=None, primitive: int = 0) -> np.ndarray:
    """The skinned mesh's vertex positions (of its ``primitive``) at keyframe ``frame`` of
    the first animation (None: the rest pose), or driven by FAP values ``values``
    (:func:`driven`)."""
    mesh_node = next(k for k, n in enumerate(doc.nodes) if n.mesh is not None)
    prim = doc.meshes[doc.nodes[mesh_node].mesh].primitives[primitive]
    base = accessor(doc, prim.attributes.POSITION)
    weights = np.asarray(doc.meshes[0].weights or [0.0] * len(prim.targets), float)
    trs = {k: (np.asarray(n.translation or [0, 0, 0], float), np.asarray(n.rotation or [0, 0, 0, 1], float))
           for k, n in enumerate(doc.nodes)}
    if frame is not None and doc.animations:
        anim = doc.animations[0]
        for ch in anim.channels:
            out = accessor(doc, anim.samplers[ch.sampler].output)
            if ch.target.path == "weights":
                weights = out.reshape(-1, len(prim.targets))[frame]
            elif ch.target.path == "rotation":
                trs[ch.target.node] = (trs[ch.target.node][0], out[frame])
            elif ch.target.path == "translation":
                trs[ch.target.node] = (out[frame], trs[ch.target.node][1])
    if values is not None:
        weights, joints = driven(doc, values)
        for k, n in enumerate(doc.nodes):
            if n.name in joints:
                trs[k] = joints[n.name]
    morphed = base.copy()
    for w, t in zip(weights, prim.targets):
        if w:
            morphed += w * accessor(doc, t["POSITION"] if isinstance(t, dict) else t.POSITION)
    parent = {c: k for k, n in enumerate(doc.nodes) for c in (n.children or [])}

    def world(k):
        M = _matrix(*trs[k])
        return world(parent[k]) @ M if k in parent else M

    skin = doc.skins[doc.nodes[mesh_node].skin]
    ibm = accessor(doc, skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    mats = np.stack([world(j) @ ibm[i] for i, j in enumerate(skin.joints)])
    joints = accessor(doc, prim.attributes.JOINTS_0).astype(np.int64)
    wts = accessor(doc, prim.attributes.WEIGHTS_0)
    h = np.c_[morphed, np.ones(len(morphed))]
    out = np.zeros_like(morphed)
    for c in range(4):
        m = mats[joints[:, c]]
        out += wts[:, c:c + 1] * np.einsum("nij,nj->ni", m, h)[:, :3]
    return out
