r"""How each kind of prior enters the two IK stages: one strategy class per kind.

A prior spec is also its strategy: :class:`PriorStrategy` defines the hooks the solver calls and
their no-prior behaviour (:class:`NoPrior`); :class:`RDFGradPrior`, :class:`CostPrior` and
:class:`LatentPrior` override what differs. Per solve the solver calls, in order:

1. :meth:`~PriorStrategy.initial_poses` (stage 1): the ``(B, K, 4)`` starts and the leaf
   tensor stage 2 optimises, stepped at :meth:`~PriorStrategy.variable_lr`, with
   :meth:`~PriorStrategy.prior_optimiser` next to the shared RiemannianAdam;
2. per stage-2 iteration: :meth:`~PriorStrategy.poses` (the current poses),
   :meth:`~PriorStrategy.prior_term` (added to the data term with :attr:`weight`), and after
   the optimiser's step :meth:`~PriorStrategy.after_step`; :meth:`~PriorStrategy.value_at_stop`
   when a hypothesis stops;
3. :meth:`~PriorStrategy.final_values`: the prior's value at the results.

Strategies keep nothing between calls: what changes during a solve lives in the
:class:`~nrdf_manifolds.tasks.ik.state.IKState` they are handed, so one spec serves any number
of solves.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any, Iterator, List, Optional, Protocol, Sequence, Tuple, Union, cast

import geoopt
import torch
from torch import nn

from ...checks import check_finite
from ...errors import InputError, InputTypeError, PoseError
from ...manifolds._common import DEFAULT_RGRAD
from ...manifolds.product_quaternion import ProductQuaternionExact
from ...math.quaternion import canonicalize, qnormalize
from ...optim.projection import project
from ...optim.rdfgrad import RDFGrad
from ...optim.settings import ProjectionSettings, resolve_settings
from .problem import IKProblem
from .state import IKState

__all__ = ["CostPrior", "LatentPrior", "NoPrior", "PriorSpec", "PriorStrategy", "RDFGradPrior", "frozen", "prior_role", "resolve_prior"]


class StepProblem(Protocol):
    """What the stage-2 hooks read of a solve: an :class:`IKProblem`'s ``B`` poses of ``K``
    joints and ``lr``, or a motion fit's (:func:`~nrdf_manifolds.tasks.fit.solve.fit_motion`)."""

    @property
    def B(self) -> int: ...

    @property
    def K(self) -> int: ...

    @property
    def lr(self) -> float: ...


class StepState(Protocol):
    """What the stage-2 hooks read and step of a solve's state: an :class:`IKState`'s variable
    and prior optimiser, or a motion fit's."""

    @property
    def variable(self) -> torch.Tensor: ...

    @property
    def prior_optimiser(self) -> Optional[torch.optim.Optimizer]: ...


