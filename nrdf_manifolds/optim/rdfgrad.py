r"""RDFGrad: the adaptive-step projection onto a distance field's zero set (paper Eq. 8).

For a distance field ``f`` on :math:`(S^3/\{\pm1\})^K` and a batch of poses, every pose takes

.. math::
    \theta_{k+1} = \operatorname{Exp}_{\theta_k}\!\Big(-\mathrm{lr}\, f(\theta_k)\,
    \frac{g}{\lVert g\rVert^p}\Big),

with ``g`` the manifold's ``egrad2rgrad`` of the Euclidean gradient (the exact Riemannian
gradient, or Prop. 2 when the parameter's :class:`~nrdf_manifolds.ProductQuaternion` was built
with ``rgrad="prop2"``), :math:`\lVert g\rVert` the norm over that pose's K joints and ``lr`` the
paper's :math:`\alpha`. ``step="rdfgrad"`` is Eq. 8 (``p = 1``): when :math:`\lVert g\rVert = 1`
(an exact L2 distance field) one step of ``lr = 1`` moves exactly the distance ``f`` and lands on
the zero set. ``step="polyak"`` (``p = 2``) is the same there and shorter where the learned field is
steeper than a distance field (an L1-sum field has :math:`\lVert g\rVert = \sqrt K`, where Eq. 8 at
``lr = 1`` diverges; docs/design.md, "The label norm decides whether RDFGrad works"). ``per_joint=True`` normalises each joint's gradient on its
own (the variant of the official code, hynann/NRDF at commit e7dadbc; docs/design.md, "The paper's
official code"). A pose stops moving once
:math:`|f_k - f_{k-1}| <` ``tol``, or with ``stop_on_zero`` once :math:`f_k <` ``tol``
(:func:`~nrdf_manifolds.optim.stopping.still_moving`);
``optimizer.active(param)`` says which poses still move, so a caller can skip evaluating the others.

Every option not given is taken from :func:`~nrdf_manifolds.optim.settings.default_settings` (the
configuration the denoising benchmark measures best); the paper's are
``ProjectionSettings.preset("paper")``. As for any ``torch.optim.Optimizer``, the options live in
the param groups (``group["lr"]`` is the step scale), so ``torch.optim.lr_scheduler`` schedules
and ``state_dict`` round trips work unchanged.
"""

from __future__ import annotations

from typing import Callable, Iterable, List, Optional, Sequence, Union

import torch
from torch.optim import Optimizer

from ..errors import InputError, InputTypeError, PoseError, SettingError
from ..manifolds.product_quaternion import ProductQuaternion
from .settings import ProjectionSettings, default_settings, resolve_settings
from .stopping import still_moving

__all__ = ["RDFGrad"]

Distances = Union[torch.Tensor, Sequence[torch.Tensor]]


