r"""Priors that predict the direction towards the data instead of a distance (paper Table 1).

The NRDF paper's supplementary ("Distance v/s gradient prediction") compares the distance field,
whose direction comes from back-propagation, with two networks that output the direction itself,
both with GFPose's architecture (:class:`~nrdf_manifolds.baselines.nets.ResidualMLP`):

* **Gradient prediction w/o time** (:class:`GradientPredictionPrior`): trained on the same Alg. 1
  noisy poses :math:`x` as NRDF, with the unit direction to the nearest training pose :math:`y`
  as target, :math:`u^\star(x) = \mathrm{Log}_x(y) / \lVert\mathrm{Log}_x(y)\rVert`, by mean
  squared error :math:`\lVert v_\phi(x) - u^\star(x)\rVert^2` ("the gradient direction with
  normalized length between the noisy pose and its nearest neighbour").
* **FM-Grad** (:class:`FlowMatchingPrior`, Riemannian flow matching, Chen & Lipman 2023, as the
  paper adapts it): :math:`\theta_0` Haar-uniform per joint, :math:`\theta_1` a training pose,
  :math:`t \sim U(0, 1)`, :math:`\theta_t = \mathrm{Exp}_{\theta_0}(t\,\mathrm{Log}_{\theta_0}
  \theta_1)` (supplementary Eq. 36), and a time-conditioned network :math:`v_\phi(\theta_t, t)`
  trained to align with :math:`\mathrm{Log}_{\theta_t}(\theta_1)` by maximising the cosine
  similarity (supplementary Eq. 40):

  .. math:: \mathcal L = -\,\mathbb E\; \frac{\langle v_\phi(\theta_t, t),\, \mathrm{Log}_{\theta_t}\theta_1\rangle}
            {\lVert v_\phi\rVert\,\lVert \mathrm{Log}_{\theta_t}\theta_1\rVert} .

  Eq. 40 as printed puts the *squared* norms in the denominator and takes the absolute value of
  the ratio; that expression is not a cosine (it grows without bound as
  :math:`\lVert v_\phi\rVert \to 0` and rewards the opposite direction as much as the right
  one), so the text's "maximize the cosine similarity" is what is implemented; the printed form
  is available as ``loss="eq40"`` for the record.

Poses enter the network as the re-centred (:math:`q'_j = \bar r_j \otimes q_j`), ``w >= 0``
quaternions flattened to ``4K``; its ``4K`` outputs are projected onto the tangent space of each
joint, so :math:`v_\phi(x)` is a tangent vector at :math:`x`; the norm is the product metric's
(Frobenius over the joints).

Projection (:meth:`denoise`), "Eq. (3) using :math:`v_\phi` as the gradient" with the paper's
settings: :math:`x_{k+1} = \mathrm{Exp}_{x_k}(\tau\, v_\phi / \lVert v_\phi\rVert)`,
:math:`\tau = 0.01`; FM-Grad's clock starts at :math:`t = T'/T = 200/1000` and advances
:math:`1/T` per step, so it ends at :math:`t = 1` after 800 steps, which is also the step cap
of gradient prediction; a pose stops when the predicted norm changes by less than ``tol``
(1e-5) between two steps, :math:`\lvert\lVert v_{k+1}\rVert - \lVert v_k\rVert\rvert < 10^{-5}`.
Deviation: the direction is normalised before the step. The cosine loss leaves the network's
output norm untrained (any positive multiple scores the same), so the raw output is no step
length; with the unit direction every step moves exactly :math:`\tau` rad.

Generation (:meth:`sample`): the same projection from Haar-uniform poses, FM-Grad's clock
starting at :math:`t = 0` (its base distribution).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple, Type, TypeVar

import torch
from tqdm import tqdm

from ..errors import InputError
from ..labels.sampling import sample as draw_samples
from ..math.quaternion import canonicalize, qnormalize, random_quaternion
from ..math.sphere import project_tangent, sphere_exp, sphere_log
from .base import Denoised, PosePrior, training_poses
from .fitting import fit_loop, seeded_init
from .nets import ResidualMLP

__all__ = [
    "DirectionSettings",
    "FlowMatchingPrior",
    "GradientPredictionPrior",
    "fit_flow_matching",
    "fit_gradient_prediction",
    "flow_matching_target",
]

LOSSES = ("mse", "cosine", "eq40")


@dataclass(frozen=True)
class DirectionSettings:
    """Network, training and projection settings of both direction priors.

    Network: GFPose's residual MLP at ``hidden`` width (GFPose and the paper: 1024, embedding
    512, dropout 0.25; 512 / 256 / 0 here to train on two CPU cores in minutes: dropout only slows
    a regression that sees fresh samples every epoch). ``embed`` is used by FM-Grad only.

    Training: ``samples`` Alg. 1 noisy poses (sigma pi/4, half-normal) labelled with their nearest
    training pose (gradient prediction) or ``samples`` fresh flow-matching interpolants per epoch
    (FM-Grad); Adam with cosine decay from ``lr`` to ``min_lr``, gradient clip ``grad_clip``.
    ``loss``: ``None`` takes each prior's own (``"mse"`` to the unit direction for gradient
    prediction, ``"cosine"`` for FM-Grad); ``"eq40"`` is FM-Grad's loss as printed (module
    docstring).

    Projection: step ``tau`` rad, ``time_steps`` ``T``, start ``t0 = T'/T``, stop when the
    predicted norm changes by less than ``tol``, at most ``max_steps`` (default ``(1 - t0) T``).
    """

    hidden: int = 512
    blocks: int = 2
    embed: int = 256
    dropout: float = 0.0
    samples: int = 100_000
    sigma: float = math.pi / 4
    epochs: int = 8
    batch_size: int = 256
    lr: float = 1e-3
    min_lr: float = 1e-5
    grad_clip: float = 1.0
    loss: Optional[str] = None
    candidates: int = 1000
    tau: float = 0.01
    time_steps: int = 1000
    t0: float = 0.2
    tol: float = 1e-5
    max_steps: Optional[int] = None
    seed: int = 0
    device: str = "cpu"

    def __post_init__(self) -> None:
        for name in ("hidden", "epochs", "batch_size", "samples", "time_steps", "candidates"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"{name} must be a positive int, got {value!r}")
        if self.hidden % 32:
            raise InputError(f"hidden must be a multiple of 32 (GroupNorm groups), got {self.hidden}")
        if self.blocks < 0 or self.embed < 1:
            raise InputError(f"blocks must be >= 0 and embed >= 1, got {self.blocks}, {self.embed}")
        for name in ("sigma", "lr", "tau", "tol", "grad_clip"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be positive, got {getattr(self, name)}")
        if not 0 <= self.dropout < 1 or not 0 <= self.t0 < 1 or not 0 <= self.min_lr <= self.lr:
            raise InputError(f"need dropout in [0, 1), t0 in [0, 1), 0 <= min_lr <= lr; got {self.dropout}, {self.t0}, {self.min_lr}")
        if self.loss is not None and self.loss not in LOSSES:
            raise InputError(f"unknown loss {self.loss!r}; expected one of {LOSSES} or None")
        if self.max_steps is not None and (isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) or self.max_steps < 1):
            raise InputError(f"max_steps must be a positive int or None, got {self.max_steps!r}")

    @classmethod
    def paper(cls) -> "DirectionSettings":
        """The paper's network (GFPose's: hidden 1024, embedding 512, dropout 0.25); the
        projection settings are the paper's in the defaults already."""
        return cls(hidden=1024, embed=512, dropout=0.25)

    @property
    def step_cap(self) -> int:
        """``max_steps``, or ``(1 - t0) T`` when unset (800)."""
        return self.max_steps if self.max_steps is not None else max(1, round((1 - self.t0) * self.time_steps))