class PriorStrategy:
    """Base of the IK prior strategies; its hooks are the no-prior case (module docstring).

    Attributes:
        name: the prior's name in :attr:`IKResult.prior`.
        weight: the prior term's weight (``lambda`` of Eq. 16, or RDFGrad's ``alpha``).
    """

    name: str = "none"
    weight: float = 0.0

    def wrapped(self) -> Any:
        """The prior object the strategy runs (field, cost or VAE), or ``None``: its parameters
        are frozen during a solve and its ``joint_names``, if any, must be the model's."""
        return None

    def with_weight(self, weight: float) -> PriorStrategy:
        """A copy with :attr:`weight` replaced (``solve_ik``'s ``prior_weight``); by
        :func:`dataclasses.replace`, so a strategy that is not a dataclass overrides it."""
        # cast: the strategies that keep this default are dataclasses; replace() raises TypeError on any other
        return replace(cast(Any, self), weight=float(weight))

    def projection_settings(self) -> Optional[ProjectionSettings]:
        """The projection settings reported in :attr:`IKResult.settings` (``None``: none)."""
        return None

    # ---- stage 1
    def initial_poses(self, problem: IKProblem) -> Tuple[torch.Tensor, torch.Tensor]:
        """Stage 1: the ``(B, K, 4)`` starts (unit, ``w >= 0``) and the leaf tensor stage 2
        optimises. Default: :meth:`IKProblem.starting_poses` moved by :meth:`stage1`."""
        start = canonicalize(qnormalize(self.stage1(problem, problem.starting_poses())))
        return start, self.pose_variable(start, problem)

    def stage1(self, problem: IKProblem, starts: torch.Tensor) -> torch.Tensor:
        """``(B, K, 4)`` starts moved by the prior alone (``problem.stage1_steps`` steps).
        Default: unmoved."""
        return starts

    def pose_variable(self, start: torch.Tensor, problem: IKProblem) -> torch.Tensor:
        """The stage-2 pose: a copy of ``start`` on :class:`ProductQuaternionExact` with the
        library's default Riemannian gradient."""
        return geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(problem.K, rgrad=DEFAULT_RGRAD))

    def variable_lr(self, problem: StepProblem) -> float:
        """Learning rate of the variable (default: the solve's ``lr``)."""
        return problem.lr

    def prior_optimiser(self, variable: torch.Tensor) -> Optional[torch.optim.Optimizer]:
        """An optimiser stepped on the prior alone after each data step (default: none)."""
        return None

    # ---- stage 2
    def poses(self, problem: StepProblem, state: StepState) -> torch.Tensor:
        """The current ``(B, K, 4)`` poses (default: the variable itself)."""
        return state.variable

    def prior_term(self, state: StepState, poses: torch.Tensor) -> Optional[torch.Tensor]:
        """The unweighted ``(B,)`` prior term added to the data term as ``weight * term``, or
        ``None`` (default) when the prior does not enter the loss."""
        return None

    def after_step(self, state: StepState) -> None:
        """Work after the optimiser's step (renormalisation, a prior-only step). Default: none."""

    def value_at_stop(self, state: IKState) -> Optional[torch.Tensor]:
        """``(B,)`` prior values to keep when hypotheses stop, where they cannot be recomputed
        from the final pose; default ``None``."""
        return None

    def final_values(self, state: IKState, poses: torch.Tensor) -> Optional[torch.Tensor]:
        """``(B,)`` the prior's value at the final ``(B, K, 4)`` poses; ``None`` (default)
        without a prior."""
        return None

    # ---- refining given poses (motion fitting, :func:`~nrdf_manifolds.tasks.fit.solve.fit_motion`)
    def for_refinement(self, scheme: str) -> PriorStrategy:
        """The strategy that refines given poses in the fit's ``scheme`` (``"penalty"``: the prior's
        value as a loss term; otherwise its own update). Default: this one."""
        return self

    def refinement_variable(self, start: torch.Tensor, problem: Any) -> torch.Tensor:
        """The leaf tensor a refinement of the ``(B, K, 4)`` poses ``start`` optimises (default:
        :meth:`pose_variable`)."""
        return self.pose_variable(start, problem)

    def refined_values(self, state: Any, poses: torch.Tensor) -> Optional[torch.Tensor]:
        """``(B,)`` the prior's value at refined poses (default: :meth:`final_values`)."""
        return self.final_values(state, poses)


class NoPrior(PriorStrategy):
    """No prior term: stage 2 minimises the data term alone from the (unprojected) starts."""

    name = "none"
    weight = 0.0

    def with_weight(self, weight: float) -> NoPrior:
        """A fresh :class:`NoPrior`: without a prior there is no weight to set."""
        return NoPrior()


