r"""GFPose-Q and GFPose-A: score-based (diffusion) pose priors (Ci et al., CVPR 2023; paper Tables 1-2).

GFPose learns the score :math:`\nabla_x \log p_t(x)` of the pose distribution perturbed by a
diffusion SDE and generates or denoises poses by running the reverse-time dynamics (public code
Embracing/GFPose, commit 8ca1ef3cfb8809b7bd208f731774ebc5ab996318, built on the score-SDE code of
Song et al., ICLR 2021). The NRDF paper retrains it unconditionally (the :math:`\emptyset`
condition) in two representations, both available here through ``ScoreSettings.representation``:

* ``"quaternion"`` (**GFPose-Q**): :math:`x \in \mathbb R^{4K}`, the re-centred rotations
  :math:`q'_j = \bar r_j \otimes q_j` of the ``K`` prior joints, canonical (``w >= 0``), each
  ``(w, x, y, z)``, flattened joint-major;
* ``"positions"`` (**GFPose-A**): :math:`x \in \mathbb R^{3J'}`, joint positions of the full
  skeleton by forward kinematics (root at the origin, root rotation and every non-prior joint the
  identity, the prior joints' local rotations applied; skeleton units), flattened joint-major.
  The ``J - J'`` joints whose position does not depend on any prior joint (the root at the
  origin, and for the body and the hand the root's children at their rest offsets) are
  constants: they are left out of ``x`` and restored when positions are produced.

Either vector is then standardised (buffers ``mean``, ``std``, both ``(D,)``): minus the
training data's per-dimension mean, divided by one standard deviation for all dimensions (the
root mean square of the per-dimension ones; ``standardise = "global"``, the default) or by each
dimension's own (``"per-dim"``, floored at 1/100 of the root mean square: some hand joints
rotate about one axis only, and their other components vary by :math:`10^{-7}`).
This puts the data at the scale of the SDE's prior :math:`\mathcal N(0, I)` in place of
GFPose's fixed scale of 30 after normalising coordinates (chosen for its own keypoint
normalisation). A single scale keeps the diffusion's noise isotropic in pose space, as the
noise of a noisy pose is: per dimension, the low-variance dimensions (e.g. the off-axis
components of a hinge-like finger joint) are stretched, a noisy pose lies many standard
deviations out along them, and GFPose's denoising never improved on its input (GFPose-Q,
hand-train, 1600 steps at learning rate 1e-3, Alg. 1 noisy hand-val poses: error 0.646
before, 0.648 or more after for every ``t0`` in 0.02-0.3; 0.495 with one scale), while its
samples were a little closer to the data (mean nearest-neighbour distance of 200 samples
0.209, vs 0.247).

SDE: the sub-VP SDE of score-SDE (:mod:`~nrdf_manifolds.baselines.sde`: its drift, diffusion and
perturbation kernel :math:`x_t \mid x_0 \sim \mathcal N(m(t)\, x_0, \sigma(t)^2 I)`).

Network: GFPose's residual MLP (:class:`~nrdf_manifolds.baselines.nets.ResidualMLP`, positional
time embedding) predicts the noise :math:`\epsilon_\theta(x, t)`; the score is
:math:`s_\theta(x, t) = -\epsilon_\theta(x, t) / \sigma(t)` (score-SDE's parametrisation for
the VP-type SDEs).

Training (:func:`fit_score`): denoising score matching with score-SDE's weighting
:math:`\lambda(t) = \sigma(t)^2`, averaged over dimensions (``reduce_mean``):

.. math::
    \mathcal L = \mathbb E_{t \sim U(\epsilon, 1),\, x_0,\, z \sim \mathcal N(0, I)}\;
    \frac1D \lVert \sigma(t)\, s_\theta(m(t) x_0 + \sigma(t) z,\ t) + z \rVert^2,

whose per-sample target :math:`-z / \sigma(t) = -(x_t - m(t) x_0) / \sigma(t)^2` is the exact
score of the perturbation kernel (:func:`perturb`). Adam, linear warm-up, cosine decay,
gradient clipping, EMA of the weights (:func:`~nrdf_manifolds.baselines.fitting.fit_loop`).

Generation (:meth:`ScorePrior.sample`): the reverse SDE
:math:`dx = [f(x, t) - g(t)^2 s_\theta(x, t)]\,dt + g(t)\, d\bar w` by Euler-Maruyama (GFPose:
a predictor-corrector sampler with this predictor and no corrector) from :math:`x_1 \sim
\mathcal N(0, I)` down to ``sampling_eps`` in ``sample_steps`` equal steps, the last without
noise (score-SDE's last-step denoising); then un-standardised. Quaternions are normalised per
joint and un-centred; positions are turned into rotations by :func:`fit_rotations`.

Denoising (:meth:`ScorePrior.denoise`, GFPose's): the noisy pose's own representation is taken as
:math:`x_{t_0}` at ``t0 = denoise_t`` and the probability-flow ODE
:math:`dx = [f(x, t) - \tfrac12 g(t)^2 s_\theta(x, t)]\,dt` is integrated by Euler from
:math:`t_0` down to ``sampling_eps`` in ``denoise_steps`` equal steps.

GFPose-A's rotations (:meth:`ScorePrior.sample`, :meth:`ScorePrior.denoise`) come from
:func:`~nrdf_manifolds.baselines.rotation_fit.fit_rotations` anchored at the reference: positions carry neither a leaf joint's rotation
nor the twist about a single bone, and even the clean poses' own positions fit back to an L2
geodesic distance of 0.59 (body-val) and 0.27 (hand-val) from the poses; use
:meth:`ScorePrior.sample_positions` / :meth:`ScorePrior.denoise_positions` for position metrics
(the NRDF paper's Table 2 gives no rotation distance for GFPose-A).

GFPose's configuration is :meth:`ScoreSettings.gfpose`. The defaults deviate from it, so that a
prior trains in about three minutes on one CPU thread (measured: body-train, 24k poses, 181 s
GFPose-Q and 171 s GFPose-A; hand-train, 5.8k poses, 157 s and 164 s):

* network hidden 512 and time embedding 256 (GFPose 1024 and 512): a third of the time per
  step; dropout 0 (GFPose 0.25, a regulariser for its long run; not measured here);
* training length 4000 Adam steps of batch 256 (GFPose: batch 1000 and a long run), learning
  rate 2e-3 with 200 warm-up steps and a cosine decay to 1e-5 (GFPose: 2e-4 after 5000 warm-up
  steps, constant): the whole run is shorter than GFPose's warm-up. On hand-train, 2e-3 beat
  1e-3 (nearest-neighbour distance of samples 0.219 vs 0.233, denoising 0.454 vs 0.478), and
  4000 steps beat 3000 (GFPose-Q on both data sets: 0.448 vs 0.475 on body-train);
* EMA decay 0.99 (GFPose 0.9999): the EMA starts at the initial weights, and with 0.9999 it
  would still hold two thirds of them after 4000 steps; 0.99 averages about the last 100
  steps (0.995 measured the same);
* one data-derived scale (or one per dimension) instead of GFPose's fixed scale (above);
* GFPose-A leaves out the coordinates no prior joint moves (above);
* ``sample_steps`` 1000 as GFPose (with 300, samples were a little farther from the data:
  hand-train, mean / median nearest-neighbour distance 0.210 / 0.198 vs 0.203 / 0.165);
* ``denoise_t`` 0.2 (GFPose: ``T`` a command-line argument without default), the best of
  0.1-0.4 on Alg. 1 noisy body-val poses for GFPose-Q (error 0.599 -> 0.492; hand-val 0.646 ->
  0.442, best there 0.430 at 0.25): validation sets, never the test split; ``denoise_steps``
  100 (50 and 200 gave the same error);
* the Euler grids have ``N + 1`` points from the start time to ``sampling_eps`` and the steps
  their spacings (score-SDE evaluates ``N`` points ``linspace(1, eps, N)`` with step ``1/N``,
  the same to first order).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

import torch

from ..data.skeleton import Skeleton
from ..errors import BaselineFileError, InputError, PoseError
from ..math.quaternion import identity, qnormalize
from .base import Denoised, PosePrior, training_poses
from .fitting import fit_loop, seeded_init
from .nets import ResidualMLP
from .rotation_fit import fit_rotations
from .sde import perturb, subvp_marginal, subvp_sde

__all__ = [
    "REPRESENTATIONS",
    "STANDARDISATIONS",
    "ScorePrior",
    "ScoreSettings",
    "fit_gfpose_a",
    "fit_gfpose_q",
    "fit_rotations",
    "fit_score",
    "perturb",
    "subvp_marginal",
    "subvp_sde",
]

#: The two representations: GFPose-Q and GFPose-A.
REPRESENTATIONS = ("quaternion", "positions")
#: How the representation is scaled: by each dimension's std, or by one std for all dimensions.
STANDARDISATIONS = ("per-dim", "global")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


@dataclass(frozen=True)
class ScoreSettings:
    """Hyper-parameters of :class:`ScorePrior` and :func:`fit_score` (module docstring).

    Attributes:
        representation: ``"quaternion"`` (GFPose-Q) or ``"positions"`` (GFPose-A).
        hidden, embed, blocks, dropout: the residual MLP (GFPose: 1024, 512, 2, 0.25).
        standardise: ``"global"`` (one scale for all dimensions) or ``"per-dim"`` (module
            docstring).
        beta_min, beta_max: the sub-VP SDE's :math:`\\beta(t)` (GFPose 0.1, 20).
        eps: smallest training time, ``t ~ U(eps, 1)`` (GFPose 1e-5).
        sampling_eps: where sampling and denoising stop (GFPose 1e-3).
        steps: training length in Adam steps, rounded up to whole epochs (ignored when
            ``epochs`` is given). The same step count takes the same time for any data size.
        epochs: training length in epochs instead; 0 initialises (weights, standardisation)
            without training.
        batch_size, lr, min_lr, warmup, grad_clip, ema_decay: the optimisation (cosine decay
            from ``lr`` to ``min_lr`` after ``warmup`` linear steps; ``None`` switches clipping or
            the EMA off).
        sample_steps: Euler-Maruyama steps of :meth:`ScorePrior.sample`.
        denoise_t: start time ``t0`` of the probability-flow ODE of :meth:`ScorePrior.denoise`.
        denoise_steps: its Euler steps.
        seed: all training randomness (initial weights, batch order, times and noise).
        device: where :func:`fit_score` trains (``"cpu"`` or ``"cuda"``, ``"cuda:N"``); the
            returned prior is on the CPU.
    """

    representation: str = "quaternion"
    hidden: int = 512
    embed: int = 256
    blocks: int = 2
    dropout: float = 0.0
    standardise: str = "global"
    beta_min: float = 0.1
    beta_max: float = 20.0
    eps: float = 1e-5
    sampling_eps: float = 1e-3
    steps: int = 4000
    epochs: Optional[int] = None
    batch_size: int = 256
    lr: float = 2e-3
    min_lr: float = 1e-5
    warmup: int = 200
    grad_clip: Optional[float] = 1.0
    ema_decay: Optional[float] = 0.99
    sample_steps: int = 1000
    denoise_t: float = 0.2
    denoise_steps: int = 100
    seed: int = 0
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.representation not in REPRESENTATIONS:
            raise InputError(f"representation should be one of {REPRESENTATIONS}, got {self.representation!r}")
        if self.standardise not in STANDARDISATIONS:
            raise InputError(f"standardise should be one of {STANDARDISATIONS}, got {self.standardise!r}")
        for name in ("hidden", "embed", "steps", "batch_size", "sample_steps", "denoise_steps"):
            v = getattr(self, name)
            if not _is_int(v) or v < 1:
                raise InputError(f"{name} must be a positive int, got {v!r}")
        if self.hidden % 32:
            raise InputError(f"hidden must be a multiple of 32 (the group-norm groups), got {self.hidden}")
        for name in ("blocks", "warmup", "seed"):
            v = getattr(self, name)
            if not _is_int(v) or v < 0:
                raise InputError(f"{name} must be a non-negative int, got {v!r}")
        if self.epochs is not None and (not _is_int(self.epochs) or self.epochs < 0):
            raise InputError(f"epochs must be None or a non-negative int, got {self.epochs!r}")
        if not 0 <= self.dropout < 1:
            raise InputError(f"dropout must be in [0, 1), got {self.dropout}")
        if not 0 < self.beta_min < self.beta_max or not math.isfinite(self.beta_max):
            raise InputError(f"need 0 < beta_min < beta_max < inf, got {self.beta_min}, {self.beta_max}")
        for name in ("eps", "sampling_eps"):
            if not 0 < getattr(self, name) < 1:
                raise InputError(f"{name} must be in (0, 1), got {getattr(self, name)}")
        if not self.sampling_eps < self.denoise_t <= 1:
            raise InputError(f"denoise_t must be in (sampling_eps, 1] = ({self.sampling_eps}, 1], got {self.denoise_t}")
        if not self.lr > 0 or not 0 <= self.min_lr <= self.lr:
            raise InputError(f"need lr > 0 and 0 <= min_lr <= lr, got lr={self.lr}, min_lr={self.min_lr}")
        if self.grad_clip is not None and not self.grad_clip > 0:
            raise InputError(f"grad_clip must be None or positive, got {self.grad_clip}")
        if self.ema_decay is not None and not 0 < self.ema_decay < 1:
            raise InputError(f"ema_decay must be None or in (0, 1), got {self.ema_decay}")
        if not isinstance(self.device, str) or not (self.device == "cpu" or self.device.split(":")[0] == "cuda"):
            raise InputError(f"device must be 'cpu', 'cuda' or 'cuda:N', got {self.device!r}")

    @classmethod
    def gfpose(cls, representation: str = "quaternion") -> "ScoreSettings":
        """GFPose's literal configuration (module docstring): hidden 1024, embedding 512, 2
        blocks, dropout 0.25, sub-VP with beta 0.1-20, eps 1e-5 / 1e-3, batch 1000, Adam 2e-4
        constant after 5000 warm-up steps, clip 1, EMA 0.9999, 1000 sampling steps. GFPose's
        training length and denoising start time are not fixed by its configuration; they keep
        this class's defaults (pass ``steps=`` / ``denoise_t=`` through :func:`dataclasses.replace`)."""
        return cls(
            representation=representation, hidden=1024, embed=512, blocks=2, dropout=0.25, beta_min=0.1, beta_max=20.0,
            eps=1e-5, sampling_eps=1e-3, batch_size=1000, lr=2e-4, min_lr=2e-4, warmup=5000, grad_clip=1.0,
            ema_decay=0.9999, sample_steps=1000,
        )  # fmt: skip

    def training_epochs(self, n: int) -> int:
        """Epochs :func:`fit_score` runs over ``n`` training poses: ``epochs`` if given, else
        ``steps`` Adam steps rounded up to whole epochs."""
        if self.epochs is not None:
            return self.epochs
        return max(1, math.ceil(self.steps / math.ceil(n / self.batch_size)))


