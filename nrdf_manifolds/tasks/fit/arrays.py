"""The one check of the fit's observation arrays (keypoints, joints, rotations, cameras, roots)."""

from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np
import torch

from ...errors import PoseError

__all__ = ["observation_array"]


def observation_array(value: Any, shape: Sequence[Optional[int]], name: str, *, allow_nan: bool = False) -> torch.Tensor:
    """``value`` as a float64 tensor of ``shape`` (``None``: any size), real and finite (NaN
    allowed with ``allow_nan``, for entries a zero weight masks), or a one-line
    :class:`~nrdf_manifolds.errors.PoseError` naming ``name``."""
    try:
        arr = np.asarray(value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else value)
    except (TypeError, ValueError) as exc:
        raise PoseError(f"{name} should be an array of numbers ({exc})") from None
    if np.iscomplexobj(arr) or arr.dtype.kind not in "biuf":
        raise PoseError(f"{name} should hold real numbers, got dtype {arr.dtype}")
    want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
        raise PoseError(f"{name} should have shape {want}, got {arr.shape}")
    arr = arr.astype(np.float64)
    bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
    if bad.any():
        raise PoseError(f"{name} has {'infinite' if allow_nan else 'NaN or infinite'} values")
    return torch.from_numpy(arr)