@dataclass
class RDFGradPrior(PriorStrategy):
    """A distance field (an :class:`~nrdf_manifolds.NRDF`) projected by RDFGrad.

    Stage 1: ``project(field, starts)`` with the library's projection settings (``step_rule`` and
    ``rgrad`` override them). Stage 2: after each data step, one RDFGrad step of the pose with
    ``lr = weight`` (module docstring).

    Attributes:
        field: module mapping ``(B, K, 4)`` poses to ``(B,)`` distances.
        weight: RDFGrad's ``alpha`` per stage-2 iteration (fraction of ``f`` removed per step).
            Default 1: each data step is followed by a full projection (Eq. 8 at ``alpha = 1``
            lands on the zero set of a unit-gradient field), i.e. projected Riemannian gradient
            descent onto the plausible set. Measured on body-val (12 poses x 8 hypotheses per
            setting): alpha 0.2 / 0.5 / 1 all reach the 3 cm stop, dNN falls with alpha; alpha 2
            overshoots and diverges. For tight stops use less: with every joint visible and a
            0.5 cm stop, alpha 0.5 converged on 4 of 4 held-out poses in 30-190 iterations,
            alpha 1 on 3 of 4 within 400 (the prior keeps pulling a pose it finds slightly
            implausible away from the data).
        step_rule: RDFGrad's step rule, ``"rdfgrad"`` (Eq. 8, moves ``weight * f``), ``"polyak"`` or
            ``"polyak-secant"`` (stage 1 only; its stage-2 steps are ``"polyak"``);
            ``None``: :func:`~nrdf_manifolds.optim.settings.default_settings`'s.
        rgrad: gradient variant of the pose's manifold; ``None``: the default settings'.
    """

    field: nn.Module
    weight: float = 1.0
    step_rule: Optional[str] = None
    rgrad: Optional[str] = None
    name: str = "nrdf"

    @property
    def settings(self) -> ProjectionSettings:
        """The projection settings this prior runs with (defaults filled in)."""
        return resolve_settings(None, step_rule=self.step_rule, rgrad=self.rgrad)

    def wrapped(self) -> Any:
        return self.field

    def projection_settings(self) -> Optional[ProjectionSettings]:
        return self.settings

    def stage1(self, problem: IKProblem, starts: torch.Tensor) -> torch.Tensor:
        """:func:`~nrdf_manifolds.project` onto the field's zero set by RDFGrad, at most
        ``stage1_steps`` steps."""
        if problem.stage1_steps > 0:
            return project(self.field, starts, method="rdfgrad", settings=self.settings, max_steps=problem.stage1_steps).poses.float()
        return starts

    def pose_variable(self, start: torch.Tensor, problem: IKProblem) -> torch.Tensor:
        """As the default, with this prior's gradient variant (:attr:`settings`)."""
        return geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(problem.K, rgrad=self.settings.rgrad))

    def prior_optimiser(self, variable: torch.Tensor) -> Optional[torch.optim.Optimizer]:
        """:class:`~nrdf_manifolds.optim.RDFGrad` with ``lr = weight`` (none at weight 0); its
        own stop is off (``tol = 0``, no zero-set stop): the data term decides when a hypothesis
        stops, and a pose the data step moves off the zero set is pulled back however near it was."""
        if self.weight > 0:
            # The secant gain reads the field's shape off a path of field steps alone; between
            # stage 2's data steps the path is not that, so those steps are plain Polyak ones.
            rule = "polyak" if self.settings.step_rule == "polyak-secant" else self.settings.step_rule
            return RDFGrad([variable], lr=self.weight, step_rule=rule, tol=0.0, stop_on_zero=False)
        return None

    def after_step(self, state: StepState) -> None:
        """One RDFGrad step of the pose on the field alone (forward-backward splitting: RDFGrad's
        step length is tied to ``f``, so it cannot step ``L_data + weight * f`` as one loss)."""
        rdf = state.prior_optimiser
        if rdf is None:
            return

        def closure() -> torch.Tensor:
            rdf.zero_grad()
            f = self.field(state.variable)
            f.sum().backward()
            return f

        rdf.step(closure)  # type: ignore[arg-type]  # torch types a closure's loss as float; RDFGrad's is the (B,) tensor f

    def final_values(self, state: IKState, poses: torch.Tensor) -> Optional[torch.Tensor]:
        """The field's distances ``f(poses)``."""
        return self.field(poses).float()

    def for_refinement(self, scheme: str) -> PriorStrategy:
        r"""In the ``"penalty"`` scheme the field's value is the loss term :math:`L_\theta`
        (Pose-NDF's use): a :class:`CostPrior` of the field."""
        return CostPrior(self.field, name=self.name) if scheme == "penalty" else self


