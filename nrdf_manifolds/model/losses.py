r"""The terms of an NRDF's training loss (paper Sec. 4.2 and supplementary C.2).

Per batch: :math:`\operatorname{mean}|f(\hat\theta) - y| + \lambda\,\operatorname{mean}
f(\theta)` over ``B`` noisy poses :math:`\hat\theta` with labels ``y`` and ``B * clean_fraction``
clean data poses kept at 0, plus the optional terms on the field's gradient: the gradient
(Sobolev) term against the exact distance field's gradient (:func:`gradient_penalty`), the
eikonal term on its norm alone (:func:`eikonal_penalty`), and exactly labelled points on the
geodesics to the nearest data poses (:func:`segment_samples`). :func:`batch_loss` adds them up.
"""

from __future__ import annotations

from typing import Optional, cast

import torch

from ..errors import InputTypeError
from ..math.choices import PoseNorm
from ..math.distance import pose_distance, pose_distance_gradient
from ..math.sphere import geodesic, project_tangent
from .settings import TrainSettings

__all__ = ["batch_loss", "eikonal_penalty", "gradient_penalty", "segment_samples"]


def eikonal_penalty(net: torch.nn.Module, x: torch.Tensor, target: float) -> torch.Tensor:
    r"""Mean of :math:`(\lVert \operatorname{grad} f(x) \rVert - c)^2` over poses ``x (B, K, 4)``.

    ``grad f`` is the exact Riemannian gradient (the Euclidean gradient projected onto each
    joint's tangent space), its norm taken over the pose's K joints; ``c`` is the exact field's
    (:data:`~nrdf_manifolds.model.settings.EIKONAL_NORM`). Differentiable in the network's weights (double back-propagation).
    An exact field has this norm almost everywhere; a network fitted to labels only is free to be
    much steeper between the samples (the shipped prior before this term: median 1.24, 99th
    percentile 11.9 on noisy held-out poses), which is what makes Eq. 8's step overshoot.
    """
    x = x.detach().requires_grad_(True)
    (g,) = torch.autograd.grad(net(x).sum(), x, create_graph=True)
    rg = project_tangent(x, g)
    return (torch.linalg.vector_norm(rg, dim=(-2, -1)) - target).square().mean()


def gradient_penalty(
    net: torch.nn.Module, x: torch.Tensor, nearest: torch.Tensor, norm: PoseNorm, min_distance: float = 0.0
) -> torch.Tensor:
    r"""Mean of :math:`\lVert \operatorname{grad} f(x) - \operatorname{grad} d(x)\rVert^2` over the
    poses ``x (B, K, 4)`` whose true distance is at least ``min_distance``.

    ``nearest (B, K, 4)`` is each pose's nearest data pose, whose direction gives the exact
    distance field's Riemannian gradient (:func:`~nrdf_manifolds.math.pose_distance_gradient`:
    unit norm for L2 labels). Matching the whole vector fixes both the norm (what the eikonal
    term asks) and the direction, which is what RDFGrad's step follows. Differentiable in the
    network's weights (double back-propagation).
    """
    x = x.detach().requires_grad_(True)
    (g,) = torch.autograd.grad(net(x).sum(), x, create_graph=True)
    with torch.no_grad():
        xd = x.detach()
        exact = pose_distance_gradient(xd, nearest, norm)
        keep = pose_distance(xd, nearest, norm) >= min_distance if min_distance > 0 else None
    sq = (project_tangent(xd, g) - exact).square().sum((-2, -1))
    if keep is not None:
        return (sq * keep).sum() / keep.sum().clamp_min(1)
    return sq.mean()


def segment_samples(
    x: torch.Tensor, labels: torch.Tensor, nearest: torch.Tensor, generator: torch.Generator
) -> "tuple[torch.Tensor, torch.Tensor]":
    r"""Points on the geodesics from noisy poses to their nearest data poses, labelled exactly.

    For :math:`\hat\theta` with nearest data pose :math:`\theta^\star` at L2 distance ``y``, the
    point :math:`\gamma(\tau)` a fraction :math:`\tau \sim U(0, 1)` of the way along the
    minimising geodesic has the same nearest pose and distance :math:`(1 - \tau) y` (any closer
    data pose would be closer to :math:`\hat\theta` too, by the triangle inequality). These
    free, exact samples show the network that the distance falls at unit rate along the direction
    RDFGrad steps in. Returns ``(points (B, K, 4), labels (B,))``.
    """
    tau = torch.rand(x.shape[0], generator=generator).to(x)
    return geodesic(x, nearest, tau[:, None, None]), (1 - tau) * labels


def batch_loss(
    net: torch.nn.Module,
    s: TrainSettings,
    gen: torch.Generator,
    eikonal_target: float,
    xb: torch.Tensor,
    yb: torch.Tensor,
    cb: torch.Tensor,
    nb: Optional[torch.Tensor],
    rows: int,
) -> torch.Tensor:
    """The loss of one batch (module docstring): L1 of the predictions on the noisy poses ``xb
    (b, K, 4)`` to their labels ``yb (b,)``, the clean-pose term on ``cb``, and the optional
    segment, gradient and eikonal terms (those need the nearest data poses ``nb``, drawn from
    ``gen``, and the eikonal norm ``eikonal_target``); ``rows`` is this rank's share of noisy poses."""
    n_seg = int(round(rows * s.segment_fraction))
    if n_seg:
        if nb is None:
            raise InputTypeError("batch_loss(): the segment samples (segment_fraction > 0) need the nearest data poses nb")
        xs, ys = segment_samples(xb[:n_seg], yb[:n_seg], nb[:n_seg], gen)
        xb, yb, nb = torch.cat((xb, xs)), torch.cat((yb, ys)), torch.cat((nb, nb[:n_seg]))
    pred = net(torch.cat((xb, cb)))
    loss = (pred[: xb.shape[0]] - yb).abs().mean()
    if cb.shape[0]:
        loss = loss + s.clean_weight * pred[xb.shape[0] :].mean()
    if s.gradient_weight > 0:
        n_grad = max(1, int(round(rows * s.gradient_fraction)))
        if nb is None:
            raise InputTypeError("batch_loss(): the gradient term (gradient_weight > 0) needs the nearest data poses nb")
        norm = cast(PoseNorm, s.norm)  # TrainSettings refuses a gradient term with a label norm not in POSE_NORMS
        loss = loss + s.gradient_weight * gradient_penalty(net, xb[:n_grad], nb[:n_grad], norm, s.gradient_min_distance)
    if s.eikonal_weight > 0:
        n_eik = max(1, int(round(xb.shape[0] * s.eikonal_fraction)))
        loss = loss + s.eikonal_weight * eikonal_penalty(net, xb[:n_eik], eikonal_target)
    return loss
