r"""Geodesic distances between joints and between poses, antipodally invariant.

Per joint: :math:`d(q, p) = \arccos|\langle q, p\rangle| \in [0, \pi/2]` (Definition 5 of the
paper), the arc length on :math:`S^3` and half the angle of the relative rotation. It is never
computed with ``arccos``, which loses half the digits at ``d = 0`` and has an infinite derivative
there: :func:`joint_distance` uses the chord, :func:`joint_distance_squared` the sine and cosine,
both accurate at ``d = 0`` and ``d = pi/2`` with finite gradients at both.

Pose distances over the K joints (the three used in the literature):

* ``"l1"``: :math:`\sum_j d_j`, the paper's metric (Eq. 10, p = 1);
* ``"mean"``: :math:`\frac1K \sum_j d_j`, what the paper's official code trains on (docs/design.md, "The paper's official code");
* ``"l2"``: :math:`\sqrt{\sum_j d_j^2}`, the Riemannian distance of the product manifold, the one
  that matches ``expmap``/``logmap``/``norm``.
"""

from __future__ import annotations

from typing import Tuple

import torch

from ..errors import InputError
from .choices import POSE_NORMS, PoseNorm
from .quaternion import atan2_ratio
from .sphere import dot, sphere_log
from .validation import require_float

__all__ = [
    "PoseNorm",
    "POSE_NORMS",
    "joint_distance",
    "joint_distance_squared",
    "pose_distance",
    "pose_distance_gradient",
    "pose_distance_squared",
    "reduce_joint_distances",
]


def _sine_cosine(q: torch.Tensor, p: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """``(v, c)``: the part of the nearer representative of ``p`` orthogonal to ``q`` and its
    cosine ``c = |<q, p>| >= 0``, so that ``|v| = sin d`` and ``c = cos d``."""
    inner = dot(q, p)
    c = inner.abs()
    v = torch.where(inner < 0, -p, p) - c * q
    return v, c


def joint_distance(q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    r"""Per-joint geodesic distance :math:`\arccos|\langle q,p\rangle|`, shape ``(...)`` from
    ``(..., 4)`` inputs.

    Computed from the shorter chord, :math:`2\arcsin(\min(|q - p|, |q + p|)/2)`: the ``min``
    picks the nearer representative of ``p`` without a sign test, and the chord is accurate at
    small angles. At ``q = ±p`` the distance has a cone point; its gradient there is the zero
    subgradient.
    """
    require_float(("q", q), ("p", p))
    chord = torch.minimum(torch.linalg.vector_norm(q - p, dim=-1), torch.linalg.vector_norm(q + p, dim=-1))
    return 2 * torch.asin((0.5 * chord).clamp(max=1))


def joint_distance_squared(q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    r"""Per-joint :math:`d(q,p)^2`, shape ``(...)``; smooth (twice differentiable) at ``q = ±p``,
    unlike the square of :func:`joint_distance`, which second-order solvers need."""
    require_float(("q", q), ("p", p))
    v, c = _sine_cosine(q, p)
    s2 = dot(v, v)
    return (s2 * atan2_ratio(s2, c).square()).squeeze(-1)


def reduce_joint_distances(d: torch.Tensor, norm: PoseNorm = "l2") -> torch.Tensor:
    """Reduce per-joint distances ``(..., K)`` to pose distances ``(...)`` with ``norm`` in
    ``"l1"`` (sum), ``"mean"`` or ``"l2"`` (root of the sum of squares)."""
    if norm == "l1":
        return d.sum(-1)
    if norm == "mean":
        return d.mean(-1)
    if norm == "l2":
        return torch.linalg.vector_norm(d, dim=-1)
    raise InputError(f"unknown pose norm {norm!r}; expected one of {POSE_NORMS}")


def pose_distance(x: torch.Tensor, y: torch.Tensor, norm: PoseNorm = "l2") -> torch.Tensor:
    """Distance between poses ``(..., K, 4)``, shape ``(...)``; see the module docstring for
    ``norm``. Invariant to flipping the sign of any joint of either pose."""
    return reduce_joint_distances(joint_distance(x, y), norm)


def pose_distance_squared(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    r"""Squared Riemannian (``"l2"``) distance :math:`\sum_j d_j^2` between poses
    ``(..., K, 4)``, shape ``(...)``; smooth at ``x = y``."""
    return joint_distance_squared(x, y).sum(-1)


def pose_distance_gradient(x: torch.Tensor, y: torch.Tensor, norm: PoseNorm = "l2") -> torch.Tensor:
    r"""Riemannian gradient at ``x`` of :math:`x \mapsto` :func:`pose_distance` ``(x, y, norm)``,
    shape ``(..., K, 4)`` (tangent at ``x``, layout ``w, x, y, z``).

    With :math:`u_j = -\log_{x_j}(y_j) / d_j` the unit direction that moves joint ``j`` away from
    ``y_j`` (zero where :math:`d_j = 0`):

    * ``"l2"``: :math:`-\log_x(y) / \lVert\log_x(y)\rVert = \sum_j (d_j / D)\, u_j`, unit norm;
    * ``"l1"``: :math:`\sum_j u_j`, norm :math:`\sqrt{K'}` (``K'`` joints away from ``y``);
    * ``"mean"``: :math:`\frac1K \sum_j u_j`.

    When ``y`` is the nearest data pose of ``x``, this is the gradient of the exact distance
    field :math:`d(x, \mathcal D)` (away from its medial axis): the direction a learned field's
    gradient should take. Zero (not NaN) where ``x = y`` and, per joint, where ``x_j = \pm y_j`` (to 100 ulps).
    At the cut locus (:math:`d_j = \pi/2`) the log's tie is broken as :func:`sphere_log` does.
    """
    log = sphere_log(x, y)
    d = torch.linalg.vector_norm(log, dim=-1, keepdim=True)  # (..., K, 1) per-joint distances
    # The log of two equal quaternions is rounding noise of size eps: below 100 eps its direction
    # means nothing, and the gradient is taken as the zero subgradient.
    small = 100 * torch.finfo(log.dtype).eps
    if norm == "l2":
        total = torch.linalg.vector_norm(d, dim=-2, keepdim=True)
        return torch.where(total > small, -log / total.clamp_min(small), torch.zeros_like(log))
    unit = torch.where(d > small, -log / d.clamp_min(small), torch.zeros_like(log))
    if norm == "l1":
        return unit
    if norm == "mean":
        return unit / x.shape[-2]
    raise InputError(f"unknown pose norm {norm!r}; expected one of {POSE_NORMS}")
