r"""The fitting solver: :func:`fit_motion` over all frames of a clip at once (method: package
docstring).

Variables: the ``(T, K, 4)`` pose on :class:`~nrdf_manifolds.ProductQuaternionExact` (or a VAE's
latent code), the ``(T, 4)`` root rotation on the unit sphere and the ``(T, 3)`` root position,
each either solved for or held at a given value. Every iteration takes one
:class:`geoopt.optim.RiemannianAdam` step of

.. math:: \sum_t \Big(\sum_o \mathcal L_o(t) + \lambda\,\mathcal L_\theta(t)\Big)
    + \mu\,\mathcal L_\mathrm{temporal}

(``penalty`` scheme; :math:`\lambda\mathcal L_\theta` left out in the ``hybrid`` scheme, which
instead follows each step by one RDFGrad step of the pose on the field alone with
``alpha = lambda``: the paper's projection onto the zero set, as IK's stage 2 does).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any, List, Optional, Sequence, Tuple, cast

import geoopt
import torch
from torch import nn

from ...checks import check_finite, check_poses
from ...data.skeleton import Skeleton
from ...errors import PoseError, SettingError
from ...manifolds.product_quaternion import ProductQuaternionExact
from ...math.quaternion import canonicalize, identity, qnormalize
from ..ik.alignment import align_root
from ..ik.problem import skeleton_scale
from ..ik.strategies import PriorSpec, PriorStrategy, frozen, resolve_prior
from .result import FitResult
from .terms import Joints3D, Keypoints2D, Rotations, Temporal, observation_array

__all__ = ["FitSettings", "SCHEMES", "DEFAULT_FIT", "fit_motion"]

#: How a prior enters a fit: ``"hybrid"`` (data steps alternating with RDFGrad steps onto the
#: field's zero set; distance fields only) or ``"penalty"`` (``lambda * L_theta`` in the loss).
SCHEMES: Tuple[str, ...] = ("hybrid", "penalty")


@dataclass(frozen=True)
class FitSettings:
    """The solver's options; :data:`DEFAULT_FIT` holds the defaults, defined here once.

    Attributes:
        scheme: a :data:`SCHEMES` name for a distance-field prior (cost and latent priors are
            always penalties); default ``"penalty"`` (measured best), the paper's is ``"hybrid"``.
        prior_weight: ``lambda``: RDFGrad's ``alpha`` per iteration (hybrid) or the penalty's
            weight; ``None``: the prior kind's own default (IK's: 1 for RDFGrad, 0.1 for a
            cost, 0.003 for a VAE's ``|z|^2``).
        temporal_weight: ``mu`` of the temporal term (0: frames independent).
        velocity, acceleration: the temporal term's mix (:class:`~.terms.Temporal`).
        lr: Adam step of pose and root rotation, radians; the root position's is ``lr * s``.
        max_steps: iterations at most.
        tol: stop once the loss has changed by less than ``tol`` (relative) over 10
            iterations.
    """

    scheme: str = "penalty"
    prior_weight: Optional[float] = None
    temporal_weight: float = 1.0
    velocity: float = 0.0
    acceleration: float = 1.0
    lr: float = 0.02
    max_steps: int = 200
    tol: float = 1e-4

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise SettingError(f"scheme must be one of {SCHEMES}, got {self.scheme!r}")
        if self.prior_weight is not None:
            check_finite("prior_weight", self.prior_weight, 0)
        check_finite("temporal_weight", self.temporal_weight, 0)
        check_finite("velocity", self.velocity, 0)
        check_finite("acceleration", self.acceleration, 0)
        check_finite("lr", self.lr, 0, 10, lo_open=True)
        check_finite("max_steps", self.max_steps, 1, integer=True)
        check_finite("tol", self.tol, 0)


#: The measured-best fit settings (every layer reads them here): the ``penalty`` scheme (for NRDF
#: ``0.1 f``, the cost strategy's weight) and a temporal weight of 1, measured on body-val clips by
#: ``benchmarks/fit.py --sweep`` (``benchmarks/results/fit_sweep.json``; keypoints PA-MPJPE 6.72 cm
#: against 6.88 for the paper's hybrid scheme at alpha 1, within the 95% intervals; motion denoising
#: MPJPE 4.74 cm against 5.68 for the best hybrid, at an acceleration error of 1.50 cm/frame² against
#: 13.3 for per-frame projection). The paper's hybrid scheme stays available as ``scheme="hybrid"``.
DEFAULT_FIT = FitSettings()

_PATIENCE = 10


def _resolve_settings(settings: Optional[FitSettings] = None, **overrides: Any) -> FitSettings:
    """``settings`` (default :data:`DEFAULT_FIT`) with the overrides that are not ``None``
    (validated by :class:`FitSettings`)."""
    base = settings if settings is not None else DEFAULT_FIT
    if not isinstance(base, FitSettings):
        raise SettingError(f"settings should be a FitSettings, got {type(base).__name__}")
    given = {k: v for k, v in overrides.items() if v is not None}
    return replace(base, **given) if given else base


@dataclass
class _FitProblem:
    """What the IK prior strategies read of a solve (``B`` poses of ``K`` joints, ``lr``)."""

    B: int
    K: int
    lr: float
    stage1_steps: int = 0


@dataclass
class _FitState:
    """What the IK prior strategies read and step during a solve."""

    variable: torch.Tensor
    prior_optimiser: Optional[torch.optim.Optimizer] = None
    records: Any = None


def _strategy(prior: PriorSpec, model: nn.Module, settings: FitSettings) -> PriorStrategy:
    """The prior's IK strategy in the fit's scheme, with the settings' weight."""
    strategy = resolve_prior(prior, model, None).for_refinement(settings.scheme)
    if settings.prior_weight is not None:
        strategy = strategy.with_weight(settings.prior_weight)
    return strategy


