r"""Inverse kinematics from partial joint observations with a pose prior (paper Sec. 5.3,
supplementary C, Tables 3 and 5).

Given observed 3-D positions ``o_j`` of a subset ``V`` of a skeleton's ``J`` joints, find
``H`` hypotheses of a full pose :math:`\theta = (q_1..q_K)` (the prior's joints, local BVH
rest-frame rotations ``(w, x, y, z)``), a root rotation ``R`` (unit quaternion) and a root
position ``t`` such that forward kinematics meets the visible joints, while the prior keeps the
pose plausible. The objective is the paper's Eq. 16 with the data term of Eq. 17:

.. math::
    \mathcal L = \mathcal L_\mathrm{data} + \lambda\,\mathcal L_\theta, \qquad
    \mathcal L_\mathrm{data} = \frac{1}{|V|\,s} \sum_{j \in V}
    \sqrt{\lVert x_j(\theta, R, t) - o_j\rVert^2 + \epsilon^2},

``x_j`` by :meth:`~nrdf_manifolds.data.Skeleton.forward_kinematics`. Eq. 17 sums the
(unsquared) Euclidean norms; here they are averaged over the visible joints and divided by the
skeleton's size ``s`` (mean rest distance of the joints from the root), so that one prior weight
serves the body (cm) and the hand (about 10 cm per unit) and any number of visible joints;
``epsilon = 1e-3 s`` keeps the norm differentiable at zero.

Two stages, as in the supplementary (C, "IK solver"):

1. **Prior only.** ``H`` varied starting poses (``init``, by
   :func:`~nrdf_manifolds.tasks.generation.initial_poses`: by default Alg. 1 noise of scale
   ``init_sigma = 1`` around the prior's per-joint reference rotations, i.e. the Karcher mean
   of its training data; or around data poses; or uniform joints) are moved by the prior alone:
   an NRDF is projected onto its zero set by :class:`~nrdf_manifolds.optim.RDFGrad` (Eq. 8)
   through :func:`~nrdf_manifolds.project`, giving diverse plausible starts; a cost prior takes
   ``stage1_steps`` optimiser steps on its cost (or a projection, ``CostPrior.stage1_method``);
   a VAE starts from decoded ``z ~ N(0, I)``. The root of each start is then aligned rigidly to
   the visible joints (Kabsch on the visible joints that move rigidly with the root when there
   are 3, else on all visible joints when there are 3, else matched centroids with
   ``root_rotation``).
2. **Joint optimisation** of data term and prior. The pose lives on
   :class:`~nrdf_manifolds.ProductQuaternionExact` and the root rotation on the unit sphere
   (a one-joint ProductQuaternionExact), both stepped along geodesics with the exact Riemannian
   gradient by :class:`geoopt.optim.RiemannianAdam`; the root position is Euclidean (Adam, its
   learning rate scaled by ``s``). Each hypothesis stops once its visible-joint MPJPE is below
   ``stop_mpjpe_cm`` (the paper: 3 cm); its state at that iteration is the result.

How the prior enters stage 2 depends on its kind (:class:`RDFGradPrior`, :class:`CostPrior`,
:class:`LatentPrior`, :class:`NoPrior`):

* NRDF with RDFGrad (default): RDFGrad's step length is tied to the field value,
  :math:`\alpha f g / \lVert g \rVert`, so it cannot step ``L_data + lambda f`` as one objective:
  on the zero set (``f = 0``) it would not move at all, however far the data term is from zero.
  Each iteration is therefore split (forward-backward splitting): one RiemannianAdam step on
  ``L_data`` for pose and root, then one RDFGrad step of the pose on the prior alone with
  ``alpha = lambda``, which removes the fraction ``lambda`` of the predicted distance to the
  plausible set (exactly so for a unit-gradient, L2-labelled field such as the shipped priors).
* A cost ``c(theta)`` (a GMM's negative log-likelihood, or a distance field used as Pose-NDF
  does): one RiemannianAdam step on ``L_data + lambda c`` per iteration; with
  ``euclidean=True`` the quaternions are plain tensors stepped by Euclidean Adam and
  renormalised after every step (Pose-NDF's optimisation).
* A VAE (VPoser-style): the pose is ``decode(z)`` and the prior term is
  :math:`\lambda \lVert z\rVert^2`; ``z`` starts from :math:`\mathcal N(0, I)` (the paper's
  VPoser-Random) and is stepped by Adam.

Positions are in the skeleton's units; MPJPE values and the stop threshold are in cm, converted
with ``unit_cm`` (default :func:`nrdf_manifolds.tasks.metrics.unit_cm`: 1 for the body, 10 for the
hand).

API: :func:`solve_ik` (one observation), :func:`solve_ik_batch` (several observations with one
visibility mask, solved as one batch), :func:`visibility_mask` (the named settings of
:data:`SETTINGS`), :class:`IKResult`; measured against the baselines in ``benchmarks/ik.py``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import geoopt
import numpy as np
import torch
from torch import nn

from ..checks import check_finite
from ..data.skeleton import Skeleton
from ..errors import PoseError
from ..manifolds._common import DEFAULT_RGRAD
from ..manifolds.product_quaternion import ProductQuaternionExact
from ..math.quaternion import canonicalize, from_matrix, identity, qnormalize, qrotate
from .metrics import mpjpe, unit_cm as skeleton_unit_cm
from ..optim.rdfgrad import RDFGrad
from ..optim.settings import ProjectionSettings, resolve_settings
from ..optim.projection import project
from .generation import initial_poses

__all__ = [
    "SETTINGS",
    "SETTING_DESCRIPTIONS",
    "CostPrior",
    "IKResult",
    "LatentPrior",
    "NoPrior",
    "RDFGradPrior",
    "kabsch",
    "solve_ik",
    "solve_ik_batch",
    "visibility_mask",
]

#: Named observation settings per skeleton kind (paper Tables 3 and 5; the hand's is ours).
SETTINGS: Dict[str, Tuple[str, ...]] = {
    "body": ("all", "occluded-arm", "end-effectors", "occluded-legs"),
    "hand": ("all", "fingertips"),
}
#: One line per setting, for help texts.
SETTING_DESCRIPTIONS: Dict[str, str] = {
    "all": "every joint visible",
    "occluded-arm": "the left arm (Shoulder_L to Hand_L) hidden",
    "end-effectors": "only the wrists and ankles (Hand_L, Hand_R, Foot_L, Foot_R) visible",
    "occluded-legs": "both legs (UpperLeg to Toes) hidden",
    "fingertips": "only the five fingertips visible",
}


def visibility_mask(skeleton: Skeleton, setting: str) -> np.ndarray:
    """``(J,)`` bool mask of the joints visible in a named setting of :data:`SETTINGS`.

    Body (Bandai names, :attr:`Skeleton.groups`): ``"occluded-arm"`` hides the ``left_arm`` group,
    ``"end-effectors"`` shows only ``end_effectors`` (wrists and ankles, as in the paper),
    ``"occluded-legs"`` hides ``left_leg`` and ``right_leg``. Hand: ``"fingertips"`` shows only
    the ``fingertips`` group. ``"all"``: every joint.

    Raises:
        ValueError: unknown setting for this skeleton's kind, or its joints are missing.
    """
    kind = skeleton.kind
    known = SETTINGS.get(kind, ("all",))
    if setting not in known:
        raise ValueError(f"unknown IK setting {setting!r} for a {kind} skeleton; expected one of {known}")
    J = len(skeleton)
    if setting == "all":
        return np.ones(J, dtype=bool)
    groups = skeleton.groups
    needed = {
        "occluded-arm": ("left_arm",),
        "end-effectors": ("end_effectors",),
        "occluded-legs": ("left_leg", "right_leg"),
        "fingertips": ("fingertips",),
    }[setting]
    names = [n for g in needed for n in groups.get(g, ())]
    if not names:
        raise ValueError(f"setting {setting!r} needs the joint groups {needed}, which this skeleton lacks")
    idx = skeleton.indices(names)
    if setting in ("occluded-arm", "occluded-legs"):
        mask = np.ones(J, dtype=bool)
        mask[idx] = False
    else:
        mask = np.zeros(J, dtype=bool)
        mask[idx] = True
    return mask


# ---------------------------------------------------------------------------------- priors
def _frozen_modules(*objects: Any) -> List[torch.nn.Parameter]:
    """Parameters of the given modules that currently require a gradient (to freeze and restore)."""
    out: List[torch.nn.Parameter] = []
    for obj in objects:
        if isinstance(obj, nn.Module):
            out += [p for p in obj.parameters() if p.requires_grad]
    return out


class NoPrior:
    """No prior term: stage 2 minimises the data term alone from the (unprojected) starts."""

    name = "none"
    weight = 0.0


@dataclass
class RDFGradPrior:
    """A distance field (an :class:`~nrdf_manifolds.NRDF`) projected by RDFGrad.

    Stage 1: ``project(field, starts)`` with the library's projection settings (``step`` and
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
        step: RDFGrad's step rule, ``"rdfgrad"`` (Eq. 8, moves ``weight * f``) or ``"polyak"``;
            ``None``: :func:`~nrdf_manifolds.optim.settings.default_settings`'s.
        rgrad: gradient variant of the pose's manifold; ``None``: the default settings'.
    """

    field: nn.Module
    weight: float = 1.0
    step: Optional[str] = None
    rgrad: Optional[str] = None
    name: str = "nrdf"

    @property
    def settings(self) -> ProjectionSettings:
        """The projection settings this prior runs with (defaults filled in)."""
        return resolve_settings(None, step=self.step, rgrad=self.rgrad)


@dataclass
class CostPrior:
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
        fn = getattr(self.cost, "cost", None)
        out = fn(poses) if callable(fn) else self.cost(poses)
        return out.reshape(poses.shape[0])


@dataclass
class LatentPrior:
    """A VAE prior optimised through its latent code (VPoser): ``poses = vae.decode(z)``,
    ``L_theta = |z|^2``, ``z ~ N(0, init_scale^2 I)`` at the start (VPoser-Random).

    Attributes:
        vae: an object with ``decode(z (B, D)) -> (B, K, 4)`` and ``latent_dim``.
        weight: ``lambda`` of Eq. 16 on ``|z|^2`` (0.003: the largest of 0.001, 0.003, 0.01
            with which 99% of the body-val hypotheses reach the 3 cm stop, benchmarks/ik.py).
        lr: Adam learning rate of ``z``.
    """

    vae: Any
    weight: float = 0.003
    lr: float = 0.05
    init_scale: float = 1.0
    name: str = "vae"


PriorSpec = Union[None, str, NoPrior, RDFGradPrior, CostPrior, LatentPrior, Any]


def _resolve_prior(prior: PriorSpec, model: nn.Module, weight: Optional[float]):
    """The prior object for ``solve_ik``'s ``prior`` argument (see its docstring)."""
    if prior is None or (isinstance(prior, str) and prior == "nrdf"):
        out: Any = RDFGradPrior(model)
    elif isinstance(prior, str):
        if prior != "none":
            raise ValueError(f"unknown prior {prior!r}; use None/'nrdf', 'none', or a prior object")
        out = NoPrior()
    elif isinstance(prior, (NoPrior, RDFGradPrior, CostPrior, LatentPrior)):
        out = prior
    elif callable(getattr(prior, "decode", None)) and hasattr(prior, "latent_dim"):
        out = LatentPrior(prior, name=type(prior).__name__.lower())
    elif callable(getattr(prior, "cost", None)):
        out = CostPrior(prior, name=type(prior).__name__.lower())
    elif isinstance(prior, nn.Module):  # a distance field
        out = RDFGradPrior(prior)
    else:
        raise TypeError(
            f"prior should be None, 'nrdf', 'none', an NRDF, an object with cost(poses) or with "
            f"decode(z) and latent_dim, or a prior spec; got {type(prior).__name__}"
        )
    if weight is not None:
        check_finite("prior_weight", weight, 0)
        out = NoPrior() if isinstance(out, NoPrior) else replace(out, weight=float(weight))
    inner = getattr(out, "field", None) or getattr(out, "cost", None) or getattr(out, "vae", None)
    names = getattr(inner, "joint_names", None)
    if names is not None and tuple(names) != tuple(model.joint_names):
        raise PoseError(
            f"the prior models the joints {list(names)[:4]}... ({len(names)}), the model "
            f"{list(model.joint_names)[:4]}... ({len(model.joint_names)}): they must be the same, in order"
        )
    return out