def _pose_norm(u: torch.Tensor) -> torch.Tensor:
    """``(...)`` product-metric norm of tangent vectors ``(..., K, 4)``."""
    return torch.linalg.vector_norm(u.flatten(-2), dim=-1)


def flow_matching_target(theta_t: torch.Tensor, theta_1: torch.Tensor) -> torch.Tensor:
    r"""FM-Grad's regression target :math:`\mathrm{Log}_{\theta_t}(\theta_1)`, ``(..., K, 4)``
    tangent at ``theta_t`` (per joint the shortest arc, so the product's minimising geodesic)."""
    return sphere_log(theta_t, theta_1)


def _cosine(v: torch.Tensor, target: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """``(B,)`` cosine between tangent vectors ``(B, K, 4)`` under the product metric."""
    return (v * target).flatten(1).sum(-1) / (_pose_norm(v).clamp_min(eps) * _pose_norm(target).clamp_min(eps))


def _direction_loss(kind: str, v: torch.Tensor, target: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """``(B,)`` per-pose loss between predicted ``v`` and ``target`` tangent vectors ``(B, K, 4)``."""
    if kind == "mse":
        unit = target / _pose_norm(target).clamp_min(eps)[:, None, None]
        return ((v - unit) ** 2).flatten(1).sum(-1)
    if kind == "cosine":
        return -_cosine(v, target, eps)
    inner = (v * target).flatten(1).sum(-1)
    nv, nt = _pose_norm(v).clamp_min(eps), _pose_norm(target).clamp_min(eps)
    return -(inner / (nv**2 * nt**2)).abs()  # "eq40", as printed


class _DirectionPrior(PosePrior):
    """Shared body of the two direction priors: the network on re-centred poses, the projection."""

    HAS_COST = False
    DENOISES = True
    OPTIMISED_AS = None  # no cost to minimise: denoise() and sample() only
    TIMED: bool = False
    DEFAULT_LOSS: str = ""

    def __init__(
        self, joint_names: Sequence[str], *, settings: Optional[DirectionSettings] = None, reference: Optional[torch.Tensor] = None
    ) -> None:
        super().__init__(joint_names, reference)
        self.settings = settings or DirectionSettings()
        s = self.settings
        D = 4 * self.num_joints
        self.net = ResidualMLP(D, D, hidden=s.hidden, blocks=s.blocks, embed=s.embed if self.TIMED else 0, dropout=s.dropout)

    def _settings(self) -> Dict[str, Any]:
        return asdict(self.settings)

    @classmethod
    def _from_settings(cls, joint_names: Sequence[str], settings: Mapping[str, Any]) -> "_DirectionPrior":
        return cls(joint_names, settings=DirectionSettings(**dict(settings)))

    @property
    def loss_kind(self) -> str:
        return self.settings.loss or self.DEFAULT_LOSS

    def field(self, centred: torch.Tensor, t: Optional[torch.Tensor] = None) -> torch.Tensor:
        r"""The predicted tangent vector :math:`v_\phi` ``(B, K, 4)`` at re-centred poses
        ``centred (B, K, 4)`` (and times ``t (B,)`` for FM-Grad), in the network's dtype."""
        dtype = next(self.parameters()).dtype
        x = centred.to(dtype)
        out = self.net(x.flatten(1), t.to(dtype) if (self.TIMED and t is not None) else None)
        return project_tangent(x, out.unflatten(-1, (self.num_joints, 4)))

    def forward(self, poses: torch.Tensor, t: Optional[torch.Tensor] = None) -> torch.Tensor:
        """``(B, K, 4)`` predicted direction at BVH-convention ``poses``, in the re-centred frame."""
        self.check_poses(poses)
        return self.field(self.recenter(poses), self._times(poses.shape[0], t, poses))

    def _times(self, n: int, t: Optional[torch.Tensor], like: torch.Tensor) -> Optional[torch.Tensor]:
        if not self.TIMED:
            return None
        if t is None:
            return torch.full((n,), self.settings.t0, dtype=like.dtype, device=like.device)
        return torch.as_tensor(t, dtype=like.dtype, device=like.device).expand(n)

    def _project(self, centred: torch.Tensor, t_start: float, max_steps: int) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Run the projection on re-centred poses; returns ``(poses, steps, history)``."""
        s = self.settings
        y = canonicalize(centred.detach().to(next(self.parameters()).dtype))
        B = y.shape[0]
        steps = torch.zeros(B, dtype=torch.int64)
        active = torch.ones(B, dtype=torch.bool)
        prev = torch.full((B,), float("nan"), dtype=y.dtype)
        history = []
        with torch.no_grad():
            for k in range(max_steps):
                idx = active.nonzero().flatten()
                if idx.numel() == 0:
                    break
                t = torch.full((idx.numel(),), min(t_start + k / s.time_steps, 1.0), dtype=y.dtype) if self.TIMED else None
                v = self.field(y[idx], t)
                norm = _pose_norm(v)
                row = torch.full((B,), float("nan"), dtype=y.dtype)
                row[idx] = norm
                history.append(row)
                stop = (norm - prev[idx]).abs() < s.tol  # NaN on the first step: never stops there
                prev[idx] = norm
                move = idx[~stop]
                active[idx[stop]] = False
                if move.numel():
                    vm = v[~stop]
                    unit = vm / _pose_norm(vm).clamp_min(1e-12)[:, None, None]
                    y[move] = canonicalize(qnormalize(sphere_exp(y[move], s.tau * unit)))
                    steps[move] += 1
        hist = torch.stack(history) if history else torch.empty(0, B, dtype=y.dtype)
        return y, steps, hist

    def denoise(self, poses: torch.Tensor, *, generator: Optional[torch.Generator] = None, max_steps: Optional[int] = None) -> Denoised:
        """Project noisy BVH-convention poses ``(B, K, 4)`` (module docstring); deterministic
        (``generator`` is unused). ``max_steps`` overrides the settings' cap."""
        self.check_poses(poses)
        if poses.dim() != 3:
            raise InputError(f"poses should be (B, {self.num_joints}, 4), got {tuple(poses.shape)}")
        cap = self.settings.step_cap if max_steps is None else int(max_steps)
        y, steps, hist = self._project(self.recenter(poses), self.settings.t0, cap)
        return Denoised(self.uncenter(y).to(poses.dtype), steps, hist, type(self).__name__, cap)

    def sample(self, n: int, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """``(n, K, 4)``: the projection of Haar-uniform poses (FM-Grad's clock from ``t = 0``)."""
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise InputError(f"n should be a non-negative int, got {n!r}")
        start = canonicalize(random_quaternion(n, self.num_joints, generator=generator))
        cap = self.settings.step_cap if not self.TIMED else self.settings.time_steps
        y, _, _ = self._project(start, 0.0, cap)
        return self.uncenter(y).to(torch.float32)


class GradientPredictionPrior(_DirectionPrior):
    """ "Gradient prediction w/o time" (module docstring): ``forward(poses) -> (B, K, 4)``."""

    FORMAT = "nrdf_manifolds.GradientPredictionPrior"
    DEFAULT_LOSS = "mse"


class FlowMatchingPrior(_DirectionPrior):
    """FM-Grad, Riemannian flow matching (module docstring): ``forward(poses, t) -> (B, K, 4)``."""

    FORMAT = "nrdf_manifolds.FlowMatchingPrior"
    TIMED = True
    DEFAULT_LOSS = "cosine"


_PriorT = TypeVar("_PriorT", bound="_DirectionPrior")


def _build(kind: Type[_PriorT], poses: Any, settings: DirectionSettings, joint_names, reference) -> Tuple[_PriorT, torch.Tensor]:
    local, names, ref = training_poses(poses, joint_names, reference)
    prior = seeded_init(settings.seed, lambda: kind(names, settings=settings, reference=ref))
    with torch.no_grad():
        data = prior.recenter(local)  # (N, K, 4) re-centred, w >= 0
    return prior, data


def _finish(prior: _PriorT, history, started: float, extra: Dict[str, Any]) -> _PriorT:
    prior.to("cpu").eval()
    prior.provenance = {
        "fit": {
            "settings": asdict(prior.settings),
            "seconds": round(time.perf_counter() - started, 1),
            "final": {k: round(v, 6) for k, v in history[-1].items()},
            **extra,
        },
    }
    return prior


def _nearest_training_poses(data: torch.Tensor, queries: torch.Tensor, candidates: int, progress: bool) -> torch.Tensor:
    """``(Q,)`` index of the nearest pose of ``data (N, K, 4)`` to each query under the L2 pose
    distance (FAISS candidates re-ranked exactly: :class:`~nrdf_manifolds.labels.knn.PoseIndex`)."""
    from ..labels.knn import PoseIndex  # FAISS: loaded only when a prior is fitted

    index = PoseIndex(data, norm="l2")
    out = torch.empty(queries.shape[0], dtype=torch.int64)
    chunk = 4096
    for s in tqdm(range(0, queries.shape[0], chunk), desc="nearest training poses", unit="chunk", disable=not progress, leave=False):
        out[s : s + chunk] = index.query(queries[s : s + chunk], k=1, candidates=candidates)[1][:, 0].long()
    return out


def fit_gradient_prediction(
    poses: Any,
    settings: Optional[DirectionSettings] = None,
    *,
    joint_names: Optional[Sequence[str]] = None,
    reference: Optional[torch.Tensor] = None,
    progress: bool = True,
) -> GradientPredictionPrior:
    """Train a :class:`GradientPredictionPrior` (module docstring) on training poses (a
    :class:`~nrdf_manifolds.data.PoseSet` or ``(N, K, 4)`` BVH-convention rotations, see
    :func:`~nrdf_manifolds.baselines.base.training_poses`): ``settings.samples`` Alg. 1 noisy
    poses around them, each labelled with its nearest training pose, then ``settings.epochs``
    epochs. Deterministic for a seed on a given machine and thread count."""
    settings = settings or DirectionSettings()
    started = time.perf_counter()
    prior, data = _build(GradientPredictionPrior, poses, settings, joint_names, reference)
    gen = torch.Generator().manual_seed(settings.seed)
    noisy = canonicalize(draw_samples(data, settings.samples, method="alg1", sigma=settings.sigma, generator=gen).poses)
    target = sphere_log(noisy, data[_nearest_training_poses(data, noisy, settings.candidates, progress)])
    keep = _pose_norm(target) > 1e-6  # a sample on a data pose has no direction
    noisy, target = noisy[keep], target[keep]
    dev = torch.device(settings.device)
    prior.to(dev)
    noisy, target = noisy.to(dev), target.to(dev)
    kind = prior.loss_kind

    def batch_loss(rows: torch.Tensor, g: torch.Generator) -> Dict[str, torch.Tensor]:
        rows = rows.to(dev)
        v = prior.field(noisy[rows])
        loss = _direction_loss(kind, v, target[rows]).mean()
        with torch.no_grad():
            cos = _cosine(v, target[rows]).mean()
        return {"loss": loss, "cosine": cos}

    history = fit_loop(
        prior,
        prior.parameters(),
        batch_loss,
        noisy.shape[0],
        epochs=settings.epochs,
        batch_size=settings.batch_size,
        lr=settings.lr,
        min_lr=settings.min_lr,
        seed=settings.seed + 1,
        desc="training gradient prediction",
        progress=progress,
        grad_clip=settings.grad_clip,
    )
    return _finish(prior, history, started, {"poses": int(data.shape[0]), "samples": int(noisy.shape[0])})


def fit_flow_matching(
    poses: Any,
    settings: Optional[DirectionSettings] = None,
    *,
    joint_names: Optional[Sequence[str]] = None,
    reference: Optional[torch.Tensor] = None,
    progress: bool = True,
) -> FlowMatchingPrior:
    """Train a :class:`FlowMatchingPrior` (FM-Grad, module docstring): every batch draws fresh
    :math:`(\\theta_0, t)` for its training poses (simulation-free), ``settings.samples`` rows per
    epoch. Deterministic for a seed on a given machine and thread count."""
    settings = settings or DirectionSettings()
    started = time.perf_counter()
    prior, data = _build(FlowMatchingPrior, poses, settings, joint_names, reference)
    dev = torch.device(settings.device)
    prior.to(dev)
    kind = prior.loss_kind
    N = data.shape[0]

    def batch_loss(rows: torch.Tensor, g: torch.Generator) -> Dict[str, torch.Tensor]:
        theta1 = data[rows % N]
        drawn = draw_samples(theta1, theta1.shape[0], method="flow-matching", generator=g, sources=torch.arange(theta1.shape[0]))
        theta_t = canonicalize(drawn.poses)
        target = flow_matching_target(theta_t, theta1).to(dev)
        assert drawn.t is not None  # method="flow-matching" always returns the times
        v = prior.field(theta_t.to(dev), drawn.t.to(dev))
        loss = _direction_loss(kind, v, target).mean()
        with torch.no_grad():
            cos = _cosine(v, target).mean()
        return {"loss": loss, "cosine": cos}

    history = fit_loop(
        prior,
        prior.parameters(),
        batch_loss,
        settings.samples,
        epochs=settings.epochs,
        batch_size=settings.batch_size,
        lr=settings.lr,
        min_lr=settings.min_lr,
        seed=settings.seed + 1,
        desc="training FM-Grad",
        progress=progress,
        grad_clip=settings.grad_clip,
    )
    return _finish(prior, history, started, {"poses": int(N), "samples_per_epoch": settings.samples})