def _quaternions(value: Any, T: int, name: str) -> torch.Tensor:
    q = observation_array(value, (T, 4), name)
    n = torch.linalg.vector_norm(q, dim=-1)
    if bool(((n - 1).abs() > 1e-3).any()):
        raise PoseError(f"{name} should hold unit quaternions (w, x, y, z)")
    return (q / n[:, None]).float()


def _initial_poses(model: nn.Module, T: int, init: Any) -> torch.Tensor:
    K = cast(int, model.num_joints)  # cast: as in fit_motion
    if init is None:
        ref = getattr(model, "reference", None)
        start = ref.detach().float()[None].expand(T, K, 4) if ref is not None else identity(T, K)
        return canonicalize(qnormalize(start.clone()))
    q = check_poses(observation_array(init, (T, K, 4), "init_rotations"), K, name="init_rotations", atol=1e-3)
    return canonicalize(qnormalize(q.float()))


def _frames(terms: Sequence[Any]) -> int:
    if not terms:
        raise PoseError("a fit needs at least one observation term (Keypoints2D, Joints3D or Rotations)")
    counts = {int(t.frames) for t in terms}
    if len(counts) != 1:
        raise PoseError(f"the observation terms cover different numbers of frames: {sorted(counts)}")
    T = counts.pop()
    if T < 1:
        raise PoseError("the observations hold no frame")
    return T


def _initial_root(
    terms: Sequence[Any], skeleton: Skeleton, index: List[int], poses: torch.Tensor, rotation: torch.Tensor, scale: float
) -> torch.Tensor:
    """``(T, 3)`` a starting root position: Kabsch-free centroid matching on 3-D joints, else
    similar triangles on 2-D keypoints (depth = focal x 3-D spread / 2-D spread), else the rest
    offset of the root."""
    T = poses.shape[0]
    with torch.no_grad():
        x = skeleton.forward_kinematics(skeleton.fill_rotations(poses, index), torch.zeros(T, 3), rotation).double()
    for term in terms:
        if isinstance(term, Joints3D):
            w = term.weights[..., None]
            pts = x[:, list(term.index)]
            have = term.weights.sum(-1) > 0
            shift = ((term.target - pts) * w).sum(1) / w.sum(1).clamp_min(1e-12)
            if bool(have.all()):
                return shift.float()
    for term in terms:
        if isinstance(term, Keypoints2D):
            w = term.confidence * term.joint_weights
            pts = x[:, list(term.index)]
            wn = w / w.sum(-1, keepdim=True).clamp_min(1e-12)
            c3 = (pts * wn[..., None]).sum(1)
            c2 = (term.keypoints * wn[..., None]).sum(1)
            s3 = (((pts - c3[:, None]) ** 2).sum(-1) * wn).sum(-1).sqrt()
            s2 = (((term.keypoints - c2[:, None]) ** 2).sum(-1) * wn).sum(-1).sqrt()
            depth = term.camera.focal * s3 / s2.clamp_min(1e-6)
            depth = torch.where(torch.isfinite(depth) & (s2 > 1e-6), depth, torch.full_like(depth, 10.0 * scale))
            centre = term.camera.ray_point(c2, depth)
            return (centre - c3).float()
    root = torch.as_tensor(skeleton.offsets[skeleton.roots[0]], dtype=torch.float32)
    return root.expand(T, 3).clone()


