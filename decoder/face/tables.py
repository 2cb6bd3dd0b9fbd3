"""The MPEG-4 Face and Body Animation tables, loaded once from the package data.

This is the one module that knows the tables of ISO/IEC 14496-2: the 68 Facial
Animation Parameters (FAPs), the 84 feature points, the 14 visemes and the 6
expressions.  Everything else asks it; nobody types a table again.

Conventions (those of the standard): right-handed model space, +y up, +z out of the
face (the gaze), +x towards the face's own left.  FAP values are integers in FAP units;
a translational FAP moves its feature point by ``value * FAPU`` along
:attr:`Fap.direction_vector`; a rotational FAP turns by ``value * AU`` radians
(AU = 1e-5 rad).

>>> fap("open_jaw").fapu, fap(3).direction_vector
('MNS', (0.0, -1.0, 0.0))
"""
from __future__ import annotations

import csv
import functools
import io
import re
from collections.abc import Iterable
from dataclasses import dataclass
from importlib import resources

__all__ = [
    "AU",
    "DIRECTION_VECTORS",
    "FAPU_NAMES",
    "FAP_COUNT",
    "INTERPOLATION_RULE_KINDS",
    "LOW_LEVEL_FAPS",
    "Expression",
    "Fap",
    "Fap12Field",
    "FeaturePoint",
    "Viseme",
    "expression",
    "expressions",
    "fap",
    "fap12_fields",
    "faps",
    "feature_point",
    "feature_point_labels",
    "feature_points",
    "interpolation_rules",
    "mirror_label",
    "viseme",
    "visemes",
]

#: Number of FAPs in the standard (1 and 2 high-level, 3..68 low-level).
FAP_COUNT = 68
#: The low-level FAP numbers.
LOW_LEVEL_FAPS = tuple(range(3, 69))
#: The FAP units, in the order of the standard's FAPU table.
FAPU_NAMES = ("IRISD", "ES", "ENS", "MNS", "MW", "AU")
#: The angle unit, radians.
AU = 1e-5

#: Model-space unit vector of each positive-motion word of the FAP table.
DIRECTION_VECTORS = {
    "down": (0.0, -1.0, 0.0),
    "up": (0.0, 1.0, 0.0),
    "left": (1.0, 0.0, 0.0),
    "right": (-1.0, 0.0, 0.0),
    "forward": (0.0, 0.0, 1.0),
}


@dataclass(frozen=True)
class Fap:
    """One row of the FAP table."""

    number: int
    name: str
    description: str
    #: "IRISD", "ES", "ENS", "MNS", "MW" or "AU"; ``None`` for FAPs 1 and 2.
    fapu: str | None
    #: True for the unidirectional FAPs (3, 14, 41, 42, 47): negative values are ignored.
    unidirectional: bool
    #: The positive-motion word of the standard ("down", "left", "growing", ...).
    direction: str | None
    #: The FAP group (1 = visemes/expressions, 2 = jaw/chin/inner lip, ...).
    group: int
    #: Feature points the FAP moves (for rotations: the points it turns about).
    feature_points: tuple[str, ...]
    #: Default quantiser step size (FAP units per quantised unit at fap_quant 1).
    quant_step: int
    #: Default intra / inter ranges in quantised units, ``(min, max)``; None for 1, 2.
    intra_range_q: tuple[int, int] | None
    inter_range_q: tuple[int, int] | None

    @property
    def is_high_level(self) -> bool:
        return self.number in (1, 2)

    @property
    def is_rotation(self) -> bool:
        """True for the angle FAPs (eyeballs 23-26, tongue roll 47, head 48-50)."""
        return self.fapu == "AU"

    @property
    def direction_vector(self) -> tuple[float, float, float] | None:
        """Model-space unit vector of positive motion, for translational FAPs.

        ``None`` for the angle FAPs (their direction word names a sense of rotation)
        and for FAPs 1, 2, 29, 30 and 47.
        """
        if self.is_rotation:
            return None
        return DIRECTION_VECTORS.get(self.direction or "")

    @property
    def intra_range(self) -> tuple[int, int] | None:
        """Default intra range in FAP units (quantised range x quant_step)."""
        if self.intra_range_q is None:
            return None
        return (self.intra_range_q[0] * self.quant_step, self.intra_range_q[1] * self.quant_step)

    @property
    def inter_range(self) -> tuple[int, int] | None:
        if self.inter_range_q is None:
            return None
        return (self.inter_range_q[0] * self.quant_step, self.inter_range_q[1] * self.quant_step)


