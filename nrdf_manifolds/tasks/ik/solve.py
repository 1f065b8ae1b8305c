r"""The IK solver: :func:`solve_ik` and :func:`solve_ik_batch` (the method: package docstring).

A solve validates its inputs into an :class:`~.problem.IKProblem`, resolves the prior into its
strategy (:mod:`.strategies`), runs stage 1 (the strategy's starts), aligns each start's root
(:func:`~.alignment.align_root`), then iterates stage 2 on an :class:`~.state.IKState` until
every hypothesis has reached its stop or ``max_steps`` is spent.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, List, Optional, Sequence, Tuple, Union, cast

import numpy as np
import torch
from torch import nn

from ...checks import check_finite
from ...data.skeleton import Skeleton
from ...errors import InputError, PoseError
from ...math.quaternion import canonicalize, qnormalize
from ..metrics import mpjpe
from ..metrics import unit_cm as skeleton_unit_cm
from .alignment import align_root
from .problem import IKProblem, joint_index, skeleton_scale, validate_observations
from .result import IKResult
from .state import IKState
from .strategies import PriorSpec, PriorStrategy, frozen, resolve_prior

__all__ = ["solve_ik", "solve_ik_batch"]


def solve_ik(
    observed: Union[torch.Tensor, np.ndarray],
    visible: Union[torch.Tensor, np.ndarray],
    model: nn.Module,
    skeleton: Optional[Skeleton] = None,
    *,
    strategy: PriorSpec = None,
    hypotheses: int = 8,
    prior_weight: Optional[float] = None,
    max_steps: int = 1000,
    stop_mpjpe_cm: float = 3.0,
    lr: float = 0.02,
    init: str = "reference",
    init_sigma: Optional[float] = 1.0,
    init_data: Optional[torch.Tensor] = None,
    stage1_steps: int = 30,
    root_rotation: Optional[Union[torch.Tensor, np.ndarray, Sequence[float]]] = None,
    unit_cm: Optional[float] = None,
    generator: Optional[torch.Generator] = None,
    progress: bool = False,
) -> IKResult:
    r"""Complete a pose from partial joint observations: ``hypotheses`` diverse solutions.

    Args:
        observed: ``(J, 3)`` positions of every skeleton joint in the skeleton's units (rows of
            invisible joints are ignored and may hold anything, NaN included).
        visible: ``(J,)`` bool mask of the observed joints (at least one); see
            :func:`visibility_mask` for the named settings.
        model: the NRDF whose joints (``model.joint_names``) make the pose; default prior.
        skeleton: the ``J``-joint tree (default ``model.skeleton``); joints outside the model's
            keep the identity rotation, the root's rotation is ``R``.

    Keyword-only (see the package docstring for the method):
        strategy: how the prior enters the solve: ``None`` (default) or ``"nrdf"`` (``model`` with
            RDFGrad, :class:`RDFGradPrior`),
            ``"none"`` (:class:`NoPrior`), another distance field (RDFGrad), an object with
            ``cost(poses (B, K, 4)) -> (B,)`` (:class:`CostPrior`), one with
            ``decode(z (B, D)) -> (B, K, 4)`` and ``latent_dim`` (:class:`LatentPrior`), or a
            strategy object (:class:`~nrdf_manifolds.tasks.ik.strategies.PriorStrategy`).
        hypotheses: ``H``, the number of solutions (default 8).
        prior_weight: overrides the prior's weight (RDFGrad's ``alpha`` per iteration, or
            ``lambda`` of Eq. 16); ``None`` (default): the prior's own.
        max_steps: stage-2 iterations at most (default 1000; measured: 2 of the benchmark's 1920
            NRDF body hypotheses needed 470-790).
        stop_mpjpe_cm: per-hypothesis stop on the visible-joint MPJPE, cm (default 3.0, the
            paper's).
        lr: Adam step of pose and root rotation, radians (default 0.02); the root position's is
            ``lr * s``.
        init: starting poses, a :data:`nrdf_manifolds.tasks.generation.INITS` scheme of
            :func:`~nrdf_manifolds.tasks.generation.initial_poses`: ``"reference"`` (default,
            Alg. 1 around the model's reference rotations), ``"data"`` (around ``init_data``
            poses) or ``"uniform"``.
        init_sigma: the Alg. 1 scale (default 1.0; ignored by ``"uniform"``).
        init_data: ``(M, K, 4)`` poses ``(w, x, y, z)`` that ``init="data"`` perturbs.
        stage1_steps: prior-only steps of stage 1 (default 30).
        root_rotation: ``(4,)`` root rotation ``(w, x, y, z)`` used when fewer than 3 joints are
            visible (default ``None``: identity).
        unit_cm: centimetres per skeleton unit (default
            :func:`nrdf_manifolds.tasks.metrics.unit_cm`: 1 for the body, 10 for the hand).
        generator: a seeded :class:`torch.Generator` for reproducible starts (default: torch's
            global random state).
        progress: show a tqdm bar (default False).

    Returns:
        :class:`IKResult` of ``H`` hypotheses.

    Raises:
        PoseError (a ValueError): ``observed`` not ``(J, 3)``, ``visible`` not a ``(J,)`` bool
            mask with a visible joint, NaN/inf in a visible row, or the skeleton lacks the model's
            joints. ValueError / TypeError: bad options or prior, or an unknown keyword.
    """
    return solve_ik_batch(
        observed,
        visible,
        model,
        skeleton,
        strategy=strategy,
        hypotheses=hypotheses,
        prior_weight=prior_weight,
        max_steps=max_steps,
        stop_mpjpe_cm=stop_mpjpe_cm,
        lr=lr,
        init=init,
        init_sigma=init_sigma,
        init_data=init_data,
        stage1_steps=stage1_steps,
        root_rotation=root_rotation,
        unit_cm=unit_cm,
        generator=generator,
        progress=progress,
    )[0]


def solve_ik_batch(
    observed: Union[torch.Tensor, np.ndarray],
    visible: Union[torch.Tensor, np.ndarray],
    model: nn.Module,
    skeleton: Optional[Skeleton] = None,
    *,
    strategy: PriorSpec = None,
    hypotheses: int = 8,
    prior_weight: Optional[float] = None,
    max_steps: int = 1000,
    stop_mpjpe_cm: float = 3.0,
    lr: float = 0.02,
    init: str = "reference",
    init_sigma: Optional[float] = 1.0,
    init_data: Optional[torch.Tensor] = None,
    stage1_steps: int = 30,
    root_rotation: Optional[Union[torch.Tensor, np.ndarray, Sequence[float]]] = None,
    unit_cm: Optional[float] = None,
    generator: Optional[torch.Generator] = None,
    progress: bool = False,
) -> List[IKResult]:
    """:func:`solve_ik` for ``P`` observations sharing one ``visible`` mask, solved together.

    Args:
        observed: ``(P, J, 3)`` (or one ``(J, 3)``, then ``P = 1``) positions of every skeleton
            joint, skeleton units; invisible rows are ignored.
        visible: ``(J,)`` bool mask, the same for every observation.
        model, skeleton and the keyword-only options: as for :func:`solve_ik` (same defaults).

    The ``P * H`` hypotheses run as one batch, hypothesis ``h`` of observation ``p`` at row
    ``p * H + h``; each stops on its own.

    Returns:
        ``P`` :class:`IKResult`, one per observation, of ``H`` hypotheses each; their
        ``seconds`` is the batch's wall time divided by ``P``.
    """
    problem, strategy = _prepare(
        observed,
        visible,
        model,
        skeleton,
        strategy=strategy,
        hypotheses=hypotheses,
        prior_weight=prior_weight,
        max_steps=max_steps,
        stop_mpjpe_cm=stop_mpjpe_cm,
        lr=lr,
        init=init,
        init_sigma=init_sigma,
        init_data=init_data,
        stage1_steps=stage1_steps,
        root_rotation=root_rotation,
        unit_cm=unit_cm,
        generator=generator,
    )
    with frozen(model, strategy.wrapped()):
        start_time = time.perf_counter()
        solution = _solve(problem, strategy, progress)
    P = problem.B // problem.hypotheses
    seconds = (time.perf_counter() - start_time) / P
    H = problem.hypotheses
    return [solution.result(slice(i * H, (i + 1) * H), problem, strategy, float(stop_mpjpe_cm), seconds) for i in range(P)]


# ---------------------------------------------------------------------------------- set-up
def _prepare(
    observed: Any,
    visible: Any,
    model: nn.Module,
    skeleton: Optional[Skeleton],
    *,
    strategy: PriorSpec,
    hypotheses: int,
    prior_weight: Optional[float],
    max_steps: int,
    stop_mpjpe_cm: float,
    lr: float,
    init: str,
    init_sigma: Optional[float],
    init_data: Optional[torch.Tensor],
    stage1_steps: int,
    root_rotation: Any,
    unit_cm: Optional[float],
    generator: Optional[torch.Generator],
) -> Tuple[IKProblem, PriorStrategy]:
    """Validated inputs as an :class:`IKProblem` and the prior's strategy (checks in a fixed
    order, so that of several bad inputs the same one is always reported)."""
    skeleton = skeleton if skeleton is not None else getattr(model, "skeleton", None)
    if skeleton is None:
        raise InputError("no skeleton: pass skeleton= (the model's checkpoint does not record one)")
    # cast: the model is a prior-protocol module (NRDF, OfficialNRDF); nn.Module types its attributes Tensor | Module
    index = joint_index(skeleton, tuple(cast(Sequence[str], model.joint_names)))
    obs, vis = validate_observations(observed, visible, len(skeleton), skeleton.names)
    check_finite("hypotheses", hypotheses, 1, integer=True)
    check_finite("max_steps", max_steps, 0, integer=True)
    check_finite("stop_mpjpe_cm", stop_mpjpe_cm, 0)
    check_finite("lr", lr, 0, lo_open=True)  # an infinite or NaN step makes every pose NaN
    check_finite("stage1_steps", stage1_steps, 0, integer=True)
    if init_sigma is not None:
        check_finite("init_sigma", init_sigma, 0, lo_open=True)
    unit = check_finite("unit_cm", unit_cm, 0, lo_open=True) if unit_cm is not None else skeleton_unit_cm(skeleton)
    resolved = resolve_prior(strategy, model, prior_weight)
    problem = IKProblem(
        model=model,
        skeleton=skeleton,
        index=index,
        visible=vis,
        target=obs.repeat_interleave(hypotheses, dim=0)[:, vis],  # (B, V, 3)
        hypotheses=hypotheses,
        max_steps=max_steps,
        stop=stop_mpjpe_cm / unit,
        lr=lr,
        init=init,
        init_sigma=init_sigma,
        init_data=init_data,
        stage1_steps=stage1_steps,
        root_rotation=_root_rotation(root_rotation),
        generator=generator,
        scale=skeleton_scale(skeleton),
        unit_cm=unit,
    )
    return problem, resolved


def _root_rotation(root_rotation: Any) -> Optional[torch.Tensor]:
    """``root_rotation`` as a float32 ``(4,)`` tensor (or ``None``); a PoseError if it is none."""
    if root_rotation is None:
        return None
    out = torch.as_tensor(root_rotation, dtype=torch.float32)
    if out.shape != (4,) or not bool(torch.isfinite(out).all()) or float(out.norm()) < 1e-6:
        raise PoseError(f"root_rotation should be one quaternion (4,) (w, x, y, z), got {tuple(out.shape)}")
    return out


# ---------------------------------------------------------------------------------- stages
def _solve(problem: IKProblem, strategy: PriorStrategy, progress: bool) -> _Solution:
    """Stage 1, root alignment, stage 2 and the final poses of all ``B`` hypotheses."""
    start, variable = strategy.initial_poses(problem)
    R0, t0 = align_root(start, problem.skeleton, problem.index, problem.visible, problem.target, problem.root_rotation)
    state = IKState.begin(problem, variable, strategy.variable_lr(problem), R0, t0, strategy.prior_optimiser(variable))
    _stage2(problem, strategy, state, progress)
    return _Solution.of(problem, strategy, state)


def _stage2(problem: IKProblem, strategy: PriorStrategy, state: IKState, progress: bool) -> None:
    """Iterate until every hypothesis has stopped or ``max_steps`` steps are taken; the ones that
    never stopped are recorded at their last state with ``max_steps`` iterations."""
    from tqdm import tqdm

    bar = tqdm(total=problem.max_steps, desc="IK", unit="it", disable=not progress, leave=False)
    try:
        for it in range(problem.max_steps + 1):
            if _iteration(problem, strategy, state, it):
                break
            bar.update(1)
            bar.set_postfix(done=f"{int(state.done.sum())}/{problem.B}")
    finally:
        bar.close()
    rest = ~state.done
    if bool(rest.any()):
        state.record(rest, problem.max_steps, strategy.value_at_stop(state))


def _iteration(problem: IKProblem, strategy: PriorStrategy, state: IKState, it: int) -> bool:
    """Stage-2 iteration ``it``: record the hypotheses that reached the stop, then (unless the
    solve is over: returns True) one step of ``L_data + weight * prior_term`` and the strategy's
    own step. Iteration ``i``'s record is the state after ``i`` steps."""
    state.optimiser.zero_grad()
    state.poses = strategy.poses(problem, state)
    x = problem.positions(state.poses, state.root_position, state.root_rotation[:, 0])[:, problem.visible]
    state.errors = mpjpe(x.detach(), problem.target)  # (B,) over the visible joints
    state.mark_stops(problem.stop, it, strategy.value_at_stop)
    if bool(state.done.all()) or it == problem.max_steps:
        return True
    loss = problem.data_term(x)
    extra = strategy.prior_term(state, state.poses)
    if extra is not None:
        loss = loss + strategy.weight * extra
    loss.sum().backward()
    state.optimiser.step()
    strategy.after_step(state)
    return False


