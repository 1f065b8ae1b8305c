"""Checks on pose tensors, shared by every entry point that accepts user poses.

Each ``*_problem`` function returns ``None`` when the input is fine and otherwise a one-line
message that names what was expected and what was found; :func:`validate_pose` raises it as a
:class:`~nrdf_manifolds.errors.PoseError`.
"""

from __future__ import annotations

from typing import Optional, Sequence, Tuple

import torch

from ..errors import PoseError

__all__ = [
    "require_float",
    "shape_problem",
    "finite_problem",
    "unit_problem",
    "tangent_problem",
    "validate_pose",
]


def _expected(K: Optional[int]) -> str:
    return f"(..., K={K}, 4)" if K is not None else "(..., K, 4)"


def shape_problem(shape: Sequence[int], K: Optional[int], name: str = "x") -> Optional[str]:
    """Problem with a pose shape: it must be ``(..., K, 4)`` (quaternions w, x, y, z last)."""
    shape = tuple(shape)
    if len(shape) < 2 or shape[-1] != 4 or (K is not None and shape[-2] != K):
        return f"`{name}` should have shape {_expected(K)} (unit quaternions w, x, y, z), got {shape}"
    return None


def finite_problem(x: torch.Tensor, name: str = "x") -> Optional[str]:
    """Problem if any entry of ``x`` is NaN or infinite."""
    bad = ~torch.isfinite(x)
    if bool(bad.any()):
        return f"`{name}` contains {int(bad.sum())} NaN or infinite entries"
    return None


def unit_problem(x: torch.Tensor, *, atol: float, rtol: float, name: str = "x") -> Optional[str]:
    """Problem if some quaternion of ``x (..., 4)`` is not of unit norm within tolerance."""
    norm = torch.linalg.vector_norm(x, dim=-1)
    off = (norm - 1).abs() > atol + rtol
    if bool(off.any()):
        worst = float((norm - 1).abs().max())
        return (
            f"`{name}` has {int(off.sum())} non-unit quaternions (largest | |q| - 1 | = {worst:.3g},"
            f" atol={atol}, rtol={rtol}); project with `projx` or normalise first"
        )
    return None


def tangent_problem(
    x: torch.Tensor, u: torch.Tensor, *, atol: float, rtol: float, name: str = "u"
) -> Optional[str]:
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


def validate_pose(
    x: torch.Tensor,
    K: Optional[int] = None,
    *,
    name: str = "x",
    unit: bool = True,
    atol: float = 1e-4,
    rtol: float = 0.0,
) -> torch.Tensor:
    """Raise :class:`PoseError` unless ``x`` is a finite floating-point ``(..., K, 4)`` tensor of
    unit quaternions (``unit=False`` skips the norm check). Returns ``x`` for chaining."""
    if not isinstance(x, torch.Tensor):
        raise PoseError(f"`{name}` should be a torch.Tensor of shape {_expected(K)}, got {type(x).__name__}")
    if not x.is_floating_point():
        raise PoseError(f"`{name}` should be a floating-point tensor of shape {_expected(K)}, got {x.dtype} (convert with .float())")
    problem = shape_problem(x.shape, K, name) or finite_problem(x, name)
    if problem is None and unit:
        problem = unit_problem(x, atol=atol, rtol=rtol, name=name)
    if problem is not None:
        raise PoseError(problem)
    return x