@dataclass
class CostPrior(PriorStrategy):
    """Any prior with a cost ``cost(poses (B, K, 4)) -> (B,)`` (or a module / callable mapping
    poses to ``(B,)`` values, e.g. a distance field), added to the data term with ``weight``.

    Stage 1: ``stage1_steps`` steps of the stage-2 pose optimiser on the cost alone, or, with
    ``stage1_method``, :func:`~nrdf_manifolds.project` of a distance field by that method (e.g.
    ``"sgd-renorm"``, Pose-NDF's projection); stage 2: Adam on the sum.

    Attributes:
        cost: the prior; its ``cost`` method is used if it has one, else it is called.
        weight: ``lambda`` of Eq. 16 (depends on the cost's scale: tune it; the benchmark's
            GMM negative log-likelihood takes 0.001).
        euclidean: step the quaternions as plain tensors with Euclidean Adam and renormalise
            every joint after each step (Pose-NDF's optimisation), instead of on the manifold.
        stage1_method: ``None`` or a :data:`nrdf_manifolds.optim.projection.METHODS` name.
    """

    cost: Any
    weight: float = 0.1
    euclidean: bool = False
    stage1_method: Optional[str] = None
    name: str = "cost"

    def value(self, poses: torch.Tensor) -> torch.Tensor:
        """``(B,)`` cost of ``(B, K, 4)`` poses."""
        fn = getattr(self.cost, "cost", None)
        out = fn(poses) if callable(fn) else self.cost(poses)
        return out.reshape(poses.shape[0])

    def wrapped(self) -> Any:
        return self.cost

    def stage1(self, problem: IKProblem, starts: torch.Tensor) -> torch.Tensor:
        """``project(cost, starts, method=stage1_method)``, or :meth:`minimise` without a
        method; at most ``stage1_steps`` steps."""
        steps = problem.stage1_steps
        if steps <= 0:
            return starts
        if self.stage1_method is not None:
            return project(self.cost, starts, method=self.stage1_method, max_steps=steps).poses.float()
        return self.minimise(starts, steps, problem.lr)

    def minimise(self, start: torch.Tensor, steps: int, lr: float) -> torch.Tensor:
        """``steps`` steps of the stage-2 pose optimiser (RiemannianAdam, ``lr``) on the cost
        alone from ``(B, K, 4)`` ``start``; returns the detached poses."""
        K = start.shape[-2]
        if self.euclidean:
            x = start.clone().requires_grad_(True)
        else:
            x = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(K))
        opt = geoopt.optim.RiemannianAdam([x], lr=lr)
        for _ in range(steps):
            opt.zero_grad()
            self.value(x).sum().backward()
            opt.step()
            if self.euclidean:
                with torch.no_grad():
                    x.copy_(qnormalize(x))
        return x.detach()

    def pose_variable(self, start: torch.Tensor, problem: IKProblem) -> torch.Tensor:
        """A plain tensor with ``euclidean`` (Adam then steps it as Euclidean), else the default."""
        if self.euclidean:
            return start.clone().requires_grad_(True)
        return super().pose_variable(start, problem)

    def prior_term(self, state: StepState, poses: torch.Tensor) -> Optional[torch.Tensor]:
        """The cost ``c(poses)``."""
        return self.value(poses).float()

    def after_step(self, state: StepState) -> None:
        """With ``euclidean``: back onto unit quaternions, every joint."""
        if self.euclidean:
            with torch.no_grad():
                state.variable.copy_(qnormalize(state.variable))

    def final_values(self, state: IKState, poses: torch.Tensor) -> Optional[torch.Tensor]:
        """The cost ``c(poses)``."""
        return self.value(poses).float()


