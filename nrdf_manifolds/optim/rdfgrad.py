r"""RDFGrad: the adaptive-step projection onto a distance field's zero set (paper Eq. 8).

For a distance field ``f`` on :math:`(S^3/\{\pm1\})^K` and a batch of poses, every pose takes

.. math::
    \theta_{k+1} = \operatorname{Exp}_{\theta_k}\!\Big(-\alpha\, f(\theta_k)\,
    \frac{g}{\lVert g\rVert}\Big),

with ``g`` the manifold's ``egrad2rgrad`` of the Euclidean gradient (Prop. 2 or the exact
Riemannian gradient, whichever the parameter's :class:`~nrdf_manifolds.ProductQuaternion` was
built with) and :math:`\lVert g\rVert` the norm over that pose's K joints. When
:math:`\lVert g\rVert = 1` (an exact L2 distance field) one step of ``alpha = 1`` moves exactly the
distance ``f`` and lands on the zero set. Variants:

* ``step="polyak"``: :math:`\alpha f g / \lVert g\rVert^2`, the same when
  :math:`\lVert g\rVert = 1` and shorter when it is larger (an L1-sum field has
  :math:`\lVert g\rVert = \sqrt K`, where Eq. 8 at ``alpha = 1`` diverges; DESIGN.md section 3);
* ``per_joint=True``: each joint's gradient normalised on its own (the official code's variant);
* stopping: a pose whose ``|f_k - f_{k-1}| < tol`` stops moving (``optimizer.active(param)``
  says which poses still move, so a caller can skip evaluating the others).
"""

from __future__ import annotations

from typing import Callable, Iterable, List, Optional, Sequence, Union

import torch
from torch.optim import Optimizer

from ..manifolds.product_quaternion import ProductQuaternion

__all__ = ["RDFGrad"]

Distances = Union[torch.Tensor, Sequence[torch.Tensor]]


class RDFGrad(Optimizer):
    """RDFGrad over ``geoopt.ManifoldParameter`` s on :class:`~nrdf_manifolds.ProductQuaternion`.

    Args:
        params: parameters ``(..., K, 4)`` (or param groups), each a ManifoldParameter on a
            ProductQuaternion manifold.
        alpha: step scale (the paper: 1).
        step: ``"rdfgrad"`` (Eq. 8, ``alpha f g / |g|``) or ``"polyak"`` (``alpha f g / |g|^2``).
        per_joint: normalise each joint's gradient separately (``"rdfgrad"`` only).
        tol: a pose stops once its distance changes by less than ``tol`` between steps.

    ``step(closure)``: the closure must zero the gradients, compute the distances ``f`` of every
    pose, back-propagate ``f.sum()`` (or a larger objective whose gradient should steer the
    step) and return ``f`` detached or not: one tensor of shape ``param.shape[:-2]``, or a
    sequence with one such tensor per parameter. ``step`` returns those distances.
    """

    def __init__(
        self,
        params: Iterable,
        alpha: float = 1.0,
        *,
        step: str = "rdfgrad",
        per_joint: bool = False,
        tol: float = 1e-5,
    ) -> None:
        if not alpha > 0:
            raise ValueError(f"alpha must be positive, got {alpha}")
        if step not in ("rdfgrad", "polyak"):
            raise ValueError(f"step must be 'rdfgrad' or 'polyak', got {step!r}")
        if per_joint and step == "polyak":
            raise ValueError("per_joint normalisation is defined for step='rdfgrad' only")
        if tol < 0:
            raise ValueError(f"tol must be non-negative, got {tol}")
        super().__init__(params, dict(alpha=alpha, step=step, per_joint=per_joint, tol=tol))
        for group in self.param_groups:
            for p in group["params"]:
                if not isinstance(getattr(p, "manifold", None), ProductQuaternion):
                    raise TypeError(
                        "RDFGrad steps geoopt.ManifoldParameter s on nrdf_manifolds.ProductQuaternion; "
                        f"got a {type(p).__name__} of shape {tuple(p.shape)}"
                    )

    def active(self, param: torch.Tensor) -> torch.Tensor:
        """Boolean mask ``param.shape[:-2]`` of the poses that still move."""
        state = self.state.get(param, {})
        return state["active"].bool() if "active" in state else torch.ones(param.shape[:-2], dtype=torch.bool, device=param.device)

    def steps_taken(self, param: torch.Tensor) -> torch.Tensor:
        """Steps each pose of ``param`` has moved, shape ``param.shape[:-2]``."""
        state = self.state.get(param, {})
        return state["steps"].long() if "steps" in state else torch.zeros(param.shape[:-2], dtype=torch.long, device=param.device)

    @torch.no_grad()
    def step(self, closure: Optional[Callable[[], Distances]] = None) -> Distances:  # type: ignore[override]
        if closure is None:
            raise ValueError("RDFGrad needs a closure that back-propagates and returns the per-pose distances f")
        with torch.enable_grad():
            distances = closure()
        params: List[torch.Tensor] = [p for g in self.param_groups for p in g["params"]]
        per_param = list(distances) if isinstance(distances, (list, tuple)) else [distances] * len(params)
        if len(per_param) != len(params):
            raise ValueError(f"the closure returned {len(per_param)} distance tensors for {len(params)} parameters")
        i = 0
        for group in self.param_groups:
            for p in group["params"]:
                f = per_param[i].detach()
                i += 1
                if p.grad is None:
                    continue
                if f.shape != p.shape[:-2]:
                    raise ValueError(f"distances should have shape {tuple(p.shape[:-2])} (one per pose), got {tuple(f.shape)}")
                self._step_param(p, f, group)
        return distances

    def _step_param(self, p: torch.Tensor, f: torch.Tensor, group: dict) -> None:
        state = self.state[p]
        if not state:
            state["active"] = torch.ones(p.shape[:-2], dtype=torch.bool, device=p.device)
            state["steps"] = torch.zeros(p.shape[:-2], dtype=torch.long, device=p.device)
        # load_state_dict casts every state tensor to the parameter's dtype: restore the kinds.
        active = state["active"].bool()
        if "prev_f" in state:
            active &= (state["prev_f"] - f).abs() >= group["tol"]
        state["active"] = active
        state["prev_f"] = f.clone()
        manifold: ProductQuaternion = p.manifold  # type: ignore[attr-defined]
        g = manifold.egrad2rgrad(p, p.grad)
        if group["per_joint"]:
            norm = torch.linalg.vector_norm(g, dim=-1, keepdim=True)
        else:
            norm = torch.linalg.vector_norm(g, dim=(-2, -1), keepdim=True)
        power = 2 if group["step"] == "polyak" else 1
        # Poses with a zero gradient (or that have stopped) do not move, instead of dividing by 0.
        moving = (norm > 0) & active[..., None, None]
        scale = torch.where(moving, group["alpha"] * f[..., None, None] / norm.clamp_min(1e-30) ** power, torch.zeros_like(norm))
        # The exp map keeps |q| as it is; evaluated in float64 from the base point's float64
        # projection onto the sphere, the only rounding left is the one cast back, so it does not
        # accumulate over steps (float32 iterates stay within 2e-7 of |q| = 1; evaluated in float32
        # they drifted 2.3e-6 in 60 steps). The (B, K, 4) step is negligible next to the network.
        base = p.double()
        base = base / torch.linalg.vector_norm(base, dim=-1, keepdim=True)
        p.copy_(manifold.expmap(base, (-scale * g).double()).to(p.dtype))
        state["steps"] = state["steps"].long() + active.long()
