"""The length unit of a skeleton's offsets, in centimetres: known, given or estimated.

BVH files do not state their unit, and AMASS clips are in metres. :func:`length_unit` decides,
in this order:

1. a unit the user gives (``--unit-cm``);
2. the unit of a known source: SMPL-family skeletons (AMASS) metres, which that format is in;
   when the skeleton's size agrees, the Bandai Namco body centimetres (its README), the ManipNet
   hand decimetres (:mod:`nrdf_manifolds.tasks.metrics` explains why);
3. otherwise an estimate from the skeleton's size: the longest path through its bones (for a
   person standing with arms down about hand to foot; for a hand thumb to little finger) is
   scaled to the Bandai Namco actors' 197 cm (a ManipNet hand's 36.7 cm for a hand skeleton).
   CMU-style BVH files, whose unit is about 5.6 cm, land here; the estimate is printed with the
   advice to pass ``--unit-cm`` for the exact value.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np

from ..errors import InputError
from .skeleton import Skeleton

__all__ = ["LengthUnit", "length_unit", "bone_span"]

#: Longest bone path (cm) of a reference skeleton per kind: the Bandai Namco body's (197.3 units of
#: 1 cm), the ManipNet hand's (3.67 units of 10 cm); an SMPL body's is near the Bandai one.
REFERENCE_SPAN_CM: Dict[str, float] = {"body": 197.3, "smpl": 197.3, "unknown": 197.3, "hand": 36.7}
#: Centimetres per unit of the known sources, by skeleton kind, and the spans (cm) in which a
#: skeleton of that kind is taken to be in that unit.
KNOWN_UNITS: Dict[str, Tuple[float, str, Tuple[float, float]]] = {
    "smpl": (100.0, "metres (SMPL/AMASS, whose format is in metres)", (0.0, float("inf"))),
    "body": (1.0, "centimetres (the Bandai Namco body's unit)", (100.0, 300.0)),
    "hand": (10.0, "decimetres (the ManipNet hand's unit)", (15.0, 80.0)),
}


@dataclass(frozen=True)
class LengthUnit:
    """Centimetres per skeleton unit (``cm``) and how that was decided (``how``, for printing);
    ``estimated`` when it came from the skeleton's size alone."""

    cm: float
    how: str
    estimated: bool = False

    def describe(self) -> str:
        """One line for the commands: the unit, and for an estimate how to set it exactly."""
        text = f"length unit: 1 skeleton unit = {self.cm:.3g} cm, {self.how}"
        return text + ("; pass --unit-cm to set it" if self.estimated else "")


def bone_span(skeleton: Skeleton) -> float:
    """The longest path through the skeleton's bones (sum of offset lengths, skeleton units; NaN
    when the offsets are unknown)."""
    lengths = np.linalg.norm(np.asarray(skeleton.offsets, dtype=np.float64), axis=1)
    if not np.isfinite(lengths).all():
        return float("nan")
    adjacent: List[List[Tuple[int, float]]] = [[] for _ in skeleton.names]
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            adjacent[j].append((p, lengths[j]))
            adjacent[p].append((j, lengths[j]))

    def farthest(start: int) -> Tuple[int, float]:
        dist, stack = {start: 0.0}, [start]
        while stack:
            u = stack.pop()
            for v, w in adjacent[u]:
                if v not in dist:
                    dist[v] = dist[u] + w
                    stack.append(v)
        end = max(dist, key=dist.__getitem__)
        return end, dist[end]

    end, _ = farthest(skeleton.roots[0])
    return farthest(end)[1]


def length_unit(skeleton: Optional[Skeleton], unit_cm: Optional[float] = None) -> LengthUnit:
    """The length unit of ``skeleton``'s offsets (module docstring); ``unit_cm``, when given,
    wins (an :class:`~nrdf_manifolds.errors.InputError`, a ``ValueError``, unless it is a positive
    finite number; ``skeleton`` may then be ``None``: a caller checks a given unit before any work)."""
    if unit_cm is not None:
        value = float(unit_cm)
        if not np.isfinite(value) or value <= 0:
            raise InputError(f"unit_cm should be a positive number of centimetres per skeleton unit, got {unit_cm}")
        return LengthUnit(value, "given (--unit-cm)")
    if skeleton is None:
        raise InputError("no skeleton and no unit_cm: the length unit is unknown")
    kind = skeleton.kind
    span = bone_span(skeleton)
    if kind in KNOWN_UNITS:
        cm, name, (lo, hi) = KNOWN_UNITS[kind]
        if not np.isfinite(span):  # offsets unknown (an AMASS clip without a body model): its format's unit
            return LengthUnit(cm, name)
        if lo <= span * cm <= hi:
            return LengthUnit(cm, name)
    if not np.isfinite(span) or span <= 0:
        raise InputError("the skeleton's offsets are unknown or zero: its length unit cannot be estimated; pass unit_cm=")
    reference = REFERENCE_SPAN_CM.get(kind, REFERENCE_SPAN_CM["unknown"])
    what = "hand" if kind == "hand" else "person"
    return LengthUnit(
        reference / span,
        f"estimated from the skeleton's size (its longest bone path, {span:.3g} units, taken as a {what}'s {reference:g} cm)",
        estimated=True,
    )
