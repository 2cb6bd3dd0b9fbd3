"""Facial Animation Parameter Units (FAPUs), measured on a neutral face.

ISO/IEC 14496-2 defines five distances on the neutral face (each FAPU is that distance
/ 1024) and an angle unit:

========  =============================================  ===========================
FAPU      reference distance on the neutral face          feature points (model axes)
========  =============================================  ===========================
IRISD0    iris diameter = upper to lower eyelid           3.1.y - 3.3.y (and 3.2/3.4)
ES0       eye separation (pupil centres)                  3.5.x - 3.6.x
ENS0      eye-nose separation                             pupil line .y - 9.15.y
MNS0      mouth-nose separation                           9.15.y - 2.2.y
MW0       mouth width (outer lip corners)                 8.3.x - 8.4.x
AU        angle unit                                      1e-5 rad
========  =============================================  ===========================

Distances are in model units and taken as absolute values; IRISD0 averages the two eyes.
When the pupils 3.5/3.6 are missing, the midpoints of the eye corners stand in for them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..errors import InputError
from .tables import AU as _AU

__all__ = ["Fapu", "fapu_from_feature_points"]


@dataclass(frozen=True)
class Fapu:
    """The five reference distances (model units) and the derived units."""

    IRISD0: float
    ES0: float
    ENS0: float
    MNS0: float
    MW0: float

    AU = _AU  # radians per angle unit

    @property
    def IRISD(self) -> float:
        return self.IRISD0 / 1024.0

    @property
    def ES(self) -> float:
        return self.ES0 / 1024.0

    @property
    def ENS(self) -> float:
        return self.ENS0 / 1024.0

    @property
    def MNS(self) -> float:
        return self.MNS0 / 1024.0

    @property
    def MW(self) -> float:
        return self.MW0 / 1024.0

    def unit(self, name: str) -> float:
        """Model units (or radians, for ``"AU"``) per FAP unit of FAPU ``name``."""
        if name not in ("IRISD", "ES", "ENS", "MNS", "MW", "AU"):
            raise KeyError(f"unknown FAPU {name!r}")
        return float(getattr(self, name))

    def reference(self) -> dict[str, float]:
        return {"IRISD0": self.IRISD0, "ES0": self.ES0, "ENS0": self.ENS0, "MNS0": self.MNS0, "MW0": self.MW0}

    def units(self) -> dict[str, float]:
        return {"IRISD": self.IRISD, "ES": self.ES, "ENS": self.ENS, "MNS": self.MNS, "MW": self.MW, "AU": self.AU}


def fapu_from_feature_points(points: Mapping[str, "np.ndarray | list[float]"], source: str = "feature points") -> Fapu:
    """Measure the FAPUs on a neutral face given its feature points (label -> xyz)."""
    def p(label: str) -> np.ndarray:
        v = points.get(label)
        if v is None:
            raise InputError(f"feature point {label} is needed to measure the FAPUs", source)
        return np.asarray(v, dtype=np.float64)

    def pupil(label: str, corner_a: str, corner_b: str) -> np.ndarray:
        if points.get(label) is not None:
            return p(label)
        return (p(corner_a) + p(corner_b)) / 2.0

    left = pupil("3.5", "3.7", "3.11")
    right = pupil("3.6", "3.8", "3.12")
    irisd0 = (abs(p("3.1")[1] - p("3.3")[1]) + abs(p("3.2")[1] - p("3.4")[1])) / 2.0
    es0 = abs(left[0] - right[0])
    ens0 = abs((left[1] + right[1]) / 2.0 - p("9.15")[1])
    mns0 = abs(p("9.15")[1] - p("2.2")[1])
    mw0 = abs(p("8.3")[0] - p("8.4")[0])
    values = {"IRISD0": irisd0, "ES0": es0, "ENS0": ens0, "MNS0": mns0, "MW0": mw0}
    for name, v in values.items():
        if not np.isfinite(v) or v <= 1e-9:
            raise InputError(f"{name} measures {v:g}: the face is degenerate", source)
    return Fapu(**{k: float(v) for k, v in values.items()})
