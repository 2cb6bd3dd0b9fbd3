"""Hair, eyebrows and eyelashes: MakeHuman proxy meshes that follow the head's skin.

Every proxy vertex hangs on one skin triangle of the head: a point given by barycentric
weights plus an offset held in that triangle's own frame (unit edge, in-plane normal to
it, unit normal), scaled by how much the head has grown since the generic one (the mean
ratio of three reference distances, the ``x/y/z_scale`` pairs of MakeHuman's ``.mhclo``).
So a proxy follows personalisation, every FAP pose and head rotation with one vectorised
evaluation per frame.  The bindings are built once from the CC0 MakeHuman assets by
``tools/build_proxies.py`` and shipped as ``data/proxies/<name>.npz``.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import cache
from importlib import resources

import numpy as np

#: the hair cuts shipped (``--hair``), eyebrows and eyelashes
HAIR = ("short02", "short04", "afro01", "bob01", "ponytail01")
EYEBROWS = ("eyebrow001", "eyebrow006")
EYELASHES = ("eyelashes01",)
#: the default look: a neutral short cut, the thinner brows, the lashes
DEFAULT_HAIR = "short02"
DEFAULT_EYEBROWS = "eyebrow001"


@dataclass(frozen=True)
class Proxy:
    """One proxy mesh bound to the head's skin (model units, the head's frame).

    ``refs`` (P, 3) head vertices of each proxy vertex's triangle, ``weights`` (P, 3) its
    barycentric weights there, ``offsets`` (P, 3) the offset in the triangle's frame on the
    generic head; ``scale_pairs`` (3, 2) head vertices whose distance, over
    ``scale_lengths`` (3,), scales the offsets; drawn vertices: ``corner`` (D,) the proxy
    vertex of each, ``uv`` (D, 2), ``triangles`` (T, 3) into the drawn vertices."""

    name: str
    kind: str                       # "hair", "eyebrows" or "eyelashes"
    refs: np.ndarray
    weights: np.ndarray
    offsets: np.ndarray
    scale_pairs: np.ndarray
    scale_lengths: np.ndarray
    corner: np.ndarray
    uv: np.ndarray
    triangles: np.ndarray
    near_skin: np.ndarray | None = None     # (P,) bool: hair within NEAR_SKIN of the generic skin, or hung from the skull

    @property
    def n_vertices(self) -> int:
        return len(self.refs)

    def scale(self, head_positions: np.ndarray) -> float:
        """How much the head has grown since the generic one (1 on it)."""
        p = np.asarray(head_positions, float)
        d = np.linalg.norm(p[self.scale_pairs[:, 0]] - p[self.scale_pairs[:, 1]], axis=1)
        return float(np.mean(d / self.scale_lengths))

    def positions(self, head_positions: np.ndarray) -> np.ndarray:
        """``(P, 3)`` proxy vertices on a head pose ``head_positions`` (N, 3), model units."""
        return self.pose(head_positions)[0]

    def pose(self, head_positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(positions (P, 3), frames (P, 3, 3))``: the proxy vertices on a head pose, and
        the frame of each one's base triangle (rows: edge, in-plane normal, normal), which
        carries any direction attached to the vertex (a strand's tangent) along."""
        p = np.asarray(head_positions, float)
        tri = p[self.refs]                                                 # (P, 3, 3)
        base = np.einsum("pk,pkc->pc", self.weights, tri)
        frames = triangle_frames(tri)
        return base + self.scale(p) * np.einsum("pi,pic->pc", self.offsets, frames), frames

    def moved_to(self, index: np.ndarray, new: np.ndarray, positions: np.ndarray, frames: np.ndarray) -> Proxy:
        """This proxy with vertices ``index`` placed at ``new`` (len(index), 3) on the
        head's rest ``positions``, by changing their stored offsets (so every pose keeps
        the move); ``frames``: :meth:`pose`'s frames there."""
        from dataclasses import replace

        p = np.asarray(positions, float)
        base = np.einsum("pk,pkc->pc", self.weights[index], p[self.refs[index]])
        offsets = np.array(self.offsets, float)
        offsets[index] = np.einsum("pij,pj->pi", frames[index], new - base) / self.scale(p)
        offsets.setflags(write=False)
        return replace(self, offsets=offsets)

    def corner_operator(self):
        """Sparse (D, T): sums a per-triangle quantity over the triangles around each
        drawn vertex (for the renderer's tangents and normals)."""
        from scipy.sparse import coo_matrix

        t = self.triangles
        return coo_matrix((np.ones(t.size), (t.ravel(), np.repeat(np.arange(len(t)), 3))),
                          shape=(len(self.corner), len(t))).tocsr()

    def drawn_positions(self, head_positions: np.ndarray) -> np.ndarray:
        """``(D, 3)`` positions of the drawn vertices (texture seams split)."""
        return self.positions(head_positions)[self.corner]