@dataclass
class _Solution:
    """The ``B`` hypotheses' results: records made unit and canonical, with FK and prior values."""

    poses: torch.Tensor  # (B, K, 4)
    root_positions: torch.Tensor  # (B, 3)
    root_rotations: torch.Tensor  # (B, 4)
    positions: torch.Tensor  # (B, J, 3)
    errors: torch.Tensor  # (B,) skeleton units
    reached: torch.Tensor  # (B,)
    steps: torch.Tensor  # (B,)
    prior_values: Optional[torch.Tensor]  # (B,)

    @classmethod
    def of(cls, problem: IKProblem, strategy: PriorStrategy, state: IKState) -> _Solution:
        rec = state.records
        poses = canonicalize(qnormalize(rec.poses))
        R = canonicalize(qnormalize(rec.root_rotations))
        with torch.no_grad():
            positions = problem.positions(poses, rec.root_positions, R)
            values = strategy.final_values(state, poses)
        return cls(poses, rec.root_positions, R, positions, rec.errors, rec.reached, rec.steps, values)

    def result(self, rows: slice, problem: IKProblem, strategy: PriorStrategy, stop_mpjpe_cm: float, seconds: float) -> IKResult:
        """The :class:`IKResult` of the hypotheses ``rows`` (one observation's)."""
        return IKResult(
            poses=self.poses[rows],
            root_positions=self.root_positions[rows],
            root_rotations=self.root_rotations[rows],
            positions=self.positions[rows],
            mpjpe_cm=self.errors[rows] * problem.unit_cm,
            converged=self.reached[rows],
            steps=self.steps[rows],
            prior_values=None if self.prior_values is None else self.prior_values[rows],
            joint_names=tuple(cast(Sequence[str], problem.model.joint_names)),  # cast: as in _prepare
            skeleton=problem.skeleton,
            prior=strategy.name,
            stop_mpjpe_cm=stop_mpjpe_cm,
            seconds=seconds,
            settings=strategy.projection_settings(),
        )
