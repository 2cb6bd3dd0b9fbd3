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

from dataclasses import dataclass
from functools import cache
from importlib import resources

import numpy as np

#: the hair cuts shipped (``--hair``), eyebrows and eyelashes
HAIR = ("short02", "short04", "afro01")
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
        p = np.asarray(head_positions, float)
        tri = p[self.refs]                                                 # (P, 3, 3)
        base = np.einsum("pk,pkc->pc", self.weights, tri)
        frames = triangle_frames(tri)
        return base + self.scale(p) * np.einsum("pi,pic->pc", self.offsets, frames)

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


def triangle_frames(tri: np.ndarray) -> np.ndarray:
    """(P, 3, 3): for triangles ``tri`` (P, 3, 3), rows unit edge a->b, the in-plane unit
    normal to it, the unit normal."""
    e1 = tri[:, 1] - tri[:, 0]
    n = np.cross(e1, tri[:, 2] - tri[:, 0])
    e1 = e1 / np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-30)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    return np.stack([e1, np.cross(n, e1), n], axis=1)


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
                 arrays["corner"].astype(np.int64), arrays["uv"], arrays["triangles"].astype(np.int64))


#: default colours, linear RGB: dark brown hair and brows, near-black lashes
HAIR_COLOR = (0.045, 0.026, 0.014)
EYELASH_COLOR = (0.012, 0.009, 0.008)


@dataclass(frozen=True)
class Look:
    """What a head wears: a hair cut (one of :data:`HAIR`, or None for none), eyebrows
    and eyelashes (None: the painted brows only, no lashes), and colours (linear RGB)."""

    hair: str | None = DEFAULT_HAIR
    eyebrows: str | None = DEFAULT_EYEBROWS
    eyelashes: str | None = EYELASHES[0]
    hair_color: tuple[float, float, float] = HAIR_COLOR
    eyebrow_color: tuple[float, float, float] | None = None     # None: the hair's, a little darker

    def proxies(self) -> list[Proxy]:
        return [load_proxy(n) for n in (self.hair, self.eyebrows, self.eyelashes) if n is not None]

    def color_of(self, proxy: Proxy) -> tuple[float, float, float]:
        if proxy.kind == "hair":
            return self.hair_color
        if proxy.kind == "eyebrows":
            return self.eyebrow_color or tuple(0.8 * c for c in self.hair_color)
        return EYELASH_COLOR


#: a bald head (the look of the project before proxies)
BARE = Look(hair=None, eyebrows=None, eyelashes=None)
