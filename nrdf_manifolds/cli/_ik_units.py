"""``nrdf ik``'s length unit and joint map (kept out of ``cli/ik.py``, which reads the observations)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, Optional

from ..errors import InputError


def skeleton_unit(skeleton: Any, unit_cm: Optional[float]):
    """The skeleton's :class:`~nrdf_manifolds.data.units.LengthUnit`, printed when it is estimated
    or given; a bad ``--unit-cm`` or an unknowable unit is the library's error (one line)."""
    from ..data.units import length_unit

    unit = length_unit(skeleton, unit_cm)  # an InputError naming unit_cm (printed as --unit-cm)
    if unit.estimated or unit_cm is not None:
        print(unit.describe())
    return unit


def read_joint_map(path: Optional[Path]) -> Optional[Dict[str, Any]]:
    """The ``--joint-map`` JSON object: names to a joint name, or group names to lists of joint names."""
    if path is None:
        return None
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"--joint-map {path}: not a readable JSON file ({type(exc).__name__}: {exc})") from None
    ok = (
        isinstance(data, dict)
        and data
        and all(
            isinstance(k, str) and (isinstance(v, str) or (isinstance(v, list) and v and all(isinstance(n, str) for n in v)))
            for k, v in data.items()
        )
    )
    if not ok:
        raise InputError(
            f"--joint-map {path}: expected a JSON object of names to a joint name or to a list of joint names, "
            'e.g. {"Hand_L": "LeftHand"} or {"end_effectors": ["LeftHand", "RightHand"]}'
        )
    return data