class ProxySet:
    """Several proxies posed together (one vectorised evaluation per frame for all):
    ``pose`` returns the drawn vertices of every proxy, stacked in order, and their base
    triangles' frames; ``ranges[k]`` is proxy ``k``'s slice of them."""

    def __init__(self, proxies: list[Proxy]):
        self.proxies = list(proxies)
        self.refs = np.concatenate([p.refs[p.corner] for p in proxies])
        self.weights = np.concatenate([p.weights[p.corner] for p in proxies])
        self.offsets = np.concatenate([p.offsets[p.corner] for p in proxies])
        sizes = [len(p.corner) for p in proxies]
        starts = np.r_[0, np.cumsum(sizes)]
        self.ranges = [slice(int(a), int(b)) for a, b in itertools.pairwise(starts)]
        self._which = np.repeat(np.arange(len(proxies)), sizes)

    def pose(self, head_positions: np.ndarray, scales=None) -> tuple[np.ndarray, np.ndarray]:
        """``(positions (D, 3), frames (D, 3, 3))`` of all drawn vertices, model units;
        ``scales``: each proxy's offset scale (default: measured on ``head_positions``,
        :meth:`Proxy.scale`)."""
        p = np.asarray(head_positions, float)
        tri = p[self.refs]
        base = np.einsum("pk,pkc->pc", self.weights, tri)
        frames = triangle_frames(tri)
        if scales is None:
            scales = [q.scale(p) for q in self.proxies]
        scale = np.asarray(scales, float)[self._which]
        return base + scale[:, None] * np.einsum("pi,pic->pc", self.offsets, frames), frames


def triangle_frames(tri: np.ndarray) -> np.ndarray:
    """(P, 3, 3): for triangles ``tri`` (P, 3, 3), rows unit edge a->b, the in-plane unit
    normal to it, the unit normal."""
    e1 = tri[:, 1] - tri[:, 0]
    n = np.cross(e1, tri[:, 2] - tri[:, 0])
    e1 = e1 / np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-30)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    return np.stack([e1, np.cross(n, e1), n], axis=1)


#: hair stays this far (model units, 1 mm) outside the outer skin
SCALP_GAP = 0.01
#: hair vertices this close to the generic skin (5 mm) are checked against each new head
NEAR_SKIN = 0.05


def scalp_triangles(positions: np.ndarray, triangles: np.ndarray, material: np.ndarray, skin: int) -> np.ndarray:
    """The outer skin that hair rests on: ``triangles`` all of whose corners are of
    material ``skin``, less the flat cap that closes the neck cut (its corners all on the
    cut's plane, the head's lowest): hair below the cut hangs in the air, not in the head."""
    p = np.asarray(positions, float)
    t = np.asarray(triangles)
    t = t[np.all(np.asarray(material)[t] == skin, axis=1)]
    floor = p[t, 1].min()
    return t[~np.all(p[t, 1] < floor + 1e-6, axis=1)]


def lift_out_of_skin(points: np.ndarray, positions: np.ndarray, triangles: np.ndarray,
                     gap: float = SCALP_GAP) -> tuple[np.ndarray, np.ndarray]:
    """``points`` (P, 3) above the neck cut that are less than ``gap`` above the surface
    (``positions``, ``triangles``: the outer skin, :func:`scalp_triangles`; the side read from its interpolated vertex normals,
    :func:`~.mesh.signed_surface_distance`) moved out along that normal to ``gap`` above
    it: ``(new points, moved mask)``."""
    from .mesh import signed_surface_distance

    pts = np.asarray(points, float)
    if len(pts) == 0:
        return pts.copy(), np.zeros(0, bool)
    # hair this close to the skin has its closest point among the triangles around its
    # nearest few vertices
    height, cp, nrm = signed_surface_distance(pts, positions, triangles, k=4)
    # nothing under the neck cut is in the head
    low = (height < gap) & (pts[:, 1] > np.asarray(positions, float)[np.unique(triangles), 1].min())
    out = pts.copy()
    out[low] = cp[low] + gap * nrm[low]
    return out, low


