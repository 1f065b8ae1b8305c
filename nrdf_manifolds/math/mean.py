r"""Means of rotations on :math:`S^3/\{\pm 1\}`, per joint.

* :func:`chordal_mean`: the principal eigenvector of the scatter matrix
  :math:`\sum_i w_i q_i q_i^\top` (Markley et al., "Averaging quaternions", 2007). It is
  antipodally invariant by construction, so quaternions straddling ``w = 0`` (real BVH data,
  docs/design.md, "Real data sits at the cut locus") average correctly, and it needs no initial guess.
* :func:`karcher_mean`: the Riemannian (Frechet) mean, minimiser of
  :math:`\tfrac12\sum_i w_i d(x, q_i)^2`, by the fixed-point iteration
  :math:`x \leftarrow \operatorname{Exp}_x(\sum_i w_i \operatorname{Log}_x q_i / \sum_i w_i)`
  started from the chordal mean (which lies in the right basin for data concentrated within a
  quarter turn of the quaternion).
"""

from __future__ import annotations

from typing import Optional

import torch

from ..errors import InputError
from .quaternion import canonicalize
from .sphere import sphere_exp, sphere_log
from .validation import require_float

__all__ = ["chordal_mean", "karcher_mean"]


def _weights(q: torch.Tensor, weights: Optional[torch.Tensor]) -> torch.Tensor:
    if weights is None:
        return torch.full(q.shape[:1], 1.0 / q.shape[0], dtype=q.dtype, device=q.device)
    if weights.shape != q.shape[:1]:
        raise InputError(f"weights should have shape ({q.shape[0]},), got {tuple(weights.shape)}")
    return weights.to(q) / weights.sum()


def chordal_mean(q: torch.Tensor, weights: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Antipodally invariant average of unit quaternions ``q (N, ..., 4)`` over the first dim.

    Returns ``(..., 4)`` with ``w >= 0``: the unit eigenvector of the largest eigenvalue of
    :math:`\\sum_i w_i q_i q_i^\\top`, which maximises :math:`\\sum_i w_i \\langle x, q_i\\rangle^2`.
    """
    require_float(("q", q))
    if q.shape[0] == 0:
        raise InputError("chordal_mean needs at least one quaternion")
    w = _weights(q, weights)
    work = q.double() if q.dtype != torch.float64 else q
    scatter = torch.einsum("n,n...i,n...j->...ij", w.to(work), work, work)
    _, vectors = torch.linalg.eigh(scatter)
    return canonicalize(vectors[..., -1]).to(q.dtype)


def karcher_mean(
    q: torch.Tensor,
    weights: Optional[torch.Tensor] = None,
    *,
    max_iter: int = 100,
    tol: float = 1e-10,
) -> torch.Tensor:
    """Riemannian mean of unit quaternions ``q (N, ..., 4)`` over the first dim, ``(..., 4)``.

    Each trailing position (e.g. each joint of ``(N, K, 4)`` poses) gets its own mean. Iterates
    until the largest step is below ``tol`` (radians) or ``max_iter`` steps; computed in float64
    and returned in ``q``'s dtype, ``w >= 0``.
    """
    require_float(("q", q))
    w = _weights(q, weights).double()
    work = q.double()
    x = chordal_mean(work, w)
    w = w.reshape((-1,) + (1,) * (work.dim() - 1))
    for _ in range(max_iter):
        step = (w * sphere_log(x.expand_as(work), work)).sum(0)
        x = sphere_exp(x, step)
        if float(step.norm(dim=-1).max()) < tol:
            break
    return canonicalize(x).to(q.dtype)