@dataclass
class LatentPrior(PriorStrategy):
    """A VAE prior optimised through its latent code (VPoser): ``poses = vae.decode(z)``,
    ``L_theta = |z|^2``, ``z ~ N(0, init_scale^2 I)`` at the start (VPoser-Random).

    Attributes:
        vae: an object with ``decode(z (B, D)) -> (B, K, 4)`` and ``latent_dim``.
        weight: ``lambda`` of Eq. 16 on ``|z|^2`` (0.003: the largest of 0.001, 0.003, 0.01
            with which 99% of the body-val hypotheses reach the 3 cm stop, benchmarks/ik.py).
        lr: Adam learning rate of ``z``.
        init_scale: standard deviation of the starting codes.
    """

    vae: Any
    weight: float = 0.003
    lr: float = 0.05
    init_scale: float = 1.0
    name: str = "vae"

    def wrapped(self) -> Any:
        return self.vae

    def initial_poses(self, problem: IKProblem) -> Tuple[torch.Tensor, torch.Tensor]:
        """Codes ``z (B, D) ~ N(0, init_scale^2 I)`` (the variable; ``init`` and stage 1 do
        not apply) and their decoded poses."""
        z = (torch.randn(problem.B, int(self.vae.latent_dim), generator=problem.generator) * self.init_scale).requires_grad_(True)
        with torch.no_grad():
            start = self.vae.decode(z).reshape(problem.B, problem.K, 4).float()
        return start, z

    def variable_lr(self, problem: StepProblem) -> float:
        return self.lr

    def poses(self, problem: StepProblem, state: StepState) -> torch.Tensor:
        """``decode(z)``."""
        return self.vae.decode(state.variable).reshape(problem.B, problem.K, 4).float()

    def prior_term(self, state: StepState, poses: torch.Tensor) -> Optional[torch.Tensor]:
        """``|z|^2``."""
        z = state.variable
        return (z * z).sum(-1)

    def value_at_stop(self, state: IKState) -> Optional[torch.Tensor]:
        """``|z|^2`` (the code is not recoverable from the final pose)."""
        return (state.variable.detach() ** 2).sum(-1)

    def final_values(self, state: IKState, poses: torch.Tensor) -> Optional[torch.Tensor]:
        """``|z|^2`` kept at each hypothesis' stop."""
        return state.records.prior_values

    def for_refinement(self, scheme: str) -> PriorStrategy:
        """Given poses enter through the encoder (:meth:`refinement_variable`); a generator without
        one (GAN-S) cannot start from them, and its cost (the critic) enters as a penalty instead."""
        if callable(getattr(self.vae, "encode", None)):
            return self
        if not callable(getattr(self.vae, "cost", None)):
            raise InputTypeError(f"{type(self.vae).__name__} has neither an encoder nor a cost, so it cannot refine given poses")
        return CostPrior(self.vae, name=self.name)

    def refinement_variable(self, start: torch.Tensor, problem: Any) -> torch.Tensor:
        r"""The code of the given poses, VPoser's :math:`z_{init} = f_{VE}(\hat\theta)` (the encoder's mean)."""
        with torch.no_grad():
            z0 = self.vae.encode(start)[0].float()
        return z0.clone().requires_grad_(True)

    def refined_values(self, state: Any, poses: torch.Tensor) -> Optional[torch.Tensor]:
        """``None``: the code :math:`|z|^2` is not recoverable from the final pose."""
        return None


PriorSpec = Union[None, str, PriorStrategy, Any]


