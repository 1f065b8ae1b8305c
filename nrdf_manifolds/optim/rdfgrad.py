r"""RDFGrad: the adaptive-step projection onto a distance field's zero set (paper Eq. 8).

For a distance field ``f`` on :math:`(S^3/\{\pm1\})^K` and a batch of poses, every pose takes

.. math::
    \theta_{k+1} = \operatorname{Exp}_{\theta_k}\!\Big(-\mathrm{lr}\, f(\theta_k)\,
    \frac{g}{\lVert g\rVert^p}\Big),

with ``g`` the manifold's ``egrad2rgrad`` of the Euclidean gradient (the exact Riemannian
gradient, or Prop. 2 when the parameter's :class:`~nrdf_manifolds.ProductQuaternion` was built
with ``rgrad="prop2"``), :math:`\lVert g\rVert` the norm over that pose's K joints and ``lr`` the
paper's :math:`\alpha`. ``step_rule="rdfgrad"`` is Eq. 8 (``p = 1``); ``step_rule="polyak"``
(``p = 2``) is the same on an L2 distance field (:math:`\lVert g\rVert = 1`) and shorter where the
learned field is steeper (docs/deviations.md, "The label norm decides whether RDFGrad works").
``step_rule="polyak-secant"`` multiplies each pose's Polyak step by a gain :math:`\lambda_k`
(:func:`secant_gain`): near the zero set a learned field is smooth, :math:`f \approx c\,d^{\,p}`
with :math:`p` up to 2, where the Polyak step covers only :math:`d/p`; the gain is the secant
estimate of :math:`p` along the pose's own path, and damps a step that overshot.
``per_joint=True`` normalises each joint's gradient on its
own (the variant of the official code, hynann/NRDF at commit e7dadbc; docs/design.md, "The paper's
official code"). A pose stops moving once
:math:`|f_k - f_{k-1}| <` ``tol``, or with ``stop_on_zero`` once :math:`f_k <` ``zero_tol``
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

import geoopt
import torch
from torch.optim import Optimizer

from ..errors import InputError, InputTypeError, PoseError, SettingError
from ..manifolds.product_quaternion import ProductQuaternion
from .settings import OVERSHOOT_GAIN, SECANT_BELOW, SECANT_GAIN, ProjectionSettings, default_settings, resolve_settings
from .stopping import still_moving

__all__ = ["RDFGrad", "secant_gain"]

Distances = Union[torch.Tensor, Sequence[torch.Tensor]]


class RDFGrad(Optimizer):
    """RDFGrad over ``geoopt.ManifoldParameter`` s, on :class:`~nrdf_manifolds.ProductQuaternion`
    or any other geoopt manifold.

    Args:
        params: parameters (or param groups), each a ManifoldParameter on a geoopt manifold: on
            a ProductQuaternion ``(..., K, 4)``; on any manifold, the last ``manifold.ndim``
            dimensions are one point and every leading index is a pose that steps on its own.
            The step goes through the manifold's ``egrad2rgrad``, ``norm``, ``projx`` and
            ``expmap`` (Eq. 8's exponential map; ``retr`` where a manifold has no ``expmap``).
        lr: step scale (the paper's alpha), finite and positive.
        step_rule: ``"rdfgrad"`` (Eq. 8, ``lr f g / |g|``), ``"polyak"`` (``lr f g / |g|^2``) or
            ``"polyak-secant"`` (the Polyak step times :func:`secant_gain`); not ``step``, the
            name of :meth:`step`.
        per_joint: normalise each joint's gradient separately (``"rdfgrad"`` only).
        tol: a pose stops once its distance changes by less than ``tol`` between steps.
        stop_on_zero: a pose also stops once its distance is below ``zero_tol`` (on the zero set).
        zero_tol: that distance (rad), >= 0.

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
        step_rule: Optional[str] = None,
        per_joint: Optional[bool] = None,
        tol: Optional[float] = None,
        stop_on_zero: Optional[bool] = None,
        zero_tol: Optional[float] = None,
    ) -> None:
        settings = resolve_settings(
            None, lr=lr, step_rule=step_rule, per_joint=per_joint, tol=tol, stop_on_zero=stop_on_zero, zero_tol=zero_tol
        )
        defaults = dict(
            lr=settings.lr,
            step_rule=settings.step_rule,
            per_joint=settings.per_joint,
            tol=settings.tol,
            stop_on_zero=settings.stop_on_zero,
            zero_tol=settings.zero_tol,
        )
        super().__init__(params, defaults)
        for group in self.param_groups:
            _group_settings(group)  # a param group may override the defaults: check its values too
            for p in group["params"]:
                manifold = getattr(p, "manifold", None)
                if not isinstance(manifold, geoopt.Manifold):
                    raise InputTypeError(
                        "RDFGrad steps geoopt.ManifoldParameter s (on nrdf_manifolds.ProductQuaternion or any "
                        f"geoopt manifold); got a {type(p).__name__} of shape {tuple(p.shape)}"
                    )
                if group["per_joint"]:
                    _check_per_joint(manifold)

    def active(self, param: torch.Tensor) -> torch.Tensor:
        """Boolean mask ``param.shape[:-2]`` (on a ProductQuaternion) of the poses that still move."""
        state = self.state.get(param, {})
        return state["active"].bool() if "active" in state else torch.ones(_pose_shape(param), dtype=torch.bool, device=param.device)

    def steps_taken(self, param: torch.Tensor) -> torch.Tensor:
        """Steps each pose of ``param`` has moved, shape ``param.shape[:-2]`` (on a ProductQuaternion)."""
        state = self.state.get(param, {})
        return state["steps"].long() if "steps" in state else torch.zeros(_pose_shape(param), dtype=torch.long, device=param.device)

    @torch.no_grad()
    def step(self, closure: Optional[Callable[[], Distances]] = None) -> Distances:  # type: ignore[override]
        if closure is None:
            raise InputError("RDFGrad needs a closure that back-propagates and returns the per-pose distances f")
        with torch.enable_grad():
            distances = closure()
        params: List[torch.Tensor] = [p for g in self.param_groups for p in g["params"]]
        per_param = [distances] * len(params) if isinstance(distances, torch.Tensor) else list(distances)
        if len(per_param) != len(params):
            raise InputError(f"the closure returned {len(per_param)} distance tensors for {len(params)} parameters")
        i = 0
        for group in self.param_groups:
            for p in group["params"]:
                f = per_param[i].detach()
                i += 1
                if p.grad is None:
                    continue
                if f.shape != _pose_shape(p):
                    raise InputError(f"distances should have shape {tuple(_pose_shape(p))} (one per pose), got {tuple(f.shape)}")
                self._step_param(p, f, group)
        return distances

    def _step_param(self, p: torch.Tensor, f: torch.Tensor, group: dict) -> None:
        assert p.grad is not None  # step() skips parameters without a gradient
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
            state["active"] = torch.ones(_pose_shape(p), dtype=torch.bool, device=p.device)
            state["steps"] = torch.zeros(_pose_shape(p), dtype=torch.long, device=p.device)
        # load_state_dict casts every state tensor to the parameter's dtype: restore the kinds.
        active = state["active"].bool()
        _check_finite(p, grad, f, active, settings.lr if "prev_f" in state else None)
        active = still_moving(active, state.get("prev_f"), f, settings.tol, stop_on_zero=settings.stop_on_zero, zero_tol=settings.zero_tol)
        state["active"] = active
        state["prev_f"] = f.clone()
        p.copy_(moved_poses(p.manifold, p, grad, f, active, settings, memory=state))  # type: ignore[attr-defined]
        state["steps"] = state["steps"].long() + active.long()


def secant_gain(length: torch.Tensor, memory: dict) -> torch.Tensor:
    r"""The gain :math:`\lambda_k` of ``step_rule="polyak-secant"`` for poses whose Polyak length
    (the Polyak step's length at ``lr = 1``) is :math:`r_k = f_k / \lVert g_k\rVert` (``length``,
    any shape); ``memory`` holds each pose's previous :math:`r_{k-1}` (``"polyak_length"``) and
    the length it then moved, :math:`L_{k-1}` (``"moved_length"``), and is updated in place.

    On :math:`f = c\,d^{\,p}` along the path, :math:`r = d/p`, so the step :math:`L_{k-1}` changed
    :math:`r` by :math:`L_{k-1}/p`: :math:`\hat p = L_{k-1} / (r_{k-1} - r_k)`, and
    :math:`\lambda_k = \hat p` moves the pose the whole :math:`d_k` (a secant step on :math:`r`):

    * :math:`\lambda_k = \mathrm{clamp}(\hat p, 1, 2)` once :math:`r_{k-1} <` ``SECANT_BELOW``
      (0.05 rad) and :math:`r_k < r_{k-1}`: far from the zero set a field is not of that form;
    * :math:`\lambda_k =` ``OVERSHOOT_GAIN`` (0.8) where :math:`r_k \ge r_{k-1}`: the last step
      overshot (poses zig-zag across a narrow valley of the field);
    * :math:`\lambda_k = 1` (the Polyak step) otherwise, and on a pose's first step.

    The constants live in :mod:`nrdf_manifolds.optim.settings`. The caller records the length
    moved, :math:`\mathrm{lr}\,\lambda_k r_k`, as ``memory["moved_length"]``.
    """
    previous = memory.get("polyak_length")
    gain = torch.ones_like(length)
    if previous is not None:
        moved = memory["moved_length"]
        known = torch.isfinite(previous)
        shrank = known & (length < previous)
        estimate = moved / (previous - length).clamp_min(1e-30)
        lo, hi = SECANT_GAIN
        gain = torch.where(shrank & (previous < SECANT_BELOW), estimate.clamp(lo, hi), gain)
        gain = torch.where(known & ~shrank, torch.full_like(gain, OVERSHOOT_GAIN), gain)
    memory["polyak_length"] = length.clone()
    return gain


def moved_poses(
    manifold: geoopt.Manifold,
    p: torch.Tensor,
    grad: torch.Tensor,
    f: torch.Tensor,
    active: torch.Tensor,
    settings: ProjectionSettings,
    memory: Optional[dict] = None,
) -> torch.Tensor:
    """The poses ``p (..., K, 4)`` after one RDFGrad step (the module docstring's formula), those
    not ``active`` (or with a zero gradient) where they are; each pose's step depends on its own
    rows only, so a caller may pass the moving poses alone (:func:`~nrdf_manifolds.optim.project`
    does, as its batch empties). ``step_rule="polyak-secant"`` needs ``memory``: a dict that
    carries :func:`secant_gain`'s per-pose state from one step to the next (for the rows of ``p``;
    empty before the first)."""
    g = manifold.egrad2rgrad(p, grad)
    point = (1,) * manifold.ndim  # the dimensions of one point, over which f and active broadcast
    if settings.per_joint:
        _check_per_joint(manifold)
        norm = torch.linalg.vector_norm(g, dim=-1, keepdim=True)
    else:
        norm = manifold.norm(p, g, keepdim=True)  # on a ProductQuaternion: the norm over the K joints
    power = 1 if settings.step_rule == "rdfgrad" else 2
    # Poses with a zero gradient (or that have stopped) do not move, instead of dividing by 0.
    moving = (norm > 0) & active.reshape(active.shape + point)
    scale = torch.where(moving, settings.lr * f.reshape(f.shape + point) / norm.clamp_min(1e-30) ** power, torch.zeros_like(norm))
    if settings.step_rule == "polyak-secant":
        if memory is None:
            raise InputTypeError("step_rule='polyak-secant' needs memory= (a dict carried from one step to the next)")
        length = torch.where(moving, f.reshape(f.shape + point) / norm.clamp_min(1e-30), torch.full_like(norm, float("inf")))
        scale = scale * secant_gain(length, memory)
        memory["moved_length"] = scale * norm
    # The exp map keeps |q| as it is; evaluated in float64 from the base point's float64
    # projection onto the sphere (projx), the only rounding left is the one cast back, so it does not
    # accumulate over steps (float32 iterates stay within 2e-7 of |q| = 1; evaluated in float32
    # they drifted 2.3e-6 in 60 steps). The (B, K, 4) step is negligible next to the network.
    base = manifold.projx(p.double())
    return _exp_or_retr(manifold, base, (-scale * g).double()).to(p.dtype)


def _pose_shape(p: torch.Tensor) -> torch.Size:
    """The batch shape of the poses ``p``: all but the last ``manifold.ndim`` dimensions (two,
    ``(K, 4)``, on a ProductQuaternion or for a plain tensor)."""
    manifold = getattr(p, "manifold", None)
    ndim = 2 if manifold is None else manifold.ndim
    return p.shape[: p.dim() - ndim]


def _check_per_joint(manifold: geoopt.Manifold) -> None:
    if not isinstance(manifold, ProductQuaternion):
        raise InputError(f"RDFGrad: per_joint=True normalises each joint of a ProductQuaternion pose; the parameter is on {manifold!r}")


def _exp_or_retr(manifold: geoopt.Manifold, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Eq. 8's ``Exp_x(u)``: the manifold's ``expmap``, or its ``retr`` where it has none."""
    try:
        return manifold.expmap(x, u)
    except NotImplementedError:
        return manifold.retr(x, u)


def _group_settings(group: dict) -> ProjectionSettings:
    """A param group's options as validated settings (a scheduler may have changed ``lr``)."""
    try:
        return default_settings().replace(
            lr=group["lr"],
            step_rule=group["step_rule"],
            per_joint=group["per_joint"],
            tol=group["tol"],
            stop_on_zero=group["stop_on_zero"],
            zero_tol=group.get("zero_tol"),
        )
    except (TypeError, ValueError) as exc:
        raise InputError(f"RDFGrad param group: {exc}") from None


def _check_finite(
    p: torch.Tensor,
    grad: torch.Tensor,
    f: torch.Tensor,
    active: torch.Tensor,
    lr: Optional[float] = None,
    rows: Optional[torch.Tensor] = None,
) -> None:
    """Refuse, naming the pose, what would silently turn a moving pose into NaN: a non-finite
    distance or gradient, or a joint that is not a unit quaternion (e.g. all zeros). ``lr``: the
    step scale of the steps already taken (``None`` before the first), blamed when a problem
    appears after them (:class:`~nrdf_manifolds.errors.SettingError`; otherwise
    :class:`~nrdf_manifolds.errors.PoseError`). ``rows``: each pose's index in the caller's batch,
    where ``p`` holds some of its poses."""

    def fail(what: str) -> Exception:
        if lr is not None:  # finite before the last step: the step overflowed
            return SettingError(
                f"RDFGrad: {what} after a step of lr={lr:g}: the step scale is too large (lr=, or prior_weight= in IK and fitting)"
            )
        return PoseError(f"RDFGrad: {what}")

    manifold = getattr(p, "manifold", None)
    quaternions = manifold is None or isinstance(manifold, ProductQuaternion)
    # One test of every row for the usual case (all is well): a projection runs this every step,
    # and the per-pose analysis below (which skips inactive rows) is a dozen operations more.
    fine = torch.isfinite(f).all() & torch.isfinite(grad).all()
    if quaternions:
        n = torch.linalg.vector_norm(p.detach(), dim=-1)
        fine = fine & (n >= 1e-6).all() & torch.isfinite(n).all()
    else:
        fine = fine & torch.isfinite(p.detach()).all()
    if bool(fine):
        return
    bad_f = active & ~torch.isfinite(f)
    if bool(bad_f.any()):
        raise fail(f"the closure returned non-finite distances for poses {_where(bad_f, rows)}")
    ndim = 2 if manifold is None else manifold.ndim  # the dimensions of one point
    finite_g = torch.isfinite(grad)
    bad_g = active & ~(finite_g.flatten(finite_g.dim() - ndim).all(-1) if ndim else finite_g)
    if bool(bad_g.any()):
        raise fail(f"non-finite gradients for poses {_where(bad_g, rows)}")
    if not quaternions:
        finite_p = torch.isfinite(p.detach())
        bad_p = active & ~(finite_p.flatten(finite_p.dim() - ndim).all(-1) if ndim else finite_p)
        if bool(bad_p.any()):
            raise fail(f"poses {_where(bad_p, rows)} are not finite")
        return
    bad_q = (~torch.isfinite(n) | (n < 1e-6)).any(-1) & active
    if bool(bad_q.any()):
        raise fail(f"poses {_where(bad_q, rows)} have a joint that is not a unit quaternion (zero, NaN or inf)")


def _where(mask: torch.Tensor, rows: Optional[torch.Tensor] = None) -> str:
    found = mask.nonzero() if rows is None else rows[mask].unsqueeze(1)
    idx = [tuple(i) if len(i) > 1 else i[0] for i in found.tolist()]
    return ", ".join(map(str, idx[:5])) + (f" and {len(idx) - 5} more" if len(idx) > 5 else "")