# ---------------------------------------------------------------------------------- result
@dataclass
class IKResult:
    """Hypotheses of :func:`solve_ik` for one observation.

    Attributes:
        poses: ``(H, K, 4)`` local rotations of the model's joints (BVH rest-frame convention,
            ``w >= 0``), in ``joint_names`` order.
        root_positions: ``(H, 3)`` root position ``t`` (skeleton units).
        root_rotations: ``(H, 4)`` root rotation ``R`` (``w >= 0``), applied about the root.
        positions: ``(H, J, 3)`` forward kinematics of every skeleton joint (skeleton units).
        mpjpe_cm: ``(H,)`` mean error over the visible joints, cm.
        converged: ``(H,)`` whether ``mpjpe_cm < stop_mpjpe_cm`` was reached.
        iterations: ``(H,)`` stage-2 iterations until the stop (``max_iters`` if not reached).
        prior_values: ``(H,)`` the prior's value at the result (NRDF distance, cost, or
            ``|z|^2``); ``None`` without a prior.
        joint_names: the ``K`` pose joints; skeleton: the ``J``-joint tree; prior: its name.
        seconds: wall time of the solve (for a batch: the batch's time divided by its size).
        settings: the projection settings of an RDFGrad prior (``None`` for other priors).
    """

    poses: torch.Tensor
    root_positions: torch.Tensor
    root_rotations: torch.Tensor
    positions: torch.Tensor
    mpjpe_cm: torch.Tensor
    converged: torch.Tensor
    iterations: torch.Tensor
    prior_values: Optional[torch.Tensor]
    joint_names: Tuple[str, ...]
    skeleton: Skeleton
    prior: str
    stop_mpjpe_cm: float
    seconds: float
    settings: Optional[ProjectionSettings] = None

    def full_quaternions(self) -> torch.Tensor:
        """``(H, J, 4)`` local rotations of every skeleton joint (identity for the joints not in
        :attr:`joint_names`), for :meth:`Skeleton.forward_kinematics` with the root fields."""
        return _full(self.poses, self.skeleton, _joint_index(self.skeleton, self.joint_names))