@dataclass(frozen=True)
class FeaturePoint:
    """One of the 84 feature points of the FDP table."""

    label: str          # "2.1"
    group: int          # 2
    index: int          # 1
    group_name: str     # "chin, jaw, inner lip"
    description: str    # "Bottom of the chin"
    moved_by: tuple[int, ...]   # FAP numbers that move the point
    location_hint: str  # the (unverified) recommended location constraint

    @property
    def side(self) -> str:
        """"left", "right" or "mid" (on the plane of symmetry), from the description."""
        return _side_of(self.label)


@dataclass(frozen=True)
class Viseme:
    number: int
    name: str           # "PP" (the standard's symbol, without the "viseme_" prefix)
    phonemes: str
    examples: str


@dataclass(frozen=True)
class Expression:
    number: int
    name: str           # "joy"
    description: str


@dataclass(frozen=True)
class Fap12Field:
    fap: int
    field: str
    order: int
    intra_range: str
    inter_range: str
    quantised: bool
    meaning: str


# --------------------------------------------------------------------------- loading

def read_table(name: str) -> list[dict[str, str]]:
    """The rows of one table file of ``data/tables/`` (the MPEG-4 tables and the
    project's viseme, expression and FAP interpolation tables), as dicts of strings."""
    text = resources.files(__package__).joinpath("data", "tables", name).read_text("utf-8")
    return list(csv.DictReader(io.StringIO(text)))


def _int_or_none(text: str) -> int | None:
    try:
        return int(text)
    except ValueError:
        return None


@functools.cache
def faps() -> tuple[Fap, ...]:
    """All 68 FAPs, index ``k - 1`` holds FAP ``k``."""
    out = []
    for row in read_table("faps.csv"):
        number = int(row["fap"])
        fapu = row["fapu"].strip()
        points = tuple(p.strip().rstrip("*") for p in row["fdp_feature_point"].split(";") if p.strip())
        imin, imax = _int_or_none(row["i_range_min_q"]), _int_or_none(row["i_range_max_q"])
        pmin, pmax = _int_or_none(row["p_range_min_q"]), _int_or_none(row["p_range_max_q"])
        out.append(Fap(
            number=number,
            name=row["name"].strip(),
            description=row["description"].strip(),
            fapu=None if fapu == "na" else fapu,
            unidirectional=row["uni_bi"].strip() == "U",
            direction=None if row["positive_motion"].strip() == "na" else row["positive_motion"].strip(),
            group=int(row["group"]),
            feature_points=points,
            quant_step=int(row["quant_step"]),
            intra_range_q=None if imin is None else (imin, imax),
            inter_range_q=None if pmin is None else (pmin, pmax),
        ))
    out.sort(key=lambda f: f.number)
    if [f.number for f in out] != list(range(1, FAP_COUNT + 1)):
        raise RuntimeError("faps.csv must list FAPs 1..68 exactly once")
    return tuple(out)


def _norm(name: str) -> str:
    return re.sub(r"\s+", "", name).lower()


@functools.cache
def _fap_name_index() -> tuple[dict[str, int], dict[str, int]]:
    standard = {_norm(f.name): f.number for f in faps()}
    bifs = dict(standard)
    for row in read_table("aliases.csv"):
        key, number = _norm(row["alias"]), int(row["fap"])
        if row["context"] == "bifs":
            bifs[key] = number
        else:
            standard.setdefault(key, number)
            bifs.setdefault(key, number)
    return standard, bifs


def fap(key: int | str, *, bifs: bool = False) -> Fap:
    """Look a FAP up by number (1..68) or name.

    Names are matched ignoring case and white space, and the alternative spellings of
    ``aliases.csv`` are accepted (``stretch_l_corner``, ``thrust_r_eyebal``, ...).  With
    ``bifs=True`` the GPAC BIFS FAP-node field names win where they differ from the FAP
    table (``stretch_l_cornerlip`` is then FAP 53 instead of FAP 6).
    """
    if isinstance(key, bool):
        raise KeyError(key)
    if isinstance(key, int):
        if not 1 <= key <= FAP_COUNT:
            raise KeyError(f"no FAP number {key} (FAPs are 1..{FAP_COUNT})")
        return faps()[key - 1]
    standard, bifs_index = _fap_name_index()
    number = (bifs_index if bifs else standard).get(_norm(key))
    if number is None:
        raise KeyError(f"unknown FAP name {key!r}")
    return faps()[number - 1]