def fit_to_head(proxy: Proxy, positions: np.ndarray, outer_triangles: np.ndarray) -> Proxy:
    """``proxy`` refitted to a personalised head (rest ``positions``; ``outer_triangles``
    its outer skin): hair the new shape has swallowed is lifted back out of the skin, by
    changing those vertices' stored offsets (so every pose keeps the lift)."""
    if proxy.kind != "hair" or proxy.near_skin is None or not proxy.near_skin.any():
        return proxy
    idx = np.flatnonzero(proxy.near_skin)
    pos, frames = proxy.pose(positions)
    new, moved = lift_out_of_skin(pos[idx], positions, outer_triangles)
    if not moved.any():
        return proxy
    return proxy.moved_to(idx[moved], new[moved], positions, frames)


#: hair in front of the eyes (a fringe) stays this far (1.5 mm) in front of the lashes
LASH_GAP = 0.015
#: within this distance across the view (4 mm) of a lash vertex, hair is "over" it
LASH_REACH = 0.04


def clear_of_lashes(hair: Proxy, lashes: Proxy, positions: np.ndarray) -> Proxy:
    """``hair`` whose vertices hang in front of the eyes (a fringe over an eye) moved
    forward (+z, the face's direction) to ``LASH_GAP`` in front of the ``lashes`` under
    them on the head's rest ``positions``, by changing their stored offsets (every pose
    keeps it).  Lashes stand out of the lids further than a fringe hangs in front of the
    eye, and would otherwise show through it."""
    from scipy.spatial import cKDTree

    p = np.asarray(positions, float)
    q, frames = hair.pose(p)
    lash = lashes.positions(p)
    # the frontmost lash vertex within reach across the view, for the hair vertices
    # within reach of the lashes' box at all (few: a fringe)
    lo, hi = lash[:, :2].min(axis=0) - LASH_REACH, lash[:, :2].max(axis=0) + LASH_REACH
    front = np.full(len(q), -np.inf)
    cand = np.flatnonzero(np.all((q[:, :2] >= lo) & (q[:, :2] <= hi), axis=1))
    if len(cand):
        for i, js in zip(cand, cKDTree(lash[:, :2]).query_ball_point(q[cand, :2], LASH_REACH)):
            if js:
                front[i] = lash[js, 2].max()
    # over a lash and near it in depth (not the hair at the back of the head)
    over = np.isfinite(front) & (q[:, 2] > front - 0.3) & (q[:, 2] < front + LASH_GAP)
    if not over.any():
        return hair
    i = np.flatnonzero(over)
    new = q[i].copy()
    new[:, 2] = front[i] + LASH_GAP
    return hair.moved_to(i, new, p, frames)


def proxy_names() -> tuple[str, ...]:
    return HAIR + EYEBROWS + EYELASHES


@cache
def load_proxy(name: str) -> Proxy:
    """The shipped proxy ``name`` (one of :func:`proxy_names`)."""
    if name not in proxy_names():
        raise ValueError(f"no proxy {name!r}: choose one of {', '.join(proxy_names())}")
    with resources.files(__package__).joinpath("data", "proxies", f"{name}.npz").open("rb") as f:
        z = np.load(f)
        arrays = {k: z[k] for k in z.files}
    for v in arrays.values():
        v.setflags(write=False)
    return Proxy(str(arrays["name"]), str(arrays["kind"]), arrays["refs"].astype(np.int64), arrays["weights"],
                 arrays["offsets"], arrays["scale_pairs"].astype(np.int64), arrays["scale_lengths"],
                 arrays["corner"].astype(np.int64), arrays["uv"], arrays["triangles"].astype(np.int64),
                 arrays.get("near_skin"))


#: default colours, linear RGB: dark brown hair and brows, near-black lashes
HAIR_COLOR = (0.045, 0.026, 0.014)
EYELASH_COLOR = (0.012, 0.009, 0.008)