def fit_motion(
    model: nn.Module,
    terms: Sequence[Any],
    skeleton: Optional[Skeleton] = None,
    *,
    strategy: PriorSpec = None,
    settings: Optional[FitSettings] = None,
    init_rotations: Any = None,
    root_rotations: Any = None,
    root_positions: Any = None,
    init_root_rotations: Any = None,
    init_root_positions: Any = None,
    scheme: Optional[str] = None,
    prior_weight: Optional[float] = None,
    temporal_weight: Optional[float] = None,
    velocity: Optional[float] = None,
    acceleration: Optional[float] = None,
    lr: Optional[float] = None,
    max_steps: Optional[int] = None,
    tol: Optional[float] = None,
    progress: bool = False,
) -> FitResult:
    r"""Fit a clip's poses to observations with a prior (Eq. 16), all ``T`` frames at once.

    Args:
        model: the NRDF (or any prior model with ``joint_names``) whose ``K`` joints make the pose.
        terms: observation terms, each over the same ``T`` frames: :class:`~.terms.Keypoints2D`
            (Eq. 18), :class:`~.terms.Joints3D` (Eq. 17), :class:`~.terms.Rotations`.
        skeleton: the ``J``-joint tree (default ``model.skeleton``).

    Keyword-only:
        strategy: how the prior enters, as :func:`~nrdf_manifolds.solve_ik`'s: ``None``/``"nrdf"`` (``model``), ``"none"``,
            a cost prior (GMM, Pose-NDF-style, FM-Dis, GAN-S), a VAE (through its latent,
            initialised by encoding the start), or a strategy.
        settings: :class:`FitSettings` (default :data:`DEFAULT_FIT`).
        scheme, prior_weight, temporal_weight, velocity, acceleration, lr, max_steps, tol: replace
            that field of ``settings`` (``None``: keep it); see :class:`FitSettings`.
        init_rotations: ``(T, K, 4)`` starting poses (a prediction to refine; local, ``(w, x, y,
            z)``); default the model's reference rotations.
        root_rotations, root_positions: ``(T, 4)`` / ``(T, 3)`` known root rotation and position
            (held fixed); ``None``: solved for, from ``init_root_*`` or an estimate (3-D joints:
            Kabsch; 2-D keypoints: similar triangles for the position, identity rotation).
        progress: a tqdm bar over iterations.

    Returns:
        :class:`~.result.FitResult`.

    Raises:
        PoseError: bad observations, starts or roots (shapes, NaN, non-unit quaternions, frame
            counts that differ). SettingError: bad settings. TypeError: a prior that has no cost.
    """
    settings = _resolve_settings(
        settings,
        scheme=scheme,
        prior_weight=prior_weight,
        temporal_weight=temporal_weight,
        velocity=velocity,
        acceleration=acceleration,
        lr=lr,
        max_steps=max_steps,
        tol=tol,
    )
    skeleton = skeleton if skeleton is not None else getattr(model, "skeleton", None)
    if skeleton is None:
        raise PoseError("no skeleton: pass skeleton= (the model's checkpoint does not record one)")
    # cast: the model is a prior-protocol module (NRDF, OfficialNRDF, a PosePrior); nn.Module types its attributes Tensor | Module
    names = tuple(cast(Sequence[str], model.joint_names))
    missing = [n for n in names if n not in skeleton.names]
    if missing:
        raise PoseError(f"the skeleton lacks {len(missing)} of the prior's {len(names)} joints: {missing}")
    index = skeleton.indices(names)
    T = _frames(terms)
    for term in terms:
        if isinstance(term, Rotations) and term.target.shape[1] != len(names):
            raise PoseError(f"observed rotations have {term.target.shape[1]} joints, the prior {len(names)}")
    strategy = _strategy(strategy, model, settings)
    scale = skeleton_scale(skeleton)
    start = _initial_poses(model, T, init_rotations)
    solve_r, solve_t = root_rotations is None, root_positions is None
    R0 = (
        _quaternions(root_rotations if not solve_r else init_root_rotations, T, "root_rotations")
        if (root_rotations is not None or init_root_rotations is not None)
        else None
    )
    t0 = (
        observation_array(root_positions if not solve_t else init_root_positions, (T, 3), "root_positions").float()
        if (root_positions is not None or init_root_positions is not None)
        else None
    )
    joints3d = [t for t in terms if isinstance(t, Joints3D)]
    if R0 is None and joints3d and solve_r:
        vis = torch.zeros(len(skeleton), dtype=torch.bool)
        vis[list(joints3d[0].index)] = True
        order = [list(joints3d[0].index).index(j) for j in range(len(skeleton)) if vis[j]]
        R0, t_align = align_root(start, skeleton, index, vis, joints3d[0].target[:, order].float())
        t0 = t_align if t0 is None else t0
    R0 = identity(T, 1)[:, 0] if R0 is None else R0
    if t0 is None:
        t0 = _initial_root(terms, skeleton, index, start, R0, scale)
    terms = [_with_pixel_scale(t, t0, scale) for t in terms]
    temporal = Temporal(settings.velocity, settings.acceleration, scale)

    problem = _FitProblem(B=T, K=len(names), lr=settings.lr)
    with frozen(model, strategy.wrapped()):
        t_start = time.perf_counter()
        out = _solve(problem, strategy, settings, terms, temporal, skeleton, index, start, R0, t0, solve_r, solve_t, progress)
        seconds = time.perf_counter() - t_start
    poses, R, t, losses = out
    with torch.no_grad():
        positions = skeleton.forward_kinematics(skeleton.fill_rotations(poses, index), t, R)
        # cast: terms is not empty (_frames), so the sum is a tensor, not sum()'s start 0
        data = cast(torch.Tensor, sum(term.value(positions.double(), poses.double()) for term in terms))
        values = _prior_values(strategy, poses)
    return FitResult(
        poses=poses,
        root_rotations=R,
        root_positions=t,
        positions=positions,
        data_values=data.float(),
        prior_values=values,
        joint_names=names,
        skeleton=skeleton,
        prior=strategy.name,
        settings=settings,
        iterations=len(losses),
        losses=tuple(losses),
        seconds=seconds,
    )