class RDFGrad(Optimizer):
    """RDFGrad over ``geoopt.ManifoldParameter`` s on :class:`~nrdf_manifolds.ProductQuaternion`.

    Args:
        params: parameters ``(..., K, 4)`` (or param groups), each a ManifoldParameter on a
            ProductQuaternion manifold; every leading index is a pose that steps on its own.
        lr: step scale (the paper's alpha), finite and positive.
        step: ``"rdfgrad"`` (Eq. 8, ``lr f g / |g|``) or ``"polyak"`` (``lr f g / |g|^2``).
        per_joint: normalise each joint's gradient separately (``"rdfgrad"`` only).
        tol: a pose stops once its distance changes by less than ``tol`` between steps.
        stop_on_zero: a pose also stops once its distance is below ``tol`` (on the zero set).

    Options left ``None`` come from :func:`~nrdf_manifolds.optim.settings.default_settings`.

    ``step(closure)``: as for ``torch.optim.LBFGS`` the closure is required; it must zero the
    gradients, compute the distances ``f`` of every pose, back-propagate ``f.sum()`` (or a larger
    objective whose gradient should steer the step) and return ``f``: one tensor of shape
    ``param.shape[:-2]``, or a sequence with one such tensor per parameter. ``step`` returns it.

    Example:
        >>> opt = RDFGrad([theta])                       # the library's defaults
        >>> sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=0.9)
        >>> for _ in range(20):
        ...     opt.step(closure)
        ...     sched.step()
    """

    def __init__(
        self,
        params: Iterable,
        lr: Optional[float] = None,
        *,
        step: Optional[str] = None,
        per_joint: Optional[bool] = None,
        tol: Optional[float] = None,
        stop_on_zero: Optional[bool] = None,
    ) -> None:
        settings = resolve_settings(None, lr=lr, step=step, per_joint=per_joint, tol=tol, stop_on_zero=stop_on_zero)
        defaults = dict(lr=settings.lr, step=settings.step, per_joint=settings.per_joint, tol=settings.tol, stop_on_zero=settings.stop_on_zero)
        super().__init__(params, defaults)
        for group in self.param_groups:
            _group_settings(group)  # a param group may override the defaults: check its values too
            for p in group["params"]:
                if not isinstance(getattr(p, "manifold", None), ProductQuaternion):
                    raise InputTypeError(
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
            raise InputError("RDFGrad needs a closure that back-propagates and returns the per-pose distances f")
        with torch.enable_grad():
            distances = closure()
        params: List[torch.Tensor] = [p for g in self.param_groups for p in g["params"]]
        per_param = list(distances) if isinstance(distances, (list, tuple)) else [distances] * len(params)
        if len(per_param) != len(params):
            raise InputError(f"the closure returned {len(per_param)} distance tensors for {len(params)} parameters")
        i = 0
        for group in self.param_groups:
            for p in group["params"]:
                f = per_param[i].detach()
                i += 1
                if p.grad is None:
                    continue
                if f.shape != p.shape[:-2]:
                    raise InputError(f"distances should have shape {tuple(p.shape[:-2])} (one per pose), got {tuple(f.shape)}")
                self._step_param(p, f, group)
        return distances

    def _step_param(self, p: torch.Tensor, f: torch.Tensor, group: dict) -> None:
        step_poses(p, p.grad, f, self.state[p], _group_settings(group))


def step_poses(p: torch.Tensor, grad: torch.Tensor, f: torch.Tensor, state: dict, settings: ProjectionSettings) -> None:
    """One RDFGrad step of the poses ``p (..., K, 4)`` (a ManifoldParameter on a
    :class:`~nrdf_manifolds.ProductQuaternion`), in place, given their Euclidean gradient ``grad``
    and distances ``f (...)``: the functional core of :meth:`RDFGrad.step`.

    ``state`` holds the per-pose ``"active"``, ``"steps"`` and ``"prev_f"`` (created on the first
    call; the optimizer keeps it in ``self.state[p]``). :func:`~nrdf_manifolds.optim.project` calls
    this directly: constructing a ``torch.optim.Optimizer`` imports ``torch._dynamo`` the first time
    in a process (seconds), which the projection, its callers and every command would pay.
    """
    with torch.no_grad():
        if not state:
            state["active"] = torch.ones(p.shape[:-2], dtype=torch.bool, device=p.device)
            state["steps"] = torch.zeros(p.shape[:-2], dtype=torch.long, device=p.device)
        # load_state_dict casts every state tensor to the parameter's dtype: restore the kinds.
        active = state["active"].bool()
        _check_finite(p, grad, f, active, settings.lr if "prev_f" in state else None)
        active = still_moving(active, state.get("prev_f"), f, settings.tol, stop_on_zero=settings.stop_on_zero)
        state["active"] = active
        state["prev_f"] = f.clone()
        p.copy_(moved_poses(p.manifold, p, grad, f, active, settings))  # type: ignore[attr-defined]
        state["steps"] = state["steps"].long() + active.long()


def moved_poses(
    manifold: ProductQuaternion, p: torch.Tensor, grad: torch.Tensor, f: torch.Tensor, active: torch.Tensor, settings: ProjectionSettings
) -> torch.Tensor:
    """The poses ``p (..., K, 4)`` after one RDFGrad step (the module docstring's formula), those
    not ``active`` (or with a zero gradient) where they are; each pose's step depends on its own
    rows only, so a caller may pass the moving poses alone (:func:`~nrdf_manifolds.optim.project`
    does, as its batch empties)."""
    g = manifold.egrad2rgrad(p, grad)
    if settings.per_joint:
        norm = torch.linalg.vector_norm(g, dim=-1, keepdim=True)
    else:
        norm = torch.linalg.vector_norm(g, dim=(-2, -1), keepdim=True)
    power = 2 if settings.step == "polyak" else 1
    # Poses with a zero gradient (or that have stopped) do not move, instead of dividing by 0.
    moving = (norm > 0) & active[..., None, None]
    scale = torch.where(moving, settings.lr * f[..., None, None] / norm.clamp_min(1e-30) ** power, torch.zeros_like(norm))
    # The exp map keeps |q| as it is; evaluated in float64 from the base point's float64
    # projection onto the sphere, the only rounding left is the one cast back, so it does not
    # accumulate over steps (float32 iterates stay within 2e-7 of |q| = 1; evaluated in float32
    # they drifted 2.3e-6 in 60 steps). The (B, K, 4) step is negligible next to the network.
    base = p.double()
    base = base / torch.linalg.vector_norm(base, dim=-1, keepdim=True)
    return manifold.expmap(base, (-scale * g).double()).to(p.dtype)


def _group_settings(group: dict) -> ProjectionSettings:
    """A param group's options as validated settings (a scheduler may have changed ``lr``)."""
    try:
        return default_settings().replace(
            lr=group["lr"], step=group["step"], per_joint=group["per_joint"], tol=group["tol"], stop_on_zero=group["stop_on_zero"]
        )
    except (TypeError, ValueError) as exc:
        raise InputError(f"RDFGrad param group: {exc}") from None


def _check_finite(p: torch.Tensor, grad: torch.Tensor, f: torch.Tensor, active: torch.Tensor, lr: Optional[float] = None,
                  rows: Optional[torch.Tensor] = None) -> None:
    """Refuse, naming the pose, what would silently turn a moving pose into NaN: a non-finite
    distance or gradient, or a joint that is not a unit quaternion (e.g. all zeros). ``lr``: the
    step scale of the steps already taken (``None`` before the first), blamed when a problem
    appears after them (:class:`~nrdf_manifolds.errors.SettingError`; otherwise
    :class:`~nrdf_manifolds.errors.PoseError`). ``rows``: each pose's index in the caller's batch,
    where ``p`` holds some of its poses."""
    def fail(what: str) -> Exception:
        if lr is not None:  # finite before the last step: the step overflowed
            return SettingError(f"RDFGrad: {what} after a step of lr={lr:g}: the step scale is too large (lr=, or prior_weight= in IK and fitting)")
        return PoseError(f"RDFGrad: {what}")

    bad_f = active & ~torch.isfinite(f)
    if bool(bad_f.any()):
        raise fail(f"the closure returned non-finite distances for poses {_where(bad_f, rows)}")
    bad_g = active & ~torch.isfinite(grad).all(-1).all(-1)
    if bool(bad_g.any()):
        raise fail(f"non-finite gradients for poses {_where(bad_g, rows)}")
    n = torch.linalg.vector_norm(p.detach(), dim=-1)
    bad_q = (~torch.isfinite(n) | (n < 1e-6)).any(-1) & active
    if bool(bad_q.any()):
        raise fail(f"poses {_where(bad_q, rows)} have a joint that is not a unit quaternion (zero, NaN or inf)")


def _where(mask: torch.Tensor, rows: Optional[torch.Tensor] = None) -> str:
    found = mask.nonzero() if rows is None else rows[mask].unsqueeze(1)
    idx = [tuple(i) if len(i) > 1 else i[0] for i in found.tolist()]
    return ", ".join(map(str, idx[:5])) + (f" and {len(idx) - 5} more" if len(idx) > 5 else "")