@dataclass(frozen=True)
class Look:
    """What a head wears: a hair cut (one of :data:`HAIR`, or None for none), eyebrows
    and eyelashes (None: the painted brows only, no lashes), and colours (linear RGB;
    None: the photo's, when the head is textured from one that shows them, else
    :data:`HAIR_COLOR`, the brows a little darker than the hair)."""

    hair: str | None = DEFAULT_HAIR
    eyebrows: str | None = DEFAULT_EYEBROWS
    eyelashes: str | None = EYELASHES[0]
    hair_color: tuple[float, float, float] | None = None
    eyebrow_color: tuple[float, float, float] | None = None

    @staticmethod
    def fits(head) -> bool:
        """Whether the proxies can be worn by ``head``: they are bound to the generic
        head's vertices, so its topology (a personalised or calibrated head keeps it; a
        substitute model from a foreign FDP has its own mesh, and wears none)."""
        from .head import load_generic_head

        g = load_generic_head()
        return head.n_vertices == g.n_vertices and np.array_equal(head.triangles, g.triangles)

    def proxies(self, head=None) -> list[Proxy]:
        """The proxies, fitted to ``head`` (a HeadModel, personalised or not) when given
        (one that :meth:`fits`)."""
        out = [load_proxy(n) for n in (self.hair, self.eyebrows, self.eyelashes) if n is not None]
        if head is not None and out and not self.fits(head):
            raise ValueError("the hair, brow and lash meshes are bound to the generic head's vertices: "
                             f"a head of {head.n_vertices} vertices with a mesh of its own cannot wear them")
        if head is not None:
            from .head import MATERIALS

            t = scalp_triangles(head.positions, head.part_triangles("skin"), head.material, MATERIALS["skin"])
            out = [fit_to_head(p, head.positions, t) for p in out]
            lashes = [p for p in out if p.kind == "eyelashes"]
            if lashes:
                out = [clear_of_lashes(p, lashes[0], head.positions) if p.kind == "hair" else p for p in out]
        return out

    def color_of(self, proxy: Proxy, texture=None) -> tuple[float, float, float]:
        """Linear RGB of ``proxy``; ``texture``: the head's HeadTexture (photo colours)."""
        photo_hair = getattr(texture, "hair_color", None)
        photo_brows = getattr(texture, "brow_color", None)
        hair = self.hair_color or (tuple(float(c) for c in photo_hair) if photo_hair is not None else HAIR_COLOR)
        if proxy.kind == "hair":
            return hair
        if proxy.kind == "eyebrows":
            if self.eyebrow_color:
                return self.eyebrow_color
            if photo_brows is not None and self.hair_color is None:
                return tuple(float(c) for c in photo_brows)
            return tuple(0.8 * c for c in hair)
        return EYELASH_COLOR


#: a bald head (the look of the project before proxies)
BARE = Look(hair=None, eyebrows=None, eyelashes=None)


def srgb_hex_to_linear(text: str, where: str = "colour") -> tuple[float, float, float]:
    """``"#rrggbb"`` (sRGB) as linear RGB; ValueError naming ``where`` otherwise."""
    t = str(text).strip()
    if len(t) != 7 or t[0] != "#" or any(c not in "0123456789abcdefABCDEF" for c in t[1:]):
        raise ValueError(f"{where} must be an sRGB colour #rrggbb, not {t[:20]!r}")
    c = np.array([int(t[k:k + 2], 16) / 255.0 for k in (1, 3, 5)])
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return tuple(float(x) for x in lin)


#: the look's keys in an FDP's JSON ("look": {...}) and on the command line
LOOK_KEYS = ("hair", "hair_color", "eyebrows", "eyelashes")


def look_from_spec(spec: dict | None, base: Look | None = None) -> Look:
    """A :class:`Look` from a spec ``{"hair": "short04" | "none", "hair_color": "#3a2718",
    "eyebrows": ..., "eyelashes": ...}`` (any subset; missing keys keep ``base``'s, by
    default :class:`Look`'s defaults).  ValueError names the bad key."""
    from dataclasses import replace

    look = base or Look()
    if not spec:
        return look
    if not isinstance(spec, dict):
        raise ValueError('"look" must be an object {"hair": ..., "hair_color": "#rrggbb", ...}')  # noqa: TRY004
    unknown = [k for k in spec if k not in LOOK_KEYS]
    if unknown:
        raise ValueError(f'"look" has no key {str(unknown[0])[:40]!r} (keys: {", ".join(LOOK_KEYS)})')
    changes = {}
    for key, names in (("hair", HAIR), ("eyebrows", EYEBROWS), ("eyelashes", EYELASHES)):
        if key in spec:
            v = spec[key]
            if v is None or v == "none":
                changes[key] = None
            elif isinstance(v, str) and v in names:
                changes[key] = v
            else:
                raise ValueError(f'"{key}" must be one of {", ".join(names)} or "none", not {str(v)[:40]!r}')
    if "hair_color" in spec:
        changes["hair_color"] = srgb_hex_to_linear(spec["hair_color"], '"hair_color"')
    return replace(look, **changes)


def look_to_spec(look: Look) -> dict:
    """The JSON form of ``look`` (what :func:`look_from_spec` reads; colours as sRGB hex)."""
    def hexa(c):
        c = np.clip(np.asarray(c, float), 0.0, 1.0)
        s = np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)
        return "#" + "".join(f"{round(255 * float(v)):02x}" for v in s)

    spec = {"hair": look.hair or "none", "eyebrows": look.eyebrows or "none", "eyelashes": look.eyelashes or "none"}
    if look.hair_color is not None:
        spec["hair_color"] = hexa(look.hair_color)
    return spec