def _with_pixel_scale(term: Any, t0: torch.Tensor, scale: float) -> Any:
    """A keypoint term with its pixel scale set from the starting root depth (median over frames)."""
    if not isinstance(term, Keypoints2D):
        return term
    depth = term.camera.to_camera(t0.double())[:, 2].median().clamp_min(1e-3 * scale)
    return replace(term, pixel_scale=float(term.camera.focal * scale / depth))


def _prior_values(strategy: PriorStrategy, poses: torch.Tensor) -> Optional[torch.Tensor]:
    state = _FitState(variable=poses)
    values = strategy.refined_values(state, poses)
    return None if values is None else values.detach().float()


def _solve(
    problem: _FitProblem,
    strategy: PriorStrategy,
    settings: FitSettings,
    terms: Sequence[Any],
    temporal: Temporal,
    skeleton: Skeleton,
    index: List[int],
    start: torch.Tensor,
    R0: torch.Tensor,
    t0: torch.Tensor,
    solve_r: bool,
    solve_t: bool,
    progress: bool,
) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor, List[float]]:
    from tqdm import tqdm

    variable = strategy.refinement_variable(start, problem)
    state = _FitState(variable=variable, prior_optimiser=strategy.prior_optimiser(variable))
    groups: List[dict] = [{"params": [variable], "lr": strategy.variable_lr(problem)}]
    root_r = geoopt.ManifoldParameter(R0[:, None].clone(), manifold=ProductQuaternionExact(1), requires_grad=solve_r)
    root_t = t0.clone().requires_grad_(solve_t)
    if solve_r:
        groups.append({"params": [root_r], "lr": settings.lr})
    if solve_t:
        groups.append({"params": [root_t], "lr": settings.lr * float(temporal.scale)})
    optimiser = geoopt.optim.RiemannianAdam(groups)
    losses: List[float] = []
    bar = tqdm(total=settings.max_steps, desc="fit", unit="it", disable=not progress, leave=False)
    try:
        for _ in range(settings.max_steps):
            optimiser.zero_grad()
            poses = strategy.poses(problem, state)
            x = skeleton.forward_kinematics(skeleton.fill_rotations(poses, index), root_t, root_r[:, 0])
            loss = cast(torch.Tensor, sum(term.value(x, poses).sum() for term in terms))  # cast: as in fit_motion
            if settings.temporal_weight > 0:
                loss = loss + settings.temporal_weight * temporal.value(x)
            extra = strategy.prior_term(state, poses)
            if extra is not None:
                loss = loss + strategy.weight * extra.sum()
            if not bool(torch.isfinite(loss)):
                raise SettingError("the fit's loss became non-finite: lower lr or prior_weight")
            loss.backward()
            optimiser.step()
            strategy.after_step(state)
            losses.append(float(loss.detach()))
            bar.update(1)
            if len(losses) > _PATIENCE and abs(losses[-1 - _PATIENCE] - losses[-1]) <= settings.tol * max(abs(losses[-1]), 1e-12):
                break
    finally:
        bar.close()
    with torch.no_grad():
        poses = canonicalize(qnormalize(strategy.poses(problem, state).detach().float()))
        R = canonicalize(qnormalize(root_r.detach()[:, 0].float()))
    return poses, R, root_t.detach().float(), losses