def resolve_prior(prior: PriorSpec, model: nn.Module, weight: Optional[float]) -> PriorStrategy:
    """The strategy for ``solve_ik``'s ``prior`` argument (see its docstring), with ``weight``
    (``prior_weight``) if given.

    Raises:
        ValueError: an unknown name or a bad weight. TypeError: an object of no known kind.
        PoseError: the prior's ``joint_names`` differ from the model's.
    """
    out = _strategy(prior, model)
    if weight is not None:
        check_finite("prior_weight", weight, 0)
        out = out.with_weight(weight)
    names = getattr(out.wrapped(), "joint_names", None)
    if names is not None:
        # cast: the model is a prior-protocol module (NRDF, OfficialNRDF); nn.Module types its attributes Tensor | Module
        own = cast(Sequence[str], model.joint_names)
        if tuple(names) != tuple(own):
            raise PoseError(
                f"the prior models the joints {list(names)[:4]}... ({len(names)}), the model "
                f"{list(own)[:4]}... ({len(own)}): they must be the same, in order"
            )
    return out


def _strategy(prior: PriorSpec, model: nn.Module) -> PriorStrategy:
    """``prior`` as a strategy: a name, a strategy as given, or a prior object by its role."""
    if prior is None or (isinstance(prior, str) and prior == "nrdf"):
        return RDFGradPrior(model)
    if isinstance(prior, str):
        if prior != "none":
            raise InputError(f"unknown prior {prior!r}; use None/'nrdf', 'none', or a prior object")
        return NoPrior()
    if isinstance(prior, PriorStrategy):
        return prior
    if getattr(prior, "HAS_COST", True) is False:  # a direction or score prior: nothing to minimise
        raise InputTypeError(
            f"{type(prior).__name__} predicts a direction or a score, not a cost, so it cannot be an IK prior "
            "(the paper uses only distance fields for optimisation); use its denoise() or sample(), or pass an NRDF"
        )
    role = prior_role(prior)
    if role not in _BY_ROLE:
        raise InputTypeError(
            f"prior should be None, 'nrdf', 'none', an NRDF, an object with cost(poses) or with "
            f"decode(z) and latent_dim, or a prior spec; got {type(prior).__name__}"
        )
    return _BY_ROLE[role](prior)


#: The strategy of each prior role (the prior protocol's ``OPTIMISED_AS``).
_BY_ROLE = {
    "field": lambda prior: RDFGradPrior(prior),
    "cost": lambda prior: CostPrior(prior, name=type(prior).__name__.lower()),
    "latent": lambda prior: LatentPrior(prior, name=type(prior).__name__.lower()),
}


def prior_role(prior: Any) -> Optional[str]:
    """How optimisation moves a pose towards ``prior``: its ``OPTIMISED_AS`` (the prior protocol:
    :class:`~nrdf_manifolds.baselines.PosePrior`, and the library's distance fields). An object
    outside the protocol is taken by what it has: ``decode(z)`` and ``latent_dim`` a latent
    model (``"latent"``), a ``cost(poses)`` a cost (``"cost"``), a module mapping poses to
    distances a field (``"field"``); ``None``: none of these."""
    if hasattr(prior, "OPTIMISED_AS"):
        return prior.OPTIMISED_AS
    if callable(getattr(prior, "decode", None)) and hasattr(prior, "latent_dim"):
        return "latent"
    if callable(getattr(prior, "cost", None)):
        return "cost"
    return "field" if isinstance(prior, nn.Module) else None


def frozen_parameters(*objects: Any) -> List[torch.nn.Parameter]:
    """Parameters of the given modules that currently require a gradient (to freeze and restore)."""
    out: List[torch.nn.Parameter] = []
    for obj in objects:
        if isinstance(obj, nn.Module):
            out += [p for p in obj.parameters() if p.requires_grad]
    return out


@contextmanager
def frozen(*objects: Any) -> Iterator[None]:
    """Freeze the trainable parameters of the given modules for a solve (the gradients a solve
    needs are of the poses only), restoring them afterwards."""
    params = frozen_parameters(*objects)
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)
