r"""GAN-S: an adversarial pose prior with a spherical latent (Davydov et al., "Adversarial
Parametric Pose Prior", CVPR 2022; the NRDF paper's Table 2 "GAN-S").

Representation: like :mod:`~nrdf_manifolds.baselines.vae`, each joint's re-centred rotation
:math:`q'_j = \bar r_j \otimes q_j` (``(w, x, y, z)``, BVH rest-frame convention) as its rotation
matrix :math:`R_j \in SO(3)`; the generator outputs the continuous 6-D representation (Zhou et
al., CVPR 2019), the discriminator reads the matrices. Neither sees the :math:`q \sim -q` sign.

Latent: :math:`z = \epsilon / \lVert\epsilon\rVert`, :math:`\epsilon \sim \mathcal N(0, I_L)`,
uniform on the unit sphere :math:`S^{L-1}` (``L`` = 32), Davydov et al.'s "S" variant: a
compact latent without the low-density tails a Gaussian latent decodes into implausible poses.

Generator: VPoser's decoder shape (Pavlakos et al., CVPR 2019), :math:`G: S^{L-1} \to
\mathbb R^{6K}`, :math:`G(z) = \mathrm{MLP}(\sqrt L\, z)` with :math:`L \to H \to H \to 6K`
(``H`` = 512), SiLU; the 6 numbers per joint become :math:`R_j` by Gram-Schmidt
(:func:`~nrdf_manifolds.baselines.vae.sixd_to_matrix`), then a unit quaternion (``w >= 0``),
then :math:`q_j = r_j \otimes q'_j`. The factor :math:`\sqrt L` gives the first layer inputs of
the size a standard normal latent has (unit variance per coordinate): with the unit vector
itself the initialised generator is almost constant in ``z`` and training collapsed onto a few
poses (hand-train, 10 epochs: mean pairwise distance of samples 0.09 without it, 0.27 with
it; held-out poses 0.52).

Discriminator: HMR's (Kanazawa et al., CVPR 2018) factorised one, with ``K + 1`` outputs:

* a per-joint feature MLP shared by all joints, :math:`f_j = \phi(\mathrm{vec} R_j) \in
  \mathbb R^F`, :math:`9 \to F \to F` with an activation after both layers (``F`` = 32);
* one linear head per joint, :math:`D_j = w_j^\top f_j + b_j` (``K`` outputs);
* a full-pose MLP on the concatenated features, :math:`D_{K+1} = \psi([f_1, \dots, f_K])`,
  :math:`KF \to 1024 \to 1024 \to 1`.

Losses (:func:`fit_gan`), per batch of real matrices :math:`R` and generated :math:`G(z)`,
each term a mean over the batch of a sum over the ``K + 1`` heads :math:`i`. Least squares
(LSGAN, Mao et al., ICCV 2017; as HMR trains this discriminator), ``loss="lsgan"``:

.. math::
    \mathcal L_D = \sum_i \big(D_i(R) - 1\big)^2 + \sum_i D_i(G(z))^2, \qquad
    \mathcal L_G = \sum_i \big(D_i(G(z)) - 1\big)^2 ;

or the non-saturating logistic GAN (Goodfellow et al., NeurIPS 2014), ``loss="nonsaturating"``,
with :math:`s(x) = \log(1 + e^x)`:
:math:`\mathcal L_D = \sum_i s(-D_i(R)) + s(D_i(G(z)))`, :math:`\mathcal L_G = \sum_i s(-D_i(G(z)))`.
One discriminator step, then one generator step (on the same latents, against the updated
discriminator) per batch of real poses; two Adam optimisers, both learning rates decayed on a
cosine to ``min_lr``; all randomness from ``settings.seed``.

Cost (:meth:`GANPrior.cost`): the generator's loss of a given pose, i.e. how far the
discriminator is from calling it real,

.. math::
    c(\theta) = \sum_{i=1}^{K+1} \big(D_i(R(\theta)) - 1\big)^2 \;\ge 0
    \quad\text{(lsgan)}, \qquad
    c(\theta) = \sum_{i=1}^{K+1} s\big(-D_i(R(\theta))\big) \;\ge 0 \quad\text{(nonsaturating)};

differentiable in the poses. A discriminator is only trained on real and generated poses, so
its cost is a weak, game-dependent plausibility measure (at the game's equilibrium the LSGAN
discriminator outputs about 1/2 on the data); Davydov et al. use the generator (optimising its
latent), not the discriminator, as the prior. Sampling: :math:`G(z)`, :math:`z` uniform on the
sphere.

Deviations from Davydov et al. / HMR (all deliberate):

* no batch normalisation and no dropout in either network (VPoser's decoder has dropout), so a
  pose's cost and a latent's pose do not depend on the batch or on train/eval mode;
* SiLU instead of (leaky) ReLU everywhere: a smooth cost whose gradient is continuous, for
  optimising poses with it;
* re-centred rotations (docs/design.md, "Real data sits at the cut locus") rather than raw
  ones, for both networks;
* no SMPL shape discriminator (HMR's shape head): the priors here model joint rotations only;
* no weight decay (HMR regularises the discriminator's weights);
* Adam with :math:`\beta = (0.5, 0.999)` (DCGAN's choice, Radford et al., ICLR 2016: less
  momentum damps the oscillation of the two-player game) and a cosine schedule; the
  discriminator learns twice as fast as the generator (``lr_d`` = 2e-4, ``lr_g`` = 1e-4, the
  two time-scale rule of Heusel et al., NeurIPS 2017), which kept the samples diverse;
* the generator's weights are returned as an exponential moving average over training
  (Yazici et al., ICLR 2019), which brought samples closer to the data;
* short CPU training: 16 epochs (about 3000 steps of 128 poses on body-train, 2 to 3 minutes on
  one thread), a fraction of a full GAN training;
* the generator's input is :math:`\sqrt L\, z` (see "Generator" above), a rescaling of its
  first layer's initial weights;
* one discriminator step per generator step, and the generator step reuses the discriminator
  step's latents (as PyTorch's DCGAN example does).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import torch
from torch import nn
from tqdm import tqdm

from ..checks import check_device
from ..errors import InputError, InputTypeError
from ..math.quaternion import from_matrix, to_matrix
from .base import PosePrior, training_poses
from .fitting import cosine_lr, seeded_init
from .vae import _mlp, sixd_to_matrix

__all__ = ["GANSettings", "GANPrior", "fit_gan", "LOSSES"]

#: The adversarial objectives :func:`fit_gan` knows (module docstring).
LOSSES = ("lsgan", "nonsaturating")


@dataclass(frozen=True)
class GANSettings:
    r"""Hyper-parameters of :class:`GANPrior` and :func:`fit_gan` (module docstring).

    Attributes:
        latent_dim: ``L``, the latent sphere is :math:`S^{L-1}` (Davydov et al.: 32).
        hidden: ``H``, the generator's two hidden widths (VPoser: 512).
        joint_features: ``F``, the per-joint feature width of the discriminator (HMR: 32).
        disc_hidden: the full-pose discriminator's two hidden widths (HMR: 1024).
        loss: ``"lsgan"`` (HMR's) or ``"nonsaturating"``.
        epochs: passes over the training poses (one D and one G step per batch).
        batch_size: real poses per step (and as many generated ones).
        lr_g, lr_d: the generator's and the discriminator's initial Adam learning rates.
        betas: Adam's ``(beta1, beta2)`` for both optimisers (DCGAN's ``(0.5, 0.999)``).
        min_lr: both learning rates decay on a cosine to this.
        ema_decay: the returned generator's weights are an exponential moving average of the
            trained ones, with decay :math:`\min(\text{ema\_decay}, (1 + t)/(10 + t))` at step
            ``t`` (so that the average forgets the initial weights: it spans about the last
            ``t / 9`` steps until that reaches ``1 / (1 - ema_decay)``); 0: the last weights.
        seed: weight initialisation, batch order and latents.
        device: ``"cpu"`` or ``"cuda"`` for training; the returned prior is on the CPU.
    """

    latent_dim: int = 32
    hidden: int = 512
    joint_features: int = 32
    disc_hidden: int = 1024
    loss: str = "lsgan"
    epochs: int = 16
    batch_size: int = 128
    lr_g: float = 1e-4
    lr_d: float = 2e-4
    betas: Tuple[float, float] = (0.5, 0.999)
    min_lr: float = 1e-5
    ema_decay: float = 0.999
    seed: int = 0
    device: str = "cpu"

    def __post_init__(self) -> None:
        for name in ("latent_dim", "hidden", "joint_features", "disc_hidden", "epochs", "batch_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"{name} must be a positive int, got {value!r}")
        if self.latent_dim < 2:
            raise InputError(f"latent_dim must be >= 2 (the latent is a sphere S^(L-1)), got {self.latent_dim}")
        if self.loss not in LOSSES:
            raise InputError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        for name in ("lr_g", "lr_d"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise InputError(f"{name} must be positive and finite, got {getattr(self, name)}")
        if not (math.isfinite(self.min_lr) and 0 <= self.min_lr <= min(self.lr_g, self.lr_d)):
            raise InputError(f"min_lr must be in [0, min(lr_g, lr_d)], got {self.min_lr}")
        betas = tuple(self.betas)
        if len(betas) != 2 or not all(isinstance(b, (int, float)) and 0 <= b < 1 for b in betas):
            raise InputError(f"betas must be two numbers in [0, 1), got {self.betas!r}")
        object.__setattr__(self, "betas", (float(betas[0]), float(betas[1])))
        if not (isinstance(self.ema_decay, (int, float)) and 0 <= self.ema_decay < 1):
            raise InputError(f"ema_decay must be in [0, 1) (0: no averaging), got {self.ema_decay!r}")
        if self.device not in ("cpu", "cuda"):
            raise InputError(f"device must be 'cpu' or 'cuda', got {self.device!r}")


class _Discriminator(nn.Module):
    """HMR's factorised discriminator (module docstring): ``forward(m (..., K, 3, 3)) -> (..., K + 1)``,
    the ``K`` per-joint outputs, then the full-pose one."""

    def __init__(self, num_joints: int, features: int, hidden: int) -> None:
        super().__init__()
        self.features = nn.Sequential(_mlp([9, features, features]), nn.SiLU())
        bound = 1 / math.sqrt(features)  # nn.Linear's default initialisation, per head
        self.joint_weight = nn.Parameter(torch.empty(num_joints, features).uniform_(-bound, bound))
        self.joint_bias = nn.Parameter(torch.empty(num_joints).uniform_(-bound, bound))
        self.pose = _mlp([num_joints * features, hidden, hidden, 1])

    def forward(self, m: torch.Tensor) -> torch.Tensor:
        f = self.features(m.flatten(-2))  # (..., K, F)
        per_joint = (f * self.joint_weight).sum(-1) + self.joint_bias  # (..., K)
        return torch.cat((per_joint, self.pose(f.flatten(-2))), dim=-1)


class GANPrior(PosePrior):
    """GAN-S: a generator from the latent sphere and an HMR-style discriminator (module docstring).

    ``generate_latent(n) -> (n, L)`` unit vectors; ``decode(z (..., L)) -> (..., K, 4)``;
    ``sample(n) -> (n, K, 4)``; ``discriminate(poses (..., K, 4)) -> (..., K + 1)`` raw outputs;
    ``cost(poses (..., K, 4)) -> (...)``. Poses are unit quaternions ``(w, x, y, z)`` in the BVH
    convention; returned ones have ``w >= 0``. Submodules: ``decoder`` (the generator ``G``) and
    ``discriminator``.
    """

    FORMAT = "nrdf_manifolds.GANPrior"
    HAS_COST = True
    DENOISES = False
    OPTIMISED_AS = "latent"  # its latent sphere is optimised (tasks without an encoder use the critic as a cost)

    def __init__(
        self,
        joint_names: Sequence[str],
        *,
        latent_dim: int = 32,
        hidden: int = 512,
        joint_features: int = 32,
        disc_hidden: int = 1024,
        loss: str = "lsgan",
        reference: Optional[torch.Tensor] = None,
    ) -> None:
        super().__init__(joint_names, reference)
        sizes = {"latent_dim": latent_dim, "hidden": hidden, "joint_features": joint_features, "disc_hidden": disc_hidden}
        for name, value in sizes.items():
            if isinstance(value, bool) or int(value) != value or int(value) < 1:
                raise InputError(f"{name} must be a positive int, got {value!r}")
        if int(latent_dim) < 2:
            raise InputError(f"latent_dim must be >= 2 (the latent is a sphere S^(L-1)), got {latent_dim}")
        if loss not in LOSSES:
            raise InputError(f"loss must be one of {LOSSES}, got {loss!r}")
        self.latent_dim = int(latent_dim)
        self.hidden = int(hidden)
        self.joint_features = int(joint_features)
        self.disc_hidden = int(disc_hidden)
        self.loss = str(loss)
        K = self.num_joints
        self.decoder = _mlp([self.latent_dim, self.hidden, self.hidden, 6 * K])
        self.discriminator = _Discriminator(K, self.joint_features, self.disc_hidden)

    def _settings(self) -> Dict[str, Any]:
        return {
            "latent_dim": self.latent_dim,
            "hidden": self.hidden,
            "joint_features": self.joint_features,
            "disc_hidden": self.disc_hidden,
            "loss": self.loss,
        }

    @classmethod
    def _from_settings(cls, joint_names: Sequence[str], settings: Mapping[str, Any]) -> "GANPrior":
        return cls(
            joint_names,
            latent_dim=int(settings["latent_dim"]),
            hidden=int(settings["hidden"]),
            joint_features=int(settings["joint_features"]),
            disc_hidden=int(settings["disc_hidden"]),
            loss=str(settings["loss"]),
        )

    # ------------------------------------------------------------------ maps
    def _param(self) -> torch.Tensor:
        return next(self.parameters())

    def _matrices(self, poses: torch.Tensor) -> torch.Tensor:
        """Re-centred rotation matrices ``(..., K, 3, 3)`` of BVH-convention poses ``(..., K, 4)``."""
        self.check_poses(poses)
        return to_matrix(self.recenter(poses))

    def _decode_matrices(self, z: torch.Tensor) -> torch.Tensor:
        """Re-centred rotation matrices ``(..., K, 3, 3)`` the generator makes of latents ``(..., L)``."""
        return sixd_to_matrix(self.decoder(z * math.sqrt(self.latent_dim)).unflatten(-1, (self.num_joints, 6)))

    def _realness_cost(self, d: torch.Tensor) -> torch.Tensor:
        """``(...)`` the generator's loss of discriminator outputs ``(..., K + 1)`` (module docstring)."""
        if self.loss == "lsgan":
            return ((d - 1) ** 2).sum(-1)
        return nn.functional.softplus(-d).sum(-1)

    def generate_latent(self, n: int, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        r"""``(n, L)`` latents uniform on :math:`S^{L-1}`: standard normal vectors divided by their
        norms, drawn on the CPU with ``generator`` (so a seeded generator gives the same latents on
        any device), returned in the prior's dtype and on its device."""
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise InputError(f"n should be a non-negative int, got {n!r}")
        eps = torch.randn(n, self.latent_dim, generator=generator, dtype=torch.float64)
        z = eps / torch.linalg.vector_norm(eps, dim=-1, keepdim=True).clamp_min(1e-12)
        p = self._param()
        return z.to(device=p.device, dtype=p.dtype)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Poses ``(..., K, 4)`` (unit, ``w >= 0``, BVH convention) the generator makes of latents
        ``(..., latent_dim)`` (trained on unit vectors; others are decoded as given)."""
        if not isinstance(z, torch.Tensor) or z.dim() < 1 or z.shape[-1] != self.latent_dim:
            shape = tuple(z.shape) if hasattr(z, "shape") else type(z).__name__
            raise InputError(f"latents should have shape (..., {self.latent_dim}), got {shape}")
        p = self._param()
        return self.uncenter(from_matrix(self._decode_matrices(z.to(device=p.device, dtype=p.dtype))))

    def discriminate(self, poses: torch.Tensor) -> torch.Tensor:
        """``(..., K + 1)`` the discriminator's raw outputs for poses ``(..., K, 4)``: the ``K``
        per-joint heads (in ``joint_names`` order), then the full-pose head; higher = more real."""
        p = self._param()
        return self.discriminator(self._matrices(poses).to(device=p.device, dtype=p.dtype))

    def cost(self, poses: torch.Tensor) -> torch.Tensor:
        r"""``(...)`` :math:`\sum_{i=1}^{K+1} (D_i - 1)^2 \ge 0` (``loss="lsgan"``; ``s(-D_i)``
        summed for ``"nonsaturating"``; module docstring) of poses ``(..., K, 4)``, in ``poses``'
        dtype and on their device; differentiable. Lower = the discriminator finds it more real."""
        return self._realness_cost(self.discriminate(poses)).to(device=poses.device, dtype=poses.dtype)

    def sample(self, n: int, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """``(n, K, 4)`` float32 unit quaternions (``w >= 0``, BVH convention): the generator's
        poses of latents uniform on the sphere (:meth:`generate_latent` with ``generator``)."""
        z = self.generate_latent(n, generator)
        with torch.no_grad():
            return self.decode(z).to(torch.float32)


def _losses(d_real: Optional[torch.Tensor], d_fake: torch.Tensor, loss: str, generator_step: bool) -> torch.Tensor:
    """The batch's discriminator loss (``generator_step`` false) or generator loss, from
    discriminator outputs ``(B, K + 1)`` (module docstring)."""
    if loss == "lsgan":
        if generator_step:
            return ((d_fake - 1) ** 2).sum(-1).mean()
        assert d_real is not None  # the discriminator step (fit_gan) always passes the real poses' outputs
        return ((d_real - 1) ** 2).sum(-1).mean() + (d_fake**2).sum(-1).mean()
    sp = nn.functional.softplus
    if generator_step:
        return sp(-d_fake).sum(-1).mean()
    assert d_real is not None  # as above
    return sp(-d_real).sum(-1).mean() + sp(d_fake).sum(-1).mean()


def fit_gan(
    poses: Any,
    settings: Optional[GANSettings] = None,
    *,
    joint_names: Optional[Sequence[str]] = None,
    reference: Optional[torch.Tensor] = None,
    progress: bool = True,
) -> GANPrior:
    """Train a :class:`GANPrior` adversarially on training poses (module docstring).

    Args:
        poses: a :class:`~nrdf_manifolds.data.PoseSet` or ``(N, K, 4)`` BVH-convention rotations
            (see :func:`~nrdf_manifolds.baselines.base.training_poses`).
        settings: :class:`GANSettings`.
        joint_names: joints to model (required for a tensor; a subset/order for a PoseSet).
        reference: ``(K, 4)`` re-centring rotations (default: the PoseSet's, or the Karcher mean).
        progress: tqdm bar over the epochs with the current losses.

    Returns:
        The trained prior, on the CPU, in eval mode; ``provenance["fit"]`` holds the settings,
        the number of poses, the seconds and the last epoch's mean losses (``loss_d``,
        ``loss_g``) and mean discriminator outputs on real and generated poses (``d_real``,
        ``d_fake``, averaged over the ``K + 1`` heads).

    Deterministic for a given ``settings.seed`` on a given machine, device and thread count: the
    weights are initialised under a forked, seeded global RNG, and the batch order and the
    latents come from a seeded CPU generator. Default settings: 2 to 3 minutes on one CPU
    thread for body-train (24k poses, 20 joints), under a minute for hand-train (5.8k poses).
    """
    settings = settings or GANSettings()
    if not isinstance(settings, GANSettings):
        raise InputTypeError(f"settings should be GANSettings, got {type(settings).__name__}")
    check_device(settings.device, "settings.device")
    local, names, ref = training_poses(poses, joint_names, reference)
    s = settings
    prior = seeded_init(
        s.seed,
        lambda: GANPrior(
            names,
            latent_dim=s.latent_dim,
            hidden=s.hidden,
            joint_features=s.joint_features,
            disc_hidden=s.disc_hidden,
            loss=s.loss,
            reference=ref,
        ),
    )
    gen = torch.Generator().manual_seed(s.seed)
    with torch.no_grad():
        data = prior._matrices(local)  # (N, K, 3, 3), fixed: re-centring happens once
    dev = torch.device(s.device)
    prior.to(dev)
    data = data.to(dev)
    G, D = prior.decoder, prior.discriminator
    opt_g = torch.optim.Adam(G.parameters(), lr=s.lr_g, betas=s.betas)
    opt_d = torch.optim.Adam(D.parameters(), lr=s.lr_d, betas=s.betas)
    ema = [p.detach().clone() for p in G.parameters()] if s.ema_decay else None
    N = data.shape[0]
    total = s.epochs * math.ceil(N / s.batch_size)
    history: List[Dict[str, float]] = []
    start = time.perf_counter()
    prior.train()
    step = 0
    with tqdm(range(s.epochs), desc="training GAN-S", unit="epoch", disable=not progress, leave=False) as bar:
        for epoch in bar:
            order = torch.randperm(N, generator=gen)
            sums = {"loss_d": 0.0, "loss_g": 0.0, "d_real": 0.0, "d_fake": 0.0}
            for b0 in range(0, N, s.batch_size):
                for opt, lr in ((opt_g, s.lr_g), (opt_d, s.lr_d)):
                    for group in opt.param_groups:
                        group["lr"] = cosine_lr(step, total, lr, s.min_lr)
                real = data[order[b0 : b0 + s.batch_size].to(dev)]
                B = real.shape[0]
                z = prior.generate_latent(B, gen)
                fake = prior._decode_matrices(z)
                # Discriminator step: real and generated poses in one pass.
                d = D(torch.cat((real, fake.detach())))
                d_real, d_fake = d[:B], d[B:]
                loss_d = _losses(d_real, d_fake, s.loss, generator_step=False)
                opt_d.zero_grad()
                loss_d.backward()
                opt_d.step()
                # Generator step against the updated discriminator (its weights frozen meanwhile).
                D.requires_grad_(False)
                try:
                    loss_g = _losses(None, D(fake), s.loss, generator_step=True)
                    opt_g.zero_grad()
                    loss_g.backward()
                    opt_g.step()
                finally:
                    D.requires_grad_(True)
                if ema is not None:
                    decay = min(s.ema_decay, (1 + step) / (10 + step))  # forgets the initial weights early
                    with torch.no_grad():
                        for e, p in zip(ema, G.parameters()):
                            e.lerp_(p, 1 - decay)
                step += 1
                sums["loss_d"] += float(loss_d.detach()) * B
                sums["loss_g"] += float(loss_g.detach()) * B
                sums["d_real"] += float(d_real.detach().mean()) * B
                sums["d_fake"] += float(d_fake.detach().mean()) * B
            row = {k: v / N for k, v in sums.items()}
            row["epoch"] = epoch + 1
            history.append(row)
            bar.set_postfix(loss_d=f"{row['loss_d']:.3f}", loss_g=f"{row['loss_g']:.3f}")
    if ema is not None:
        with torch.no_grad():
            for e, p in zip(ema, G.parameters()):
                p.copy_(e)
    prior.cpu().eval()
    prior.provenance = {
        "fit": {
            "settings": asdict(settings),
            "poses": N,
            "seconds": round(time.perf_counter() - start, 1),
            "final": {k: round(v, 6) for k, v in history[-1].items()},
        },
    }
    return prior