@functools.cache
def feature_points() -> tuple[FeaturePoint, ...]:
    """The 84 feature points in the standard's order (group, then index)."""
    out = []
    for row in read_table("feature_points.csv"):
        label = row["fp"].strip()
        group, index = (int(x) for x in label.split("."))
        moved = tuple(int(m.split(":")[0].rstrip("*")) for m in row["moved_by_faps"].split(";") if m.strip())
        out.append(FeaturePoint(label, group, index, row["group_name"].strip(),
                                row["description"].strip(), moved,
                                row["recommended_location_constraint_unverified"].strip()))
    out.sort(key=lambda p: (p.group, p.index))
    if len(out) != 84:
        raise RuntimeError(f"feature_points.csv has {len(out)} points, expected 84")
    return tuple(out)


@functools.cache
def feature_point_labels() -> tuple[str, ...]:
    """``("2.1", "2.2", ..., "11.6")`` in the standard's order."""
    return tuple(p.label for p in feature_points())


@functools.cache
def _fp_index() -> dict[str, FeaturePoint]:
    return {p.label: p for p in feature_points()}


def feature_point(label: str) -> FeaturePoint:
    try:
        return _fp_index()[label.strip()]
    except KeyError:
        raise KeyError(f"unknown feature point {label!r} (labels are 2.1 .. 11.6)") from None


# Left/right partners.  The standard numbers most pairs (left, right) = (odd, even) or
# in consecutive pairs; the exceptions are spelled out.
_MIDLINE = {"2.1", "2.2", "2.3", "2.10", "6.1", "6.2", "7.1", "8.1", "8.2", "9.3", "9.8",
            "9.9", "9.10", "9.11", "9.12", "9.15", "11.1", "11.4", "11.5", "11.6"}
_PAIRS = {
    "2.4": "2.5", "2.6": "2.7", "2.8": "2.9", "2.11": "2.12", "2.13": "2.14",
    "3.1": "3.2", "3.3": "3.4", "3.5": "3.6", "3.7": "3.12", "3.11": "3.8", "3.9": "3.10",
    "3.13": "3.14",
    "4.1": "4.2", "4.3": "4.4", "4.5": "4.6",
    "5.1": "5.2", "5.3": "5.4",
    "6.3": "6.4",
    "8.3": "8.4", "8.5": "8.6", "8.7": "8.8", "8.10": "8.9",
    "9.1": "9.2", "9.5": "9.4", "9.7": "9.6", "9.13": "9.14",
    "10.1": "10.2", "10.3": "10.4", "10.5": "10.6", "10.7": "10.8", "10.9": "10.10",
    "11.3": "11.2",
}
# 3.7 (left corner of the left eye) mirrors 3.12 (right corner of the right eye): both are
# outer corners; 3.8 (left corner of right eye) mirrors 3.11 (right corner of left eye).
_MIRROR = {**_PAIRS, **{v: k for k, v in _PAIRS.items()}, **{m: m for m in _MIDLINE}}
_LEFT = set(_PAIRS)


def mirror_label(label: str) -> str:
    """The feature point that mirrors ``label`` across the plane of symmetry."""
    feature_point(label)
    return _MIRROR[label]


def _side_of(label: str) -> str:
    if label in _MIDLINE:
        return "mid"
    return "left" if label in _LEFT else "right"


@functools.cache
def visemes() -> tuple[Viseme, ...]:
    """Visemes 0 (none) .. 14."""
    out = []
    for row in read_table("visemes.csv"):
        name = row["visage_name"].strip()
        name = name.removeprefix("viseme_")
        out.append(Viseme(int(row["viseme"]), name, row["phonemes"].strip(), row["example_words"].strip()))
    out.sort(key=lambda v: v.number)
    return tuple(out)


def viseme(key: int | str) -> Viseme:
    """A viseme by number or name (``"PP"``, ``"viseme_PP"``, case-insensitive)."""
    if isinstance(key, int):
        for v in visemes():
            if v.number == key:
                return v
        raise KeyError(f"no viseme number {key} (visemes are 0..14)")
    k = _norm(key)
    k = k.removeprefix("viseme_")
    for v in visemes():
        if v.name.lower() == k:
            return v
    raise KeyError(f"unknown viseme {key!r}")


