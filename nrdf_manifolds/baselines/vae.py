r"""A VPoser-style variational auto-encoder pose prior (Pavlakos et al., CVPR 2019; paper Table 2).

Representation: each joint's re-centred rotation :math:`q'_j = \bar r_j \otimes q_j` as the
first two columns of its rotation matrix (the continuous 6-D representation of Zhou et al.,
CVPR 2019, which VPoser's decoder also outputs): free of the :math:`q \sim -q` sign and of any
cut locus, so poses near 180 degrees are encoded smoothly. ``x`` is ``(6K,)``.

Network: encoder :math:`6K \to H \to H \to (\mu, \log\sigma^2) \in \mathbb R^{2L}`, decoder
:math:`L \to H \to H \to 6K`, SiLU activations (``H`` = 256, ``L`` = 32 by default; VPoser:
512 and 32, with batch normalisation and dropout, left out here so that a pose's cost does not
depend on its batch). The decoder's 6 numbers per joint become a rotation by Gram-Schmidt,
then a unit quaternion (``w >= 0``), then :math:`q_j = r_j \otimes q'_j`.

Training (:func:`fit_vae`): the :math:`\beta`-VAE objective per pose,

.. math::
    \mathcal L = \sum_j \lVert \hat R_j - R_j \rVert_F^2
    + \beta\, \mathrm{KL}\big(\mathcal N(\mu, \sigma^2) \,\Vert\, \mathcal N(0, I)\big),

with :math:`\lVert \hat R - R\rVert_F^2 = 4(1 - \cos\phi)` for a rotation error :math:`\phi`;
Adam, cosine learning-rate decay, all randomness from ``settings.seed``.

Cost (:meth:`VAEPrior.cost`): the same objective divided by :math:`\beta` at the posterior mean,
with the variance terms dropped,

.. math::
    c(\theta) = \frac1\beta \sum_j \lVert R_j(D(\mu(\theta))) - R_j(\theta) \rVert_F^2
    + \tfrac12 \lVert \mu(\theta) \rVert^2 \;\ge 0 .

VPoser's prior term for optimisation is :math:`\lVert z\rVert^2` of an optimised latent; for a
given pose the encoder's :math:`\lVert\mu\rVert^2` alone does not see implausible poses (the
encoder is only trained on plausible ones and may map others anywhere), the reconstruction error
does. Sampling: :math:`D(z)`, :math:`z \sim \mathcal N(0, I)`.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import torch
from torch import nn
from tqdm import tqdm

from ..errors import InputError
from ..math.quaternion import from_matrix, to_matrix
from .base import PosePrior, training_poses

__all__ = ["VAESettings", "VAEPrior", "fit_vae", "matrix_to_6d", "sixd_to_matrix"]


@dataclass(frozen=True)
class VAESettings:
    """Hyper-parameters of :class:`VAEPrior` and :func:`fit_vae`.

    ``beta`` weighs the KL term against the summed squared Frobenius reconstruction error; the
    reconstruction then behaves like a Gaussian likelihood of variance ``beta / 2`` per matrix
    entry (0.005: a standard deviation of 0.05).
    """

    latent_dim: int = 32
    hidden: int = 256
    beta: float = 0.01
    epochs: int = 40
    batch_size: int = 256
    lr: float = 1e-3
    min_lr: float = 1e-5
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("latent_dim", "hidden", "epochs", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"{name} must be a positive int, got {getattr(self, name)}")
        for name in ("beta", "lr"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be positive, got {getattr(self, name)}")


def matrix_to_6d(m: torch.Tensor) -> torch.Tensor:
    """``(..., 6)``: the first two columns of rotation matrices ``(..., 3, 3)``, column-major."""
    return m[..., :, :2].transpose(-1, -2).reshape(*m.shape[:-2], 6)


def sixd_to_matrix(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    r"""Rotation matrices ``(..., 3, 3)`` from 6-D vectors ``(..., 6)`` by Gram-Schmidt:
    :math:`b_1 = a_1/|a_1|`, :math:`b_2 \propto a_2 - \langle b_1, a_2\rangle b_1`,
    :math:`b_3 = b_1 \times b_2` (the columns)."""
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = a1 / torch.linalg.vector_norm(a1, dim=-1, keepdim=True).clamp_min(eps)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / torch.linalg.vector_norm(a2, dim=-1, keepdim=True).clamp_min(eps)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-1)


def _mlp(sizes: Sequence[int]) -> nn.Sequential:
    layers: List[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


class VAEPrior(PosePrior):
    """VPoser-style VAE over re-centred 6-D joint rotations (module docstring).

    ``encode(poses (..., K, 4)) -> (mu, logvar)`` each ``(..., L)``; ``decode(z (..., L)) ->
    (..., K, 4)`` unit quaternions (``w >= 0``, BVH convention); ``latent_dim`` = ``L``.
    """

    FORMAT = "nrdf_manifolds.VAEPrior"
    OPTIMISED_AS = "latent"  # VPoser: IK and fitting optimise the code z

    def __init__(
        self,
        joint_names: Sequence[str],
        *,
        latent_dim: int = 32,
        hidden: int = 256,
        beta: float = 0.01,
        reference: Optional[torch.Tensor] = None,
    ) -> None:
        super().__init__(joint_names, reference)
        if int(latent_dim) < 1 or int(hidden) < 1 or not beta > 0:
            raise InputError(f"latent_dim and hidden must be positive ints and beta positive, got {latent_dim}, {hidden}, {beta}")
        self.latent_dim = int(latent_dim)
        self.hidden = int(hidden)
        self.beta = float(beta)
        D = 6 * self.num_joints
        self.encoder = _mlp([D, self.hidden, self.hidden, 2 * self.latent_dim])
        self.decoder = _mlp([self.latent_dim, self.hidden, self.hidden, D])

    def _settings(self) -> Dict[str, Any]:
        return {"latent_dim": self.latent_dim, "hidden": self.hidden, "beta": self.beta}

    @classmethod
    def _from_settings(cls, joint_names: Sequence[str], settings: Mapping[str, Any]) -> "VAEPrior":
        return cls(joint_names, latent_dim=int(settings["latent_dim"]), hidden=int(settings["hidden"]), beta=float(settings["beta"]))

    # ------------------------------------------------------------------ maps
    def _matrices(self, poses: torch.Tensor) -> torch.Tensor:
        """Re-centred rotation matrices ``(..., K, 3, 3)`` of BVH-convention poses."""
        self.check_poses(poses)
        return to_matrix(self.recenter(poses))

    def _encode_matrices(self, m: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        h = self.encoder(matrix_to_6d(m).flatten(-2))
        mu, logvar = h.chunk(2, dim=-1)
        return mu, logvar

    def _decode_matrices(self, z: torch.Tensor) -> torch.Tensor:
        out = self.decoder(z).unflatten(-1, (self.num_joints, 6))
        return sixd_to_matrix(out)

    def encode(self, poses: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Posterior ``(mu, logvar)``, each ``(..., latent_dim)``, of poses ``(..., K, 4)``."""
        dtype = next(self.parameters()).dtype
        return self._encode_matrices(self._matrices(poses).to(dtype))

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Poses ``(..., K, 4)`` (unit, ``w >= 0``, BVH convention) of latents ``(..., latent_dim)``."""
        if not isinstance(z, torch.Tensor) or z.dim() < 1 or z.shape[-1] != self.latent_dim:
            shape = tuple(z.shape) if hasattr(z, "shape") else type(z).__name__
            raise InputError(f"latents should have shape (..., {self.latent_dim}), got {shape}")
        return self.uncenter(from_matrix(self._decode_matrices(z)))

    def reconstruction_error(self, poses: torch.Tensor) -> torch.Tensor:
        r"""``(...)`` :math:`\sum_j \lVert R_j(D(\mu)) - R_j\rVert_F^2` at the posterior mean."""
        m = self._matrices(poses).to(next(self.parameters()).dtype)
        mu, _ = self._encode_matrices(m)
        return ((self._decode_matrices(mu) - m) ** 2).sum((-3, -2, -1))

    def cost(self, poses: torch.Tensor) -> torch.Tensor:
        r"""``(...)`` :math:`\frac1\beta\,\mathrm{recon} + \frac12\lVert\mu\rVert^2 \ge 0` (module
        docstring), in ``poses``' dtype; differentiable."""
        m = self._matrices(poses).to(next(self.parameters()).dtype)
        mu, _ = self._encode_matrices(m)
        recon = ((self._decode_matrices(mu) - m) ** 2).sum((-3, -2, -1))
        return (recon / self.beta + 0.5 * (mu * mu).sum(-1)).to(poses.dtype)

    def sample(self, n: int, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise InputError(f"n should be a non-negative int, got {n!r}")
        z = torch.randn(n, self.latent_dim, generator=generator, dtype=next(self.parameters()).dtype)
        with torch.no_grad():
            return self.decode(z).to(torch.float32)


def fit_vae(
    poses: Any,
    settings: Optional[VAESettings] = None,
    *,
    joint_names: Optional[Sequence[str]] = None,
    reference: Optional[torch.Tensor] = None,
    progress: bool = True,
) -> VAEPrior:
    """Train a :class:`VAEPrior` on training poses (module docstring).

    Args:
        poses: a :class:`~nrdf_manifolds.data.PoseSet` or ``(N, K, 4)`` BVH-convention rotations
            (see :func:`~nrdf_manifolds.baselines.base.training_poses`).
        settings: :class:`VAESettings`.
        progress: tqdm bar over the epochs with the current loss.

    Deterministic for a given ``settings.seed`` on a given machine and thread count: the
    weights are initialised under a forked, seeded global RNG, and the batch order and the
    reparameterisation noise come from a seeded generator. Body-train (24k poses, default
    settings) takes about a minute on one core.
    """
    settings = settings or VAESettings()
    local, names, ref = training_poses(poses, joint_names, reference)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(settings.seed)
        prior = VAEPrior(names, latent_dim=settings.latent_dim, hidden=settings.hidden, beta=settings.beta, reference=ref)
    gen = torch.Generator().manual_seed(settings.seed)
    with torch.no_grad():
        data = prior._matrices(local)  # (N, K, 3, 3), fixed: re-centring happens once
    N = data.shape[0]
    steps_per_epoch = math.ceil(N / settings.batch_size)
    total = settings.epochs * steps_per_epoch
    opt = torch.optim.Adam(prior.parameters(), lr=settings.lr)
    history: List[Dict[str, float]] = []
    start = time.perf_counter()
    prior.train()
    step = 0
    with tqdm(range(settings.epochs), desc="training VAE", unit="epoch", disable=not progress, leave=False) as bar:
        for epoch in bar:
            order = torch.randperm(N, generator=gen)
            sums = {"loss": 0.0, "recon": 0.0, "kl": 0.0}
            for s in range(0, N, settings.batch_size):
                lr = settings.min_lr + 0.5 * (settings.lr - settings.min_lr) * (1 + math.cos(math.pi * step / total))
                for group in opt.param_groups:
                    group["lr"] = lr
                m = data[order[s : s + settings.batch_size]]
                mu, logvar = prior._encode_matrices(m)
                z = mu + torch.exp(0.5 * logvar) * torch.randn(mu.shape, generator=gen)
                recon = ((prior._decode_matrices(z) - m) ** 2).sum((-3, -2, -1))
                kl = 0.5 * (mu * mu + logvar.exp() - 1 - logvar).sum(-1)
                loss = (recon + settings.beta * kl).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
                step += 1
                b = m.shape[0]
                sums["loss"] += float(loss.detach()) * b
                sums["recon"] += float(recon.detach().mean()) * b
                sums["kl"] += float(kl.detach().mean()) * b
            row = {k: v / N for k, v in sums.items()}
            row["epoch"] = epoch + 1
            history.append(row)
            bar.set_postfix(loss=f"{row['loss']:.4f}", recon=f"{row['recon']:.4f}", kl=f"{row['kl']:.1f}")
    prior.eval()
    prior.provenance = {
        "fit": {
            "settings": asdict(settings),
            "poses": N,
            "seconds": round(time.perf_counter() - start, 1),
            "final": {k: round(v, 6) for k, v in history[-1].items()},
        },
    }
    return prior
