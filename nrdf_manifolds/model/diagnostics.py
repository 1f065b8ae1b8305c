r"""How close a learned field is to a distance field: its gradient against the exact one.

An exact L2 distance field :math:`d(\theta, \mathcal D)` has a Riemannian gradient of unit norm
pointing away from the nearest data pose :math:`\theta^\star`, :math:`-\log_\theta(\theta^\star) /
\lVert\log_\theta(\theta^\star)\rVert` (:func:`~nrdf_manifolds.math.pose_distance_gradient`);
with such a field, one step of RDFGrad's Eq. 8 at ``alpha = 1`` lands on the data. These checks
measure how far a network is from that: the norm of its Riemannian gradient, and the cosine
between its gradient and the exact one, per pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Sequence, cast

import torch

from ..errors import InputError
from ..math.choices import PoseNorm
from ..math.distance import POSE_NORMS, pose_distance, pose_distance_gradient
from ..math.sphere import project_tangent

__all__ = ["GradientAgreement", "compare_gradients", "gradient_agreement", "UNIT_BAND"]

#: The band of gradient norms counted as "a distance field's" (an exact L2 field has 1).
UNIT_BAND = (0.8, 1.25)


@dataclass
class GradientAgreement:
    """Per-pose comparison of a field's gradient with the exact distance field's.

    Attributes:
        grad_norm: ``(n,)`` norm over the K joints of the field's Riemannian gradient.
        cosine: ``(n,)`` cosine between the field's Riemannian gradient and the exact one
            (1: the same direction; NaN where either is zero).
        distances: ``(n,)`` the true distances the comparison was made at (as given).
    """

    grad_norm: torch.Tensor
    cosine: torch.Tensor
    distances: torch.Tensor

    def summary(self, *, min_distance: float = 0.1, bins: Sequence[float] = (0.0, 0.1, 0.3, 0.6, 1.0, float("inf"))) -> Dict[str, object]:
        """Share of poses at true distance >= ``min_distance`` whose gradient norm lies in
        :data:`UNIT_BAND`, median cosine there and over all, and both per distance bin."""
        far = self.distances >= min_distance
        in_band = (self.grad_norm >= UNIT_BAND[0]) & (self.grad_norm <= UNIT_BAND[1])
        rows: List[Dict[str, float]] = []
        for lo, hi in zip(bins[:-1], bins[1:]):
            m = (self.distances >= lo) & (self.distances < hi)
            if m.any():
                rows.append(
                    {
                        "lo": float(lo),
                        "hi": float(hi),
                        "count": int(m.sum()),
                        "unit_share": float(in_band[m].double().mean()),
                        "median_norm": float(self.grad_norm[m].median()),
                        "median_cosine": float(self.cosine[m].nanmedian()),
                    }
                )
        return {
            "min_distance": float(min_distance),
            "count": int(far.sum()),
            "unit_share": float(in_band[far].double().mean()) if far.any() else float("nan"),
            "median_cosine": float(self.cosine[far].nanmedian()) if far.any() else float("nan"),
            "median_cosine_all": float(self.cosine.nanmedian()) if self.cosine.numel() else float("nan"),
            "bins": rows,
        }


def compare_gradients(grad: torch.Tensor, exact: torch.Tensor, distances: torch.Tensor) -> GradientAgreement:
    r"""Per-pose norm of ``grad (n, K, 4)`` and its cosine to ``exact (n, K, 4)``, both tangent
    vectors at the same poses (the norm and inner product of the product of spheres: a sum over
    the K joints' 4-vectors).

    ``grad`` is usually a field's Riemannian gradient and ``exact`` the distance field's; any two
    tangent fields compare the same way (the exact gradient towards one pose set against another's,
    for instance). The cosine is NaN where either vector is zero.
    """
    if grad.shape != exact.shape or grad.dim() != 3 or grad.shape[-1] != 4:
        raise InputError(f"grad {tuple(grad.shape)} and exact {tuple(exact.shape)} must both be (n, K, 4)")
    if distances.shape != grad.shape[:1]:
        raise InputError(f"distances {tuple(distances.shape)} must be ({grad.shape[0]},)")
    n = torch.linalg.vector_norm(grad, dim=(-2, -1))
    ne = torch.linalg.vector_norm(exact, dim=(-2, -1))
    ok = (n > 0) & (ne > 0)
    cos = (grad * exact).sum((-2, -1)) / torch.where(ok, n * ne, torch.ones_like(n))
    return GradientAgreement(n, torch.where(ok, cos, torch.full_like(cos, float("nan"))), distances)


def gradient_agreement(
    field: torch.nn.Module, poses: torch.Tensor, nearest: torch.Tensor, *, norm: str = "l2", batch_size: int = 4096
) -> GradientAgreement:
    r"""Compare ``field``'s gradient at ``poses (n, K, 4)`` with the exact distance field's.

    Args:
        field: a distance field ``(..., K, 4) -> (...)`` (an :class:`~nrdf_manifolds.model.NRDF`).
        poses: poses in the frame the field takes.
        nearest: ``(n, K, 4)`` each pose's nearest data pose, in the same frame.
        norm: the pose norm of the field's labels (``"l2"``, ``"l1"`` or ``"mean"``).
        batch_size: poses per forward and backward pass (bounds memory).

    The field's Riemannian gradient is :math:`P(\theta)\nabla f`; the exact one is
    :func:`~nrdf_manifolds.math.pose_distance_gradient`. Returns a :class:`GradientAgreement`
    with ``distances`` the exact pose distance to ``nearest``.
    """
    if norm not in POSE_NORMS:
        raise InputError(f"unknown pose norm {norm!r}; expected one of {POSE_NORMS}")
    pose_norm = cast(PoseNorm, norm)  # one of POSE_NORMS, the values of PoseNorm (checked above)
    if poses.shape != nearest.shape:
        raise InputError(f"poses {tuple(poses.shape)} and nearest {tuple(nearest.shape)} must have the same shape")
    parts: List[GradientAgreement] = []
    dtype = next(field.parameters()).dtype if any(True for _ in field.parameters()) else poses.dtype
    for i in range(0, poses.shape[0], batch_size):
        x = poses[i : i + batch_size].to(dtype).detach().requires_grad_(True)
        y = nearest[i : i + batch_size].to(dtype)
        with torch.enable_grad():
            (g,) = torch.autograd.grad(field(x).sum(), x)
        x = x.detach()
        parts.append(compare_gradients(project_tangent(x, g), pose_distance_gradient(x, y, pose_norm), pose_distance(x, y, pose_norm)))
    return GradientAgreement(*(torch.cat([getattr(p, f) for p in parts]) for f in ("grad_norm", "cosine", "distances")))
