"""Checks on quaternion tensors for the math and manifold layers.

Each ``*_problem`` function returns ``None`` when the input is fine and otherwise a one-line
message that names what was expected and what was found. The pose checks (shape, finite, unit
norm) and the one pose validator, :func:`~nrdf_manifolds.checks.check_poses`, live in
:mod:`nrdf_manifolds.checks`; they are re-exported here for the manifolds.
"""

from __future__ import annotations

from typing import Optional, Tuple

import torch

from ..checks import finite_problem, shape_problem, unit_problem
from ..errors import PoseError

__all__ = [
    "require_float",
    "shape_problem",
    "finite_problem",
    "unit_problem",
    "tangent_problem",
]


def tangent_problem(x: torch.Tensor, u: torch.Tensor, *, atol: float, rtol: float, name: str = "u") -> Optional[str]:
    """Problem if ``u`` is not tangent at ``x``: some joint has ``<x_j, u_j> != 0``."""
    inner = (x * u).sum(-1)
    off = inner.abs() > atol + rtol * torch.linalg.vector_norm(u, dim=-1)
    if bool(off.any()):
        return (
            f"`{name}` is not tangent: {int(off.sum())} joints have <x_j, {name}_j> != 0 "
            f"(largest {float(inner.abs().max()):.3g}, atol={atol}, rtol={rtol}); use `proju`"
        )
    return None


def require_float(*named: Tuple[str, object]) -> None:
    """Raise :class:`PoseError` unless every ``(name, value)`` is a floating-point tensor: torch's
    own errors for integer tensors or Python lists ("expected a floating point tensor", "'list'
    object has no attribute ...") name neither the argument nor the fix. Cheap (no data read)."""
    for name, x in named:
        if not isinstance(x, torch.Tensor):
            raise PoseError(f"`{name}` should be a torch.Tensor of quaternions (..., 4), got {type(x).__name__}")
        if not x.is_floating_point():
            raise PoseError(f"`{name}` should be a floating-point tensor, got {x.dtype} (convert with .float())")