# ---------------------------------------------------------------------------------- helpers
def _joint_index(skeleton: Skeleton, names: Sequence[str]) -> List[int]:
    missing = [n for n in names if n not in skeleton.names]
    if missing:
        raise PoseError(f"the skeleton lacks the prior's joints {missing[:5]}{'...' if len(missing) > 5 else ''}")
    return skeleton.indices(names)


def _full(poses: torch.Tensor, skeleton: Skeleton, index: List[int]) -> torch.Tensor:
    full = identity(*poses.shape[:-2], len(skeleton), dtype=poses.dtype, device=poses.device)
    full[..., index, :] = poses  # a fresh tensor: autograd records the copy into it
    return full


def _skeleton_scale(skeleton: Skeleton) -> float:
    """Mean distance of the joints from the root in the rest pose (skeleton units)."""
    with torch.no_grad():
        rest = skeleton.forward_kinematics(identity(len(skeleton), dtype=torch.float64))
    root = skeleton.roots[0]
    return float(torch.linalg.vector_norm(rest - rest[root], dim=-1).mean())


def kabsch(points: torch.Tensor, targets: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    r"""Rigid alignment: ``R (B, 3, 3)``, ``t (B, 3)`` minimising
    :math:`\sum_v \lVert R p_v + t - o_v\rVert^2` (proper rotations, ``det R = +1``).

    Args:
        points: ``(B, V, 3)`` points ``p``; targets: ``(V, 3)`` or ``(B, V, 3)`` points ``o``.
    """
    cp = points.mean(-2, keepdim=True)
    cq = targets.mean(-2, keepdim=True)
    cov = (points - cp).transpose(-1, -2) @ (targets - cq).expand_as(points)  # sum_v p_v o_v^T
    U, _, Vh = torch.linalg.svd(cov)
    d = torch.sign(torch.linalg.det(Vh.transpose(-1, -2) @ U.transpose(-1, -2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    D = torch.diag_embed(torch.stack((torch.ones_like(d), torch.ones_like(d), d), -1))
    R = Vh.transpose(-1, -2) @ D @ U.transpose(-1, -2)
    t = cq.squeeze(-2) - (R @ cp.transpose(-1, -2)).squeeze(-1)
    return R, t


def _validate(observed: Any, visible: Any, J: int, names: Sequence[str]) -> Tuple[torch.Tensor, torch.Tensor]:
    """``observed (P, J, 3)`` float32 (invisible rows zeroed) and ``visible (J,)`` bool."""
    if isinstance(visible, torch.Tensor):
        vis_dtype_ok = visible.dtype == torch.bool
        vis = visible.detach().cpu().numpy() if vis_dtype_ok else None
    else:
        arr = np.asarray(visible)
        vis_dtype_ok = arr.dtype == np.bool_
        vis = arr if vis_dtype_ok else None
    if not vis_dtype_ok:
        got = visible.dtype if hasattr(visible, "dtype") else type(visible).__name__
        raise PoseError(f"visible should be a boolean mask of shape ({J},), got dtype {got}")
    if vis.shape != (J,):
        raise PoseError(f"visible should have shape ({J},) (one flag per skeleton joint), got {vis.shape}")
    if not vis.any():
        raise PoseError("visible marks no joint as visible; at least one joint must be observed")
    obs = observed.detach().cpu().double() if isinstance(observed, torch.Tensor) else torch.as_tensor(np.asarray(observed, dtype=np.float64))
    single = obs.dim() == 2
    if single:
        obs = obs[None]
    if obs.dim() != 3 or obs.shape[1:] != (J, 3):
        raise PoseError(
            f"observed should have shape ({J}, 3) (a position for every skeleton joint; rows of "
            f"invisible joints are ignored), got {tuple(observed.shape) if hasattr(observed, 'shape') else type(observed).__name__}"
        )
    vis_t = torch.from_numpy(vis.copy())
    bad = ~torch.isfinite(obs[:, vis_t]).all(-1).all(0)
    if bool(bad.any()):
        which = [names[j] for j, b in zip(np.flatnonzero(vis), bad.tolist()) if b]
        raise PoseError(f"observed has NaN or infinite positions for visible joints {which}")
    obs = torch.where(vis_t[None, :, None], obs, torch.zeros_like(obs))
    return obs.float(), vis_t


def _minimise_cost(spec: "CostPrior", start: torch.Tensor, steps: int, lr: float) -> torch.Tensor:
    """Stage 1 for a cost prior: ``steps`` steps of the stage-2 pose optimiser on the cost alone."""
    K = start.shape[-2]
    if spec.euclidean:
        x = start.clone().requires_grad_(True)
    else:
        x = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(K))
    opt = geoopt.optim.RiemannianAdam([x], lr=lr)
    for _ in range(steps):
        opt.zero_grad()
        spec.value(x).sum().backward()
        opt.step()
        if spec.euclidean:
            with torch.no_grad():
                x.copy_(qnormalize(x))
    return x.detach()


def _align_root(poses: torch.Tensor, skeleton: Skeleton, index: List[int], vis: torch.Tensor, target: torch.Tensor,
                root_rotation: Optional[torch.Tensor]) -> Tuple[torch.Tensor, torch.Tensor]:
    """Root rotation ``(B, 4)`` and position ``(B, 3)`` placing ``poses`` on the visible targets.

    Kabsch on the visible joints that move rigidly with the root (the root and its children,
    whose positions do not depend on the pose) when at least 3 of them are visible: the root's
    frame is then exact whatever the start pose, and a start with, say, a bent spine cannot turn
    the pelvis around (measured: with all visible joints instead, about 3% of the occluded-arm
    hypotheses ended in such a flipped-pelvis local minimum). Otherwise Kabsch on all visible
    joints (at least 3), otherwise ``root_rotation`` (default identity) and matched centroids.
    """
    B = poses.shape[0]
    with torch.no_grad():
        rest = skeleton.forward_kinematics(_full(poses, skeleton, index), torch.zeros(B, 3))[:, vis]  # root at 0
        root = skeleton.roots[0]
        rigid = torch.zeros(len(skeleton), dtype=torch.bool)
        rigid[[root, *skeleton.children(root)]] = True
        rigid = rigid[vis]
        use = rigid if int(rigid.sum()) >= 3 else torch.ones_like(rigid)
        if int(use.sum()) >= 3:
            Rm, t = kabsch(rest[:, use].double(), target[:, use].double())
            return from_matrix(Rm).float(), t.float()
        if root_rotation is None:
            R = identity(B)
        else:
            R = qnormalize(root_rotation).expand(B, 4).clone()
        return R, target.mean(1) - qrotate(R[:, None], rest).mean(1)


# ---------------------------------------------------------------------------------- solver
def solve_ik(
    observed: Union[torch.Tensor, np.ndarray],
    visible: Union[torch.Tensor, np.ndarray],
    model: nn.Module,
    skeleton: Optional[Skeleton] = None,
    **options: Any,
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

    Keyword options (see the module docstring for the method):
        prior: ``None`` or ``"nrdf"`` (``model`` with RDFGrad), ``"none"``, another distance
            field (RDFGrad), an object with ``cost(poses) -> (B,)`` (:class:`CostPrior`), one
            with ``decode(z)`` and ``latent_dim`` (:class:`LatentPrior`), or a prior spec object.
        hypotheses: ``H`` (8). prior_weight: override the prior's weight (RDFGrad's ``alpha``
            per iteration, or ``lambda``).
        max_iters: stage-2 iterations at most (1000; measured: 2 of the benchmark's 1920 NRDF body
            hypotheses needed 470-790). stop_mpjpe_cm: per-hypothesis stop on the
            visible-joint MPJPE (3.0, the paper's). lr: Adam step of pose and root rotation,
            radians (0.02); the root position's is ``lr * s``.
        init: starting poses, a :data:`nrdf_manifolds.tasks.generation.INITS` scheme of
            :func:`~nrdf_manifolds.tasks.generation.initial_poses`: ``"reference"`` (default,
            Alg. 1 around the model's reference rotations), ``"data"`` (around ``init_data``
            poses) or ``"uniform"``; init_sigma: the Alg. 1 scale (1.0, ignored by uniform).
        stage1_steps: prior-only steps (30). root_rotation: ``(4,)`` root rotation used when
            fewer than 3 joints are visible (default identity). unit_cm: centimetres per
            skeleton unit (default :func:`nrdf_manifolds.tasks.metrics.unit_cm`). generator: a seeded
            :class:`torch.Generator` for reproducible starts. progress: a tqdm bar.

    Returns:
        :class:`IKResult`.

    Raises:
        PoseError (a ValueError): ``observed`` not ``(J, 3)``, ``visible`` not a ``(J,)`` bool
            mask with a visible joint, NaN/inf in a visible row, or the skeleton lacks the model's
            joints. ValueError / TypeError: bad options or prior.
    """
    return solve_ik_batch(observed, visible, model, skeleton, **options)[0]


def solve_ik_batch(
    observed: Union[torch.Tensor, np.ndarray],
    visible: Union[torch.Tensor, np.ndarray],
    model: nn.Module,
    skeleton: Optional[Skeleton] = None,
    *,
    prior: PriorSpec = None,
    hypotheses: int = 8,
    prior_weight: Optional[float] = None,
    max_iters: int = 1000,
    stop_mpjpe_cm: float = 3.0,
    lr: float = 0.02,
    init: str = "reference",
    init_sigma: float = 1.0,
    init_data: Optional[torch.Tensor] = None,
    stage1_steps: int = 30,
    root_rotation: Optional[torch.Tensor] = None,
    unit_cm: Optional[float] = None,
    generator: Optional[torch.Generator] = None,
    progress: bool = False,
) -> List[IKResult]:
    """:func:`solve_ik` for ``P`` observations ``(P, J, 3)`` (or one ``(J, 3)``) sharing one
    ``visible`` mask, solved together in one batch of ``P * H`` hypotheses (each stopping on its
    own); returns one :class:`IKResult` per observation. Options as for :func:`solve_ik`."""
    skeleton = skeleton if skeleton is not None else getattr(model, "skeleton", None)
    if skeleton is None:
        raise ValueError("no skeleton: pass skeleton= (the model's checkpoint does not record one)")
    names = tuple(model.joint_names)
    index = _joint_index(skeleton, names)
    J, K = len(skeleton), len(names)
    obs, vis = _validate(observed, visible, J, skeleton.names)
    check_finite("hypotheses", hypotheses, 1, integer=True)
    check_finite("max_iters", max_iters, 0, integer=True)
    check_finite("stop_mpjpe_cm", stop_mpjpe_cm, 0)
    check_finite("lr", lr, 0, lo_open=True)  # an infinite or NaN step makes every pose NaN
    check_finite("stage1_steps", stage1_steps, 0, integer=True)
    if init_sigma is not None:
        check_finite("init_sigma", init_sigma, 0, lo_open=True)
    unit = check_finite("unit_cm", unit_cm, 0, lo_open=True) if unit_cm is not None else skeleton_unit_cm(skeleton)
    spec = _resolve_prior(prior, model, prior_weight)
    if root_rotation is not None:
        root_rotation = torch.as_tensor(root_rotation, dtype=torch.float32)
        if root_rotation.shape != (4,) or not bool(torch.isfinite(root_rotation).all()) or float(root_rotation.norm()) < 1e-6:
            raise PoseError(f"root_rotation should be one quaternion (4,) (w, x, y, z), got {tuple(root_rotation.shape)}")
    frozen = _frozen_modules(model, getattr(spec, "field", None), getattr(spec, "cost", None), getattr(spec, "vae", None))
    for p in frozen:
        p.requires_grad_(False)
    start_time = time.perf_counter()
    try:
        out = _solve(obs, vis, model, skeleton, index, spec, hypotheses, max_iters, stop_mpjpe_cm / unit, lr, init,
                     init_sigma, init_data, stage1_steps, root_rotation, generator, progress)
    finally:
        for p in frozen:
            p.requires_grad_(True)
    seconds = (time.perf_counter() - start_time) / obs.shape[0]
    poses, t, R, pos, err, done, iters, pvals = out
    H = hypotheses
    results = []
    for i in range(obs.shape[0]):
        s = slice(i * H, (i + 1) * H)
        results.append(
            IKResult(
                poses=poses[s], root_positions=t[s], root_rotations=R[s], positions=pos[s],
                mpjpe_cm=err[s] * unit, converged=done[s], iterations=iters[s],
                prior_values=None if pvals is None else pvals[s], joint_names=names, skeleton=skeleton,
                prior=spec.name, stop_mpjpe_cm=float(stop_mpjpe_cm), seconds=seconds,
                settings=spec.settings if isinstance(spec, RDFGradPrior) else None,
            )
        )
    return results


def _solve(obs, vis, model, skeleton, index, spec, H, max_iters, stop, lr, init, init_sigma, init_data,
           stage1_steps, root_rotation, generator, progress):
    from tqdm import tqdm

    P, K = obs.shape[0], len(index)
    B = P * H
    scale = _skeleton_scale(skeleton)
    eps = 1e-3 * scale
    target = obs.repeat_interleave(H, dim=0)[:, vis]  # (B, V, 3)

    # ---- stage 1: prior-only starts
    z: Optional[torch.Tensor] = None
    if isinstance(spec, LatentPrior):
        z = (torch.randn(B, int(spec.vae.latent_dim), generator=generator) * spec.init_scale).requires_grad_(True)
        with torch.no_grad():
            start = spec.vae.decode(z).reshape(B, K, 4).float()
    else:
        start = initial_poses(model, B, init=init, data=init_data, sigma=init_sigma if init != "uniform" else None, generator=generator)
        if isinstance(spec, RDFGradPrior) and stage1_steps > 0:
            start = project(spec.field, start, method="rdfgrad", settings=spec.settings, max_steps=stage1_steps).poses.float()
        elif isinstance(spec, CostPrior) and spec.stage1_method is not None and stage1_steps > 0:
            start = project(spec.cost, start, method=spec.stage1_method, max_steps=stage1_steps).poses.float()
        elif isinstance(spec, CostPrior) and stage1_steps > 0:
            start = _minimise_cost(spec, start, stage1_steps, lr)
        start = canonicalize(qnormalize(start))

    # ---- root from a rigid alignment of the visible joints
    R0, t0 = _align_root(start, skeleton, index, vis, target, root_rotation)

    # ---- parameters and optimisers
    if z is not None:
        groups = [{"params": [z], "lr": spec.lr}]
    elif isinstance(spec, CostPrior) and spec.euclidean:
        theta = start.clone().requires_grad_(True)
        groups = [{"params": [theta], "lr": lr}]
    else:
        rgrad = spec.settings.rgrad if isinstance(spec, RDFGradPrior) else DEFAULT_RGRAD
        theta = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(K, rgrad=rgrad))
        groups = [{"params": [theta], "lr": lr}]
    root_r = geoopt.ManifoldParameter(R0[:, None].clone(), manifold=ProductQuaternionExact(1))
    root_t = t0.clone().requires_grad_(True)
    groups += [{"params": [root_r], "lr": lr}, {"params": [root_t], "lr": lr * scale}]

    def current_poses() -> torch.Tensor:
        if z is not None:
            return spec.vae.decode(z).reshape(B, K, 4).float()
        return theta

    def prior_term(poses: torch.Tensor) -> Optional[torch.Tensor]:
        if isinstance(spec, CostPrior):
            return spec.value(poses).float()
        if isinstance(spec, LatentPrior):
            return (z * z).sum(-1)
        return None

    opt = geoopt.optim.RiemannianAdam(groups)
    rdf = RDFGrad([theta], lr=spec.weight, step=spec.settings.step, tol=0.0) if isinstance(spec, RDFGradPrior) and spec.weight > 0 else None

    # ---- stage 2
    best = {
        "poses": torch.empty(B, K, 4), "t": torch.empty(B, 3), "R": torch.empty(B, 4),
        "err": torch.empty(B), "iters": torch.full((B,), max_iters, dtype=torch.long),
        "z2": torch.empty(B),
    }
    done = torch.zeros(B, dtype=torch.bool)

    def record(mask: torch.Tensor, poses, err, it: int) -> None:
        best["poses"][mask] = poses.detach()[mask]
        best["t"][mask] = root_t.detach()[mask]
        best["R"][mask] = root_r.detach()[mask, 0]
        best["err"][mask] = err.detach()[mask]
        best["iters"][mask] = it
        if z is not None:
            best["z2"][mask] = (z.detach() ** 2).sum(-1)[mask]

    bar = tqdm(total=max_iters, desc="IK", unit="it", disable=not progress, leave=False)
    try:
        for it in range(max_iters + 1):
            opt.zero_grad()
            poses = current_poses()
            x = skeleton.forward_kinematics(_full(poses, skeleton, index), root_t, root_r[:, 0])[:, vis]
            err = mpjpe(x.detach(), target)  # (B,) over the visible joints
            dist = torch.linalg.vector_norm(x - target, dim=-1)  # (B, V), for the smoothed Eq. 17
            newly = (err < stop) & ~done
            if bool(newly.any()):
                record(newly, poses, err, it)
                done |= newly
            if bool(done.all()) or it == max_iters:
                break
            loss = torch.sqrt(dist * dist + eps * eps).mean(-1) / scale
            extra = prior_term(poses)
            if extra is not None:
                loss = loss + spec.weight * extra
            loss.sum().backward()
            opt.step()
            if isinstance(spec, CostPrior) and spec.euclidean:
                with torch.no_grad():
                    theta.copy_(qnormalize(theta))
            if rdf is not None:
                def closure():
                    rdf.zero_grad()
                    f = spec.field(theta)
                    f.sum().backward()
                    return f

                rdf.step(closure)
            bar.update(1)
            bar.set_postfix(done=f"{int(done.sum())}/{B}")
    finally:
        bar.close()
    rest_mask = ~done
    if bool(rest_mask.any()):
        record(rest_mask, poses, err, max_iters)

    final = canonicalize(qnormalize(best["poses"]))
    R_final = canonicalize(qnormalize(best["R"]))
    with torch.no_grad():
        positions = skeleton.forward_kinematics(_full(final, skeleton, index), best["t"], R_final)
        if isinstance(spec, RDFGradPrior):
            pvals = spec.field(final).float()
        elif isinstance(spec, CostPrior):
            pvals = spec.value(final).float()
        elif isinstance(spec, LatentPrior):
            pvals = best["z2"]
        else:
            pvals = None
    return final, best["t"], R_final, positions, best["err"], done, best["iters"], pvals
