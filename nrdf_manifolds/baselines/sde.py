r"""The sub-VP SDE of score-SDE (Song et al., ICLR 2021), which GFPose's score models diffuse
poses with (:mod:`~nrdf_manifolds.baselines.score`).

SDE: the sub-VP SDE, :math:`\beta(t) = \beta_\min + t(\beta_\max - \beta_\min)`,
:math:`B(t) = \int_0^t \beta = \beta_\min t + \tfrac12 t^2 (\beta_\max - \beta_\min)`,

.. math::
    dx = -\tfrac12 \beta(t)\, x\, dt + \sqrt{\beta(t)\,(1 - e^{-2B(t)})}\; dw,
    \qquad x_t \mid x_0 \sim \mathcal N\big(m(t)\, x_0,\ \sigma(t)^2 I\big),

with :math:`m(t) = e^{-B(t)/2}` and :math:`\sigma(t) = 1 - e^{-B(t)}` (a standard deviation,
not a variance); at :math:`t = 1` (:math:`B = 10.05`) this is :math:`\mathcal N(0, I)` to within
:math:`e^{-5}`.
"""

from __future__ import annotations

from typing import Tuple

import torch

__all__ = ["perturb", "subvp_marginal", "subvp_sde"]


def _integral(t: torch.Tensor, beta_min: float, beta_max: float) -> torch.Tensor:
    return beta_min * t + 0.5 * t * t * (beta_max - beta_min)


def subvp_marginal(t: torch.Tensor, beta_min: float = 0.1, beta_max: float = 20.0) -> Tuple[torch.Tensor, torch.Tensor]:
    r"""``(m(t), sigma(t))``, each of ``t``'s shape: the sub-VP perturbation kernel
    :math:`x_t \sim \mathcal N(m(t) x_0, \sigma(t)^2 I)` with :math:`m = e^{-B/2}`,
    :math:`\sigma = 1 - e^{-B}`, :math:`B(t) = \int_0^t \beta` (module docstring)."""
    b = _integral(t, beta_min, beta_max)
    return torch.exp(-0.5 * b), -torch.expm1(-b)


def subvp_sde(x: torch.Tensor, t: torch.Tensor, beta_min: float = 0.1, beta_max: float = 20.0) -> Tuple[torch.Tensor, torch.Tensor]:
    r"""``(drift (B, D), diffusion (B,))`` of the sub-VP SDE at states ``x (B, D)`` and times
    ``t (B,)``: :math:`f = -\tfrac12\beta(t) x`, :math:`g = \sqrt{\beta(t)(1 - e^{-2B(t)})}`."""
    beta = beta_min + t * (beta_max - beta_min)
    g = torch.sqrt(beta * -torch.expm1(-2 * _integral(t, beta_min, beta_max)))
    return -0.5 * beta[:, None] * x, g


def perturb(
    x0: torch.Tensor, t: torch.Tensor, z: torch.Tensor, beta_min: float = 0.1, beta_max: float = 20.0
) -> Tuple[torch.Tensor, torch.Tensor]:
    r"""``(x_t, target)``, each ``(B, D)``: the data ``x0 (B, D)`` perturbed to times ``t (B,)``
    with noise ``z (B, D)``, :math:`x_t = m(t) x_0 + \sigma(t) z`, and the denoising score
    matching target :math:`-z/\sigma(t)`, which is the exact score
    :math:`\nabla \log \mathcal N(x_t; m(t) x_0, \sigma(t)^2 I) = -(x_t - m(t) x_0)/\sigma(t)^2`."""
    m, s = subvp_marginal(t, beta_min, beta_max)
    return m[:, None] * x0 + s[:, None] * z, -z / s[:, None]