# ---------------------------------------------------------------------- the prior
def _noise(shape: Tuple[int, ...], generator: Optional[torch.Generator], device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """Standard normal noise drawn on the generator's device (CPU by default), moved to ``device``."""
    where = generator.device if generator is not None else torch.device("cpu")
    return torch.randn(shape, generator=generator, device=where, dtype=dtype).to(device)


class ScorePrior(PosePrior):
    """A GFPose score model (module docstring): GFPose-Q (``representation = "quaternion"``) or
    GFPose-A (``"positions"``).

    Args:
        joint_names: the ``K`` prior joints.
        settings: :class:`ScoreSettings` (the training ones are kept for the record).
        reference: ``(K, 4)`` re-centring rotations (quaternion representation).
        skeleton: the full kinematic tree (containing ``joint_names``, one root, known
            offsets); required for ``"positions"``, optional otherwise (then :meth:`positions`
            works).

    Buffers: ``reference (K, 4)``, ``mean (D,)``, ``std (D,)`` (the standardisation); the
    network is ``net``. ``dim`` is ``D``: ``4K``, or ``3J'`` for the ``J'`` skeleton joints that
    move (:attr:`moving_joints`).
    """

    FORMAT = "nrdf_manifolds.ScorePrior"
    HAS_COST = False
    DENOISES = True
    OPTIMISED_AS = None  # no cost to minimise: denoise() and sample() only
    mean: torch.Tensor  # buffers, registered in __init__
    std: torch.Tensor

    def __init__(
        self,
        joint_names: Sequence[str],
        settings: Optional[ScoreSettings] = None,
        *,
        reference: Optional[torch.Tensor] = None,
        skeleton: Optional[Skeleton] = None,
    ) -> None:
        super().__init__(joint_names, reference)
        settings = settings or ScoreSettings()
        if not isinstance(settings, ScoreSettings):
            raise InputError(f"settings should be a ScoreSettings, got {type(settings).__name__}")
        self.settings = settings
        self.skeleton = skeleton
        self.moving_joints: Tuple[int, ...] = ()
        if skeleton is not None:
            if not isinstance(skeleton, Skeleton):
                raise InputError(f"skeleton should be a Skeleton, got {type(skeleton).__name__}")
            self._prior_index = skeleton.indices(self.joint_names)  # raises naming a missing joint
            if len(skeleton.roots) != 1 or not skeleton.has_offsets:
                raise InputError("the skeleton needs a single root and known rest offsets")
            prior = set(self._prior_index)
            # A joint moves when one of its strict ancestors is a prior joint.
            self.moving_joints = tuple(j for j in range(len(skeleton)) if prior & set(skeleton.ancestors(j)))
        if settings.representation == "positions":
            if skeleton is None:
                raise InputError("the positions representation (GFPose-A) needs the skeleton")
            if not self.moving_joints:
                raise InputError("no skeleton joint moves with the prior joints: nothing to model")
            self.dim = 3 * len(self.moving_joints)
        else:
            self.dim = 4 * self.num_joints
        self.register_buffer("mean", torch.zeros(self.dim))
        self.register_buffer("std", torch.ones(self.dim))
        self.net = ResidualMLP(
            self.dim, self.dim, hidden=settings.hidden, blocks=settings.blocks, embed=settings.embed, dropout=settings.dropout
        )

    @property
    def representation(self) -> str:
        """``"quaternion"`` (GFPose-Q) or ``"positions"`` (GFPose-A)."""
        return self.settings.representation

    def _settings(self) -> Dict[str, Any]:
        return {"score": asdict(self.settings), "skeleton": None if self.skeleton is None else self.skeleton.to_dict()}

    @classmethod
    def _from_settings(cls, joint_names: Sequence[str], settings: Mapping[str, Any]) -> "ScorePrior":
        known = {f.name for f in fields(ScoreSettings)}
        given = dict(settings["score"])
        unknown = sorted(set(given) - known)
        if unknown:
            raise InputError(f"unknown score settings {unknown}")
        skeleton = None if settings.get("skeleton") is None else Skeleton.from_dict(settings["skeleton"])
        return cls(joint_names, ScoreSettings(**given), skeleton=skeleton)

    def _validate_state(self, path: Any) -> None:
        if not bool((self.std > 0).all()):
            raise BaselineFileError(f"{path}: the standardisation's std must be positive")

    # ------------------------------------------------------------------ representation
    @property
    def _device(self) -> torch.device:
        return self.mean.device

    def positions(self, poses: torch.Tensor) -> torch.Tensor:
        """Joint positions ``(..., J, 3)`` of the skeleton (skeleton units, root at the origin,
        root and non-prior joints the identity) of poses ``(..., K, 4)`` (BVH convention,
        normalised per joint first); in ``poses``' dtype, differentiable."""
        if self.skeleton is None:
            raise InputError("this prior has no skeleton: positions need one")
        poses = qnormalize(self.check_poses(poses))
        full = self.skeleton.fill_rotations(poses, self._prior_index)
        root = torch.zeros(3, dtype=poses.dtype, device=poses.device)
        return self.skeleton.forward_kinematics(full, root_positions=root)

    def _raw(self, poses: torch.Tensor) -> torch.Tensor:
        """The un-standardised representation ``(B, D)`` of poses ``(B, K, 4)``."""
        if self.representation == "quaternion":
            self.check_poses(poses)
            return self.recenter(qnormalize(poses)).flatten(-2)
        return self.positions(poses)[..., list(self.moving_joints), :].flatten(-2)

    def encode(self, poses: torch.Tensor) -> torch.Tensor:
        """``(B, D)`` standardised representation of poses ``(B, K, 4)`` (module docstring), on
        the prior's device, float32."""
        self.check_poses(poses)
        if poses.dim() != 3:
            raise PoseError(f"`poses` should be a batch (B, {self.num_joints}, 4), got {tuple(poses.shape)}")
        raw = self._raw(poses.detach().to(self._device, torch.float32))
        return (raw - self.mean) / self.std

    def sample_positions(self, n: int, generator: Optional[torch.Generator] = None, *, steps: Optional[int] = None) -> torch.Tensor:
        """``(n, J, 3)`` joint positions (skeleton units, root at the origin) drawn by the reverse
        SDE (module docstring); GFPose-A only. ``steps`` overrides ``sample_steps``."""
        if self.representation != "positions":
            raise InputError("sample_positions is for the positions representation (GFPose-A); use sample()")
        return self._positions_from_x(self._reverse_sde(n, generator, steps))

    def _positions_from_x(self, x: torch.Tensor) -> torch.Tensor:
        raw = (x * self.std + self.mean).unflatten(-1, (len(self.moving_joints), 3))
        rest = self.positions(identity(self.num_joints, device=self._device)[None])
        out = rest.expand(x.shape[0], -1, -1).clone()
        out[:, list(self.moving_joints)] = raw
        return out

    def _poses_from_x(self, x: torch.Tensor) -> torch.Tensor:
        """Poses ``(B, K, 4)`` (unit, ``w >= 0``, BVH convention) of standardised ``x (B, D)``
        (positions: fitted with :func:`fit_rotations` anchored at the reference)."""
        if self.representation == "quaternion":
            q = (x * self.std + self.mean).unflatten(-1, (self.num_joints, 4))
            return self.uncenter(qnormalize(q))
        positions = self._positions_from_x(x)
        assert self.skeleton is not None  # _positions_from_x went through positions(), which raises without one
        return fit_rotations(self.skeleton, positions, self.joint_names, self.reference)

    # ------------------------------------------------------------------ score and dynamics
    def score(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        r"""``(B, D)`` the score :math:`s_\theta(x, t) = -\epsilon_\theta(x, t)/\sigma(t)` at
        standardised states ``x (B, D)`` and times ``t (B,)`` or a scalar, in ``(0, 1]``."""
        t = torch.as_tensor(t, dtype=x.dtype, device=x.device)
        if t.dim() == 0:
            t = t.expand(x.shape[0])
        _, sigma = subvp_marginal(t, self.settings.beta_min, self.settings.beta_max)
        return -self.net(x, t) / sigma[:, None]

    def dsm_loss(self, poses: torch.Tensor, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        r"""Scalar: the training objective :math:`\frac1D\lVert\sigma s_\theta(x_t, t) + z\rVert^2`
        averaged over poses ``(B, K, 4)``, with ``t ~ U(eps, 1)`` and ``z`` from ``generator``
        (fixed generator: a fixed draw). Uses the module's current mode (``eval()`` after
        :func:`fit_score`)."""
        return self._dsm(self.encode(poses), generator)

    def _dsm(self, x0: torch.Tensor, generator: Optional[torch.Generator]) -> torch.Tensor:
        s = self.settings
        B = x0.shape[0]
        where = generator.device if generator is not None else torch.device("cpu")
        t = (torch.rand(B, generator=generator, device=where) * (1 - s.eps) + s.eps).to(x0.device)
        z = _noise((B, self.dim), generator, x0.device, x0.dtype)
        xt, _ = perturb(x0, t, z, s.beta_min, s.beta_max)
        return ((self.net(xt, t) - z) ** 2).mean()

    def _grid(self, t0: float, steps: int) -> torch.Tensor:
        return torch.linspace(t0, self.settings.sampling_eps, steps + 1, device=self._device)

    def _reverse_sde(self, n: int, generator: Optional[torch.Generator], steps: Optional[int]) -> torch.Tensor:
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise InputError(f"n should be a non-negative int, got {n!r}")
        steps = self.settings.sample_steps if steps is None else steps
        if not _is_int(steps) or steps < 1:
            raise InputError(f"steps should be a positive int, got {steps!r}")
        s = self.settings
        grid = self._grid(1.0, steps)
        with torch.no_grad():
            x = _noise((n, self.dim), generator, self._device, torch.float32)
            for i in range(steps):
                t = grid[i].expand(n)
                dt = float(grid[i + 1] - grid[i])
                f, g = subvp_sde(x, t, s.beta_min, s.beta_max)
                x_mean = x + (f - (g * g)[:, None] * self.score(x, t)) * dt
                if i == steps - 1:
                    x = x_mean  # the last step without noise (score-SDE's last-step denoising)
                else:
                    x = x_mean + g[:, None] * math.sqrt(-dt) * _noise((n, self.dim), generator, self._device, torch.float32)
        return x

    def sample(self, n: int, generator: Optional[torch.Generator] = None, *, steps: Optional[int] = None) -> torch.Tensor:
        """``(n, K, 4)`` float32 unit quaternions ``(w, x, y, z)``, ``w >= 0``, BVH convention,
        drawn by the reverse SDE (module docstring) with ``steps`` (default ``sample_steps``)
        Euler-Maruyama steps; GFPose-A's positions are turned into rotations by
        :func:`fit_rotations` anchored at the reference (the data's mean rotation: leaves get it,
        one-child joints the twist nearest it). On the prior's device; reproducible for a seeded
        ``generator``."""
        with torch.no_grad():
            return self._poses_from_x(self._reverse_sde(n, generator, steps)).to(torch.float32)

    def _flow(self, poses: torch.Tensor, t0: Optional[float], steps: Optional[int]) -> Tuple[torch.Tensor, torch.Tensor, int]:
        """The probability-flow ODE from the poses' representation: ``(x (B, D), history (steps, B),
        steps)``."""
        s = self.settings
        t0 = s.denoise_t if t0 is None else float(t0)
        steps = s.denoise_steps if steps is None else steps
        if not s.sampling_eps < t0 <= 1:
            raise InputError(f"t0 should be in (sampling_eps, 1] = ({s.sampling_eps}, 1], got {t0}")
        if not _is_int(steps) or steps < 1:
            raise InputError(f"steps should be a positive int, got {steps!r}")
        with torch.no_grad():
            x = self.encode(poses)
            B = x.shape[0]
            grid = self._grid(t0, steps)
            history = torch.empty(steps, B, device=self._device)
            for i in range(steps):
                t = grid[i].expand(B)
                dt = float(grid[i + 1] - grid[i])
                f, g = subvp_sde(x, t, s.beta_min, s.beta_max)
                dx = (f - 0.5 * (g * g)[:, None] * self.score(x, t)) * dt
                x = x + dx
                history[i] = torch.linalg.vector_norm(dx, dim=-1)
        return x, history, steps

    def denoise(
        self,
        poses: torch.Tensor,
        *,
        generator: Optional[torch.Generator] = None,
        t0: Optional[float] = None,
        steps: Optional[int] = None,
    ) -> Denoised:
        """GFPose's denoising (module docstring) of noisy poses ``(B, K, 4)``: the probability-flow
        ODE by Euler from ``t0`` (default ``denoise_t``) down to ``sampling_eps`` in ``steps``
        (default ``denoise_steps``) steps, started at the poses' own representation.

        Returns a :class:`~nrdf_manifolds.optim.denoised.Denoised`: ``poses (B, K, 4)`` (unit,
        ``w >= 0``, BVH convention, float32; GFPose-A's by :func:`fit_rotations` anchored at the
        reference, as :meth:`sample`), ``steps`` = ``steps`` for every pose, ``history (steps,
        B)`` the norm of each Euler update in the standardised space, ``method``
        ``"probability-flow"``; on ``poses``' device. Deterministic: ``generator`` is accepted
        for the interface and not used.
        """
        x, history, steps = self._flow(poses, t0, steps)
        with torch.no_grad():
            out = self._poses_from_x(x).to(torch.float32)
        B = x.shape[0]
        return Denoised(
            poses=out.to(poses.device),
            steps=torch.full((B,), steps, dtype=torch.int64, device=poses.device),
            history=history.to(poses.device),
            method="probability-flow",
            max_steps=steps,
        )

    def denoise_positions(self, poses: torch.Tensor, *, t0: Optional[float] = None, steps: Optional[int] = None) -> torch.Tensor:
        """GFPose-A only: the joint positions ``(B, J, 3)`` (skeleton units, root at the origin)
        :meth:`denoise` fits its rotations to, on the prior's device."""
        if self.representation != "positions":
            raise InputError("denoise_positions is for the positions representation (GFPose-A); use denoise()")
        x, _, _ = self._flow(poses, t0, steps)
        with torch.no_grad():
            return self._positions_from_x(x)


# ---------------------------------------------------------------------- training
@torch.no_grad()
def _standardised(prior: ScorePrior, local: torch.Tensor, standardise: str) -> torch.Tensor:
    """The training poses' representation, standardised (module docstring), after setting the
    prior's ``mean`` and ``std`` buffers from it: ``(N, D)``."""
    raw = prior._raw(local)
    prior.mean.copy_(raw.double().mean(0))
    std = raw.double().std(0)
    rms = std.pow(2).mean().sqrt().clamp_min(1e-12)
    std = rms.expand_as(std) if standardise == "global" else std.clamp_min(1e-2 * rms)
    prior.std.copy_(std)
    return (raw - prior.mean) / prior.std


def fit_score(
    poses: Any,
    settings: Optional[ScoreSettings] = None,
    *,
    joint_names: Optional[Sequence[str]] = None,
    reference: Optional[torch.Tensor] = None,
    skeleton: Optional[Skeleton] = None,
    progress: bool = True,
) -> ScorePrior:
    """Train a :class:`ScorePrior` (GFPose-Q or -A, by ``settings.representation``) on poses.

    Args:
        poses: a :class:`~nrdf_manifolds.data.PoseSet` or ``(N, K, 4)`` BVH-convention rotations
            (see :func:`~nrdf_manifolds.baselines.base.training_poses`).
        settings: :class:`ScoreSettings` (default: the module docstring's defaults).
        joint_names, reference: as :func:`~nrdf_manifolds.baselines.base.training_poses`.
        skeleton: the full kinematic tree; default the PoseSet's. Required for the positions
            representation with a tensor of poses.
        progress: tqdm bar over the epochs.

    Deterministic for a given ``settings.seed`` on a given machine, device and thread count.
    The prior is returned on the CPU, in eval mode, with ``provenance["fit"]`` (settings, poses,
    epochs, steps, seconds, final epoch's mean loss).
    """
    settings = settings or ScoreSettings()
    if not isinstance(settings, ScoreSettings):
        raise InputError(f"settings should be a ScoreSettings, got {type(settings).__name__}")
    local, names, ref = training_poses(poses, joint_names, reference)
    if skeleton is None:
        skeleton = getattr(poses, "skeleton", None)
    if settings.representation == "positions" and skeleton is None:
        raise InputError("the positions representation (GFPose-A) needs a skeleton: pass skeleton= or a PoseSet")
    device = torch.device(settings.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"settings.device is {settings.device!r} but CUDA is not available")
    prior = seeded_init(settings.seed, lambda: ScorePrior(names, settings, reference=ref, skeleton=skeleton))
    assert isinstance(prior, ScorePrior)
    prior.to(device)
    data = _standardised(prior, local.to(device), settings.standardise)
    N = data.shape[0]
    epochs = settings.training_epochs(N)

    def batch_loss(rows: torch.Tensor, gen: torch.Generator) -> Dict[str, torch.Tensor]:
        return {"loss": prior._dsm(data[rows.to(device)], gen)}

    start = time.perf_counter()
    history = fit_loop(
        prior, prior.net.parameters(), batch_loss, N, epochs=epochs, batch_size=settings.batch_size, lr=settings.lr,
        min_lr=settings.min_lr, seed=settings.seed, desc=f"training GFPose-{'Q' if settings.representation == 'quaternion' else 'A'}",
        progress=progress, warmup=settings.warmup, grad_clip=settings.grad_clip, ema_decay=settings.ema_decay,
    )  # fmt: skip
    seconds = time.perf_counter() - start
    prior.to("cpu")
    prior.eval()
    prior.provenance = {
        "fit": {
            "settings": asdict(settings), "poses": N, "epochs": epochs, "steps": epochs * math.ceil(N / settings.batch_size),
            "seconds": round(seconds, 1), "final": {k: round(v, 6) for k, v in history[-1].items()} if history else {},
        },
    }  # fmt: skip
    return prior


def fit_gfpose_q(
    poses: Any,
    settings: Optional[ScoreSettings] = None,
    *,
    joint_names: Optional[Sequence[str]] = None,
    reference: Optional[torch.Tensor] = None,
    progress: bool = True,
) -> ScorePrior:
    """:func:`fit_score` with ``representation = "quaternion"`` (GFPose-Q)."""
    settings = replace(settings or ScoreSettings(), representation="quaternion")
    return fit_score(poses, settings, joint_names=joint_names, reference=reference, progress=progress)


def fit_gfpose_a(
    poses: Any,
    settings: Optional[ScoreSettings] = None,
    *,
    joint_names: Optional[Sequence[str]] = None,
    reference: Optional[torch.Tensor] = None,
    skeleton: Optional[Skeleton] = None,
    progress: bool = True,
) -> ScorePrior:
    """:func:`fit_score` with ``representation = "positions"`` (GFPose-A)."""
    settings = replace(settings or ScoreSettings(), representation="positions")
    return fit_score(poses, settings, joint_names=joint_names, reference=reference, skeleton=skeleton, progress=progress)
