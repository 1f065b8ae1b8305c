"""Projecting poses onto a distance field's zero set, by RDFGrad or a baseline, through one call.

``project(model, poses, method=...)`` runs every method through its standard solver on the same
field and returns the same :class:`Projection`:

* ``"rdfgrad"``: :class:`~nrdf_manifolds.optim.RDFGrad`'s step (Eq. 8, or its Polyak step;
  its functional core :func:`~nrdf_manifolds.optim.rdfgrad.moved_poses`, on the poses still moving) on a geoopt
  ``ManifoldParameter`` with exponential-map steps (``lr``, ``step_rule``, ``per_joint``, ``rgrad``);
* ``"sgd-renorm"``: Pose-NDF's projection, ``torch.optim.SGD`` on a plain tensor with the step
  ``lr f g_E / |g_E|``, then every joint renormalised and flipped to ``w >= 0``;
* ``"rsgd"`` / ``"radam"``: geoopt's ``RiemannianSGD`` / ``RiemannianAdam`` on ``sum f``
  (``lr``, ``momentum`` for RiemannianSGD);
* ``"pymanopt-sd"`` / ``"pymanopt-cg"``: pymanopt's ``SteepestDescent`` (backtracking line
  search) / ``ConjugateGradient`` on :class:`nrdf_manifolds.pymanopt.ProductQuaternion`, one
  problem per pose, the network as a ``@pymanopt.function.pytorch`` cost.

Every method stops a pose once its distance changes by less than ``tol`` between steps
(:func:`~nrdf_manifolds.optim.stopping.still_moving`; pymanopt: its own criteria with
``min_step_size = tol``), or after ``max_steps``. Settings not given come from
:func:`~nrdf_manifolds.optim.settings.default_settings`, the configuration the denoising
benchmark measures best.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Optional, Union

import geoopt
import numpy as np
import torch

from ..checks import check_poses
from ..errors import InputError, InputTypeError, PoseError, SettingError
from ..manifolds.product_quaternion import ProductQuaternionExact
from ..math.quaternion import canonicalize, qnormalize
from .rdfgrad import _check_finite as check_finite_step
from .rdfgrad import moved_poses
from .settings import BASELINE_LR, METHODS, ProjectionSettings, resolve_settings
from .stopping import still_moving

__all__ = ["METHODS", "Projection", "project", "projection_settings"]


@dataclass(frozen=True, eq=False)
class Projection:
    """Result of :func:`project` (frozen: built once, by the solver that ran).

    Attributes:
        poses: ``(B, K, 4)`` projected poses.
        distances: ``(B,)`` final field values.
        steps: ``(B,)`` steps each pose moved.
        history: ``(T, B)`` field values before each step (and after the last), NaN once a
            pose has stopped (pymanopt: its logged costs).
        method: the method that ran.
        settings: the settings it ran with (defaults filled in).
    """

    poses: torch.Tensor
    distances: torch.Tensor
    steps: torch.Tensor
    history: torch.Tensor
    method: str
    settings: ProjectionSettings


def _field(model: torch.nn.Module) -> Callable[[torch.Tensor], torch.Tensor]:
    dtype = next(model.parameters()).dtype
    return lambda x: model(x.to(dtype)).to(x.dtype)


def _loop(x: torch.Tensor, f_of: Callable, step: Callable, s: ProjectionSettings, compact: bool = False):
    """Shared driver for the torch solvers: per-pose stopping, steps and history.

    Each step evaluates the field (forward and backward) on the poses still moving only, so
    converged poses cost nothing more; ``step(f_active, f_all, active, idx, moving, x_active)``
    gets that forward pass (with its graph, rows ``idx``) and the latest value of every pose. With
    ``compact`` the pass is of ``x_active``, a leaf copy of those rows (its gradient has their rows
    only, not the whole batch's); else ``x_active`` is None and the graph reaches ``x``. With
    ``s.keep_best`` also returns each pose's lowest-valued iterate and its value (else ``(None, None)``).
    """
    B = x.shape[0]
    max_steps = s.max_steps
    active = torch.ones(B, dtype=torch.bool)
    steps = torch.zeros(B, dtype=torch.long)
    f_all: Optional[torch.Tensor] = None
    best_f: Optional[torch.Tensor] = None
    best_x: Optional[torch.Tensor] = None
    history: List[torch.Tensor] = []
    for it in range(max_steps + 1):
        idx = active.nonzero().squeeze(1)
        x_act = None
        with torch.enable_grad():
            if compact:
                x_act = (x if idx.numel() == B else x[idx]).detach().requires_grad_(True)
                f_act = f_of(x_act)
            else:
                f_act = f_of(x if idx.numel() == B else x[idx])
        prev = f_all
        f_all = f_act.detach().clone() if prev is None else prev.clone().index_copy_(0, idx, f_act.detach())
        if not s.keep_best:
            pass  # no lowest iterate to keep: a (B, K, 4) gather and scatter fewer per step
        elif best_f is None or best_x is None:  # both None until the first pass, then both set
            best_f, best_x = f_all.clone(), x.detach().clone()
        else:
            better = f_all < best_f
            best_f = torch.where(better, f_all, best_f)
            best_x[better] = x.detach()[better]
        # A pose's history ends with the value it stopped at, then NaN.
        history.append(torch.where(active, f_all, torch.full_like(f_all, float("nan"))))
        bad = active & ~torch.isfinite(f_all)
        if bool(bad.any()):
            where = bad.nonzero().squeeze(1).tolist()[:5]
            if it:  # the poses were finite before: the step overflowed
                raise SettingError(
                    f"project(): the poses {where} became non-finite after {it} step{'s' if it > 1 else ''}: the step scale (lr=) is too large"
                )
            raise PoseError(f"project(): the field returned non-finite values for poses {where}")
        active = still_moving(active, prev, f_all, s.tol, stop_on_zero=s.stop_on_zero, zero_tol=s.zero_tol)
        if not bool(active.any()) or len(history) > max_steps:
            break
        moving = active[idx]
        step(f_act, f_all, active, idx, moving, x_act)
        steps += active.long()
    return f_all, steps, torch.stack(history), (best_x, best_f)


def projection_settings(
    method: str = "rdfgrad", settings: Union[None, str, ProjectionSettings] = None, **overrides: Any
) -> ProjectionSettings:
    """The settings :func:`project` runs ``method`` with, given ``settings`` and ``overrides``
    (checked, defaults filled in): what :attr:`Projection.settings` records.

    The one resolution of a projection's options (:func:`~nrdf_manifolds.optim.settings.resolve_settings`
    with the method's rules): an option that does not apply to ``method`` raises
    :class:`~nrdf_manifolds.errors.InputTypeError` instead of being ignored, and a baseline
    method's step scale is its own (:data:`~nrdf_manifolds.optim.settings.BASELINE_LR`) unless
    ``lr`` is given.
    """
    if method not in METHODS:
        raise InputError(f"unknown projection method {method!r}; expected one of {METHODS}")
    for name, methods in _ONLY.items():
        if overrides.get(name) is not None and method not in methods:
            raise InputTypeError(f"project(): {name}= applies to method {' or '.join(repr(m) for m in methods)}, not {method!r}")
    lr = overrides.pop("lr", None)
    s = resolve_settings(settings, **overrides)
    if method == "rdfgrad":
        return s.replace(lr=lr)
    return s.replace(lr=BASELINE_LR.get(method, s.lr) if lr is None else lr)


def project(
    model: torch.nn.Module,
    poses: torch.Tensor,
    *,
    method: str = "rdfgrad",
    settings: Union[None, str, ProjectionSettings] = None,
    **overrides: Any,
) -> Projection:
    """Project ``poses (B, K, 4)`` (the model's joints, BVH convention) onto the model's zero set.

    Args:
        model: the field, ``(B, K, 4) -> (B,)`` (an :class:`~nrdf_manifolds.model.NRDF`).
        poses: unit quaternions ``(w, x, y, z)``, any joint sign.
        method: one of :data:`METHODS` (module docstring).
        settings: a :class:`~nrdf_manifolds.optim.settings.ProjectionSettings` or a preset name
            (``"paper"``...); ``None``: the library's defaults
            (:func:`~nrdf_manifolds.optim.settings.default_settings`).
        **overrides: single settings replacing those of ``settings``, by their
            :class:`~nrdf_manifolds.optim.settings.ProjectionSettings` names (``None``: not given):

            * ``lr``: step scale: RDFGrad's alpha, Pose-NDF's SGD step scale, geoopt's learning
              rate (a baseline's default: :data:`~nrdf_manifolds.optim.settings.BASELINE_LR`);
            * ``step_rule``, ``per_joint``: RDFGrad's step rule (``"rdfgrad"``: Eq. 8,
              ``"polyak"``) and per-joint normalisation (``method="rdfgrad"`` only);
            * ``rgrad``: gradient variant of the manifold (every method but ``"sgd-renorm"``);
            * ``tol``, ``stop_on_zero``, ``zero_tol``, ``max_steps``: the stopping rule, for every method
              (:func:`~nrdf_manifolds.optim.stopping.still_moving`);
            * ``momentum``: RiemannianSGD's momentum (``method="rsgd"`` only);
            * ``keep_best``: return each pose's iterate with the lowest field value instead of its
              last one (pymanopt's line searches only descend: no change there); ``steps`` and
              ``history`` are unchanged.

    Resolved by :func:`projection_settings` (an option that does not apply to ``method``, or an
    unknown one, raises ``TypeError`` instead of being ignored). The model's parameters are
    frozen meanwhile (no gradient accumulates in them).
    """
    s = projection_settings(method, settings, **overrides)
    frozen = [p for p in model.parameters() if p.requires_grad]
    for p in frozen:
        p.requires_grad_(False)
    try:
        return _project(model, poses, method, s)
    finally:
        for p in frozen:
            p.requires_grad_(True)


#: Options that apply to some methods only.
_ONLY = {
    "step_rule": ("rdfgrad",),
    "per_joint": ("rdfgrad",),
    "rgrad": ("rdfgrad", "rsgd", "radam", "pymanopt-sd", "pymanopt-cg"),
    "momentum": ("rsgd",),
}


def _project(model: torch.nn.Module, poses: torch.Tensor, method: str, s: ProjectionSettings) -> Projection:
    check_poses(poses, getattr(model, "num_joints", None), name="poses", ndim=3)
    field = _field(model)
    K = poses.shape[1]
    start = canonicalize(qnormalize(poses.detach().clone()))
    if start.shape[0] == 0:
        empty = start.new_zeros(0)
        return Projection(start, empty, torch.zeros(0, dtype=torch.long), start.new_zeros(1, 0), method, s)

    if method.startswith("pymanopt"):
        return _pymanopt(field, start, method, s)

    if method == "sgd-renorm":
        x = start.clone().requires_grad_(True)
        opt = torch.optim.SGD([x], lr=s.lr)

        def sgd_step(f_act, f_all, active, idx, moving, x_act):
            opt.zero_grad()
            f_act.sum().backward()
            g = x.grad
            # backward() just succeeded, so x.grad is set: f_act is a function of x, and the
            # model's parameters are frozen, so x is what the graph requires grad of
            assert g is not None
            norm = torch.linalg.vector_norm(g, dim=(-2, -1), keepdim=True)
            x.grad = torch.where((norm > 0) & active[:, None, None], f_all[:, None, None] * g / norm.clamp_min(1e-30), torch.zeros_like(g))
            opt.step()
            with torch.no_grad():
                x[idx] = canonicalize(qnormalize(x[idx]))

        f, steps, history, best = _loop(x, field, sgd_step, s)
        return _result(x, f, steps, history, best, method, s)

    x = geoopt.ManifoldParameter(start, manifold=ProductQuaternionExact(K, rgrad=s.rgrad))
    if method == "rdfgrad":
        # RDFGrad's step (optim.rdfgrad), not the optimizer: building a torch.optim.Optimizer
        # imports torch._dynamo the first time in a process, seconds the first projection would
        # pay. And only on the poses still moving: as the batch empties, the step and its
        # gradient cost the few poses left, not the whole batch.
        manifold = x.manifold
        memory: Dict[str, torch.Tensor] = {}  # the step rule's per-pose state, whole batch
        # A field with its own value and gradient (the library's: model.field.JointField) gives
        # both from one pass without autograd's graph; any other module is back-propagated.
        value_and_grad = getattr(model, "distance_and_grad", None)
        gradient: Dict[str, torch.Tensor] = {}
        f_of = field
        if value_and_grad is not None:

            def f_of(x_act: torch.Tensor) -> torch.Tensor:
                f_act, gradient["g"] = value_and_grad(x_act)
                return f_act

        def rdf_step(f_act, f_all, active, idx, moving, x_act):
            # The driver's forward pass is this step's: its gradient, no second pass.
            grad = gradient.pop("g") if value_and_grad is not None else torch.autograd.grad(f_act.sum(), x_act)[0]
            with torch.no_grad():
                f_rows = f_act.detach()
                check_finite_step(x_act.detach(), grad, f_rows, torch.ones_like(moving), rows=idx)
                rows = {k: v[idx] for k, v in memory.items()}
                x[idx] = moved_poses(manifold, x_act.detach(), grad, f_rows, moving, s, memory=rows)
                for k, v in rows.items():
                    if k not in memory:
                        memory[k] = torch.full((x.shape[0],) + v.shape[1:], float("inf"), dtype=v.dtype)
                    memory[k][idx] = v

        # The driver applies RDFGrad's stopping rule (the one it records the history with).
        f, steps, history, best = _loop(x, f_of, rdf_step, s, compact=True)
        return _result(x, f, steps, history, best, method, s)

    if method == "rsgd":
        opt = geoopt.optim.RiemannianSGD([x], lr=s.lr, momentum=s.momentum)
    else:
        opt = geoopt.optim.RiemannianAdam([x], lr=s.lr)

    def riemannian_step(f_act, f_all, active, idx, moving, x_act):
        opt.zero_grad()
        (f_act * moving.to(f_act)).sum().backward()
        stopped = ~active
        frozen = x.detach()[stopped].clone()
        opt.step()
        with torch.no_grad():
            x[stopped] = frozen  # momentum would otherwise keep moving stopped poses

    f, steps, history, best = _loop(x, field, riemannian_step, s)
    return _result(x, f, steps, history, best, method, s)


def _result(x, f, steps, history, best, method: str, s: ProjectionSettings) -> Projection:
    if s.keep_best:
        return Projection(best[0], best[1], steps, history, method, s)
    return Projection(x.detach(), f, steps, history, method, s)


def _pymanopt(field, start: torch.Tensor, method: str, s: ProjectionSettings) -> Projection:
    import pymanopt
    from pymanopt.optimizers import ConjugateGradient, SteepestDescent
    from pymanopt.optimizers.line_search import AdaptiveLineSearcher, BackTrackingLineSearcher

    from ..pymanopt import ProductQuaternion  # the pymanopt adapter, imported only for this method

    manifold = ProductQuaternion(start.shape[1], rgrad=s.rgrad)

    # Every point pymanopt evaluated (cost calls) and every iterate (gradient calls, one per
    # iterate), so that a run pymanopt cannot finish still returns where it got to.
    seen: List[tuple] = []
    iterates: List[float] = []

    @pymanopt.function.pytorch(manifold)
    def cost(x):
        if x.requires_grad:  # pymanopt's gradient call
            value = field(x[None])[0]
            iterates.append(float(value.detach()))
            return value
        with torch.no_grad():  # its cost call converts the value to numpy
            value = field(x[None])[0]
        seen.append((float(value), x.detach().clone()))
        return value

    problem = pymanopt.Problem(manifold, cost)
    solver_class = SteepestDescent if method == "pymanopt-sd" else ConjugateGradient
    solver = solver_class(
        max_iterations=s.max_steps,
        min_step_size=s.tol,
        min_gradient_norm=1e-8,
        verbosity=0,
        log_verbosity=1,
        line_searcher=_flat_safe(BackTrackingLineSearcher if method == "pymanopt-sd" else AdaptiveLineSearcher)(),
    )
    poses, dists, steps, costs = [], [], [], []
    for pose in start.double().numpy():
        seen.clear()
        iterates.clear()
        try:
            result = solver.run(problem, initial_point=pose)
        except ZeroDivisionError:
            # ConjugateGradient divides by the new point's squared gradient norm before its own
            # stopping test; on a flat zero set (a sharp output Softplus underflows to f = 0 with a
            # zero gradient) that is 0: the pose has reached the zero set at the last point it tried.
            value, point = min(seen, key=lambda item: item[0])
            poses.append(point.double())
            dists.append(value)
            steps.append(len(iterates))  # as pymanopt counts: one iteration per iterate reached
            costs.append(iterates[:])
            continue
        poses.append(torch.from_numpy(np.asarray(result.point)))
        dists.append(float(result.cost))
        steps.append(int(result.iterations))
        logged = result.log.get("iterations", {}).get("cost") if result.log else None
        costs.append([float(v) for v in logged] if logged else [float(result.cost)])
    T = max(len(c) for c in costs)
    history = torch.full((T, len(costs)), float("nan"), dtype=torch.float64)
    for b, c in enumerate(costs):
        history[: len(c), b] = torch.tensor(c, dtype=torch.float64)
    return Projection(torch.stack(poses).to(start.dtype), torch.tensor(dists, dtype=start.dtype), torch.tensor(steps), history, method, s)


def _flat_safe(searcher: type) -> type:
    """``searcher`` (pymanopt's default line search of the solver) that takes no step where the
    directional derivative is not negative.

    pymanopt's line searches divide by it to pick their first trial step; a field whose zero set
    is flat (a sharp output Softplus underflows to exactly 0 with a zero gradient) gives 0 there,
    and the division turns the pose into NaN. A zero step instead ends the run on pymanopt's own
    ``min_step_size`` criterion, at the point reached.
    """

    class FlatSafe(searcher):
        def search(self, objective, manifold, x, d, f0, df0):
            if not df0 < 0:
                return 0.0, x
            return super().search(objective, manifold, x, d, f0, df0)

    FlatSafe.__name__ = f"FlatSafe{searcher.__name__}"
    return FlatSafe