@functools.cache
def expressions() -> tuple[Expression, ...]:
    """Expressions 0 (neutral) .. 6."""
    out = [Expression(int(r["expression"]), r["name"].strip(), r["description"].strip())
           for r in read_table("expressions.csv")]
    out.sort(key=lambda e: e.number)
    return tuple(out)


def expression(key: int | str) -> Expression:
    if isinstance(key, int):
        for e in expressions():
            if e.number == key:
                return e
        raise KeyError(f"no expression number {key} (expressions are 0..6)")
    for e in expressions():
        if e.name == _norm(key):
            return e
    raise KeyError(f"unknown expression {key!r}")


@functools.cache
def fap12_fields() -> tuple[Fap12Field, ...]:
    """The sub-fields of FAP 1 (viseme) and FAP 2 (expression), in file order."""
    out = [Fap12Field(int(r["fap"]), r["field"].strip(), int(r["order_in_fap_file"]),
                      r["intra_range"].strip(), r["inter_delta_range"].strip(),
                      r["quantised_by_fap_quant"].strip().startswith("yes"), r["meaning"].strip())
           for r in read_table("fap12_fields.csv")]
    out.sort(key=lambda f: (f.fap, f.order))
    return tuple(out)


def fapu_of(numbers: Iterable[int]) -> list[str | None]:
    """The FAPU name of each FAP number (vectorised helper for animation code)."""
    return [faps()[n - 1].fapu for n in numbers]


#: The kinds of the decoder's built-in FAP interpolation rules (``fap_interpolation.csv``).
INTERPOLATION_RULE_KINDS = ("symmetry", "inner_outer", "lip_midpoint", "jaw_lip")


@functools.cache
def interpolation_rules() -> tuple[tuple[int, int, float, str], ...]:
    """The built-in FAP interpolation rules, ``(target, source, factor, kind)`` with FAP
    numbers, in priority order (what :mod:`..stream.fap_interpolation` applies, and
    what a Face Interpolation Table written by this project carries)."""
    out = []
    for row in read_table("fap_interpolation.csv"):
        kind = row["rule"].strip()
        if kind not in INTERPOLATION_RULE_KINDS:
            raise ValueError(f"fap_interpolation.csv: unknown rule {kind!r}")
        out.append((fap(row["target"].strip()).number, fap(row["source"].strip()).number,
                    float(row["factor"]), kind))
    return tuple(out)


#: Apple ARKit's 52 blendshape names (its spelling), in the order of its documentation
ARKIT_NAMES = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
    "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight", "jawForward", "jawLeft", "jawRight", "jawOpen", "mouthClose", "mouthFunnel",
    "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft",
    "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthPressLeft", "mouthPressRight",
    "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft", "mouthUpperUpRight", "browDownLeft",
    "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight", "cheekPuff", "cheekSquintLeft",
    "cheekSquintRight", "noseSneerLeft", "noseSneerRight", "tongueOut")


@functools.cache
def arkit_faps():
    """``(52, 68)`` float64: the FAP values (FAP units) of each ARKit blendshape at weight
    1, rows in :data:`ARKIT_NAMES` order (``arkit_faps.csv``, derived from the ICT Face
    Model by ``tools/make_arkit_map.py``; see ``docs/arkit.md``)."""
    import numpy as np

    out = np.zeros((len(ARKIT_NAMES), FAP_COUNT))
    index = {n: k for k, n in enumerate(ARKIT_NAMES)}
    for row in read_table("arkit_faps.csv"):
        name = row["arkit"].strip()
        if name not in index:
            raise ValueError(f"arkit_faps.csv: unknown blendshape {name!r}")
        out[index[name], fap(row["fap"].strip()).number - 1] = float(row["value"])
    out.setflags(write=False)
    return out


@functools.cache
def arkit_fit() -> dict[str, float | None]:
    """ARKit name -> the residual of its FAP vector (``arkit_fit.csv``: the part of the ICT
    shape's feature-point motion its FAPs cannot make; None where there is no shape)."""
    return {row["arkit"].strip(): (float(row["residual"]) if row["residual"].strip() else None)
            for row in read_table("arkit_fit.csv")}
