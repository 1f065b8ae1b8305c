r"""The classic Gaussian-mixture pose prior (Bogo et al., SMPLify, ECCV 2016; paper Table 2 "GMM").

Features: each joint's re-centred rotation :math:`q'_j = \bar r_j \otimes q_j` (``w >= 0``) as a
rotation vector :math:`\omega_j = 2 \log q'_j \in \mathbb R^3` (angle times axis, ``|omega| <=
pi``), concatenated into :math:`x \in \mathbb R^{3K}`. Re-centring (:math:`r_j` the per-joint
Karcher mean of the training poses) puts the data near :math:`\omega = 0`, far from the
:math:`|\omega| = \pi` cut locus where rotation vectors jump.

Fit: scikit-learn's ``GaussianMixture`` (full covariances, ``n_components`` = 8 by default,
k-means initialisation, ``random_state = seed``; ``reg_covar`` = 1e-4 rad² added to every
covariance's diagonal, a 0.01 rad standard-deviation floor for joints that barely move, which
keeps the cost's curvature bounded).

Cost: the negative log-likelihood in nats,
:math:`-\log \sum_c \pi_c\, \mathcal N(x; \mu_c, \Sigma_c)`, computed in torch (float64, by a
log-sum-exp over Cholesky-whitened residuals), differentiable in the poses. It is a log-density
in 3K dimensions, so it can be negative (plausible poses have a high density). SMPLify uses the
min over components of the Mahalanobis term instead; the mixture likelihood is the smooth
version and what "GMM prior" means in the paper's comparison.

Sampling: a component by its weight, :math:`x = \mu_c + L_c z` (:math:`\Sigma_c = L_c L_c^\top`,
:math:`z \sim \mathcal N(0, I)`), in torch with the caller's generator, then
:math:`q_j = r_j \otimes \exp(\omega_j / 2)`.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any, Dict, Mapping, Optional, Sequence

import numpy as np
import torch

from ..errors import BaselineFileError, InputError
from ..math.quaternion import qexp, qlog
from .base import PosePrior, training_poses

__all__ = ["GMMSettings", "GMMPrior", "fit_gmm", "rotation_vectors"]


@dataclass(frozen=True)
class GMMSettings:
    """Hyper-parameters of :func:`fit_gmm` (module docstring)."""

    n_components: int = 8
    reg_covar: float = 1e-4
    max_iter: int = 200
    n_init: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.n_components < 1 or self.max_iter < 1 or self.n_init < 1:
            raise InputError(f"n_components, max_iter and n_init must be positive, got {self}")
        if not self.reg_covar > 0:
            raise InputError(f"reg_covar must be positive, got {self.reg_covar}")


def rotation_vectors(centred: torch.Tensor) -> torch.Tensor:
    r"""Rotation vectors ``(..., K, 3)`` :math:`2 \log q` of unit quaternions ``(..., K, 4)``
    taken with ``w >= 0`` (angle in ``[0, pi]`` times the unit axis)."""
    return 2 * qlog(centred)[..., 1:]


class GMMPrior(PosePrior):
    """Gaussian mixture over re-centred rotation vectors (module docstring).

    Attributes (buffers, float64): ``weights (C,)``, ``means (C, 3K)``, ``covariances
    (C, 3K, 3K)``; ``reference (K, 4)``.
    """

    FORMAT = "nrdf_manifolds.GMMPrior"
    weights: torch.Tensor  # buffers, registered in __init__
    means: torch.Tensor
    covariances: torch.Tensor

    def __init__(self, joint_names: Sequence[str], n_components: int = 8, reference: Optional[torch.Tensor] = None) -> None:
        super().__init__(joint_names, reference)
        C, D = int(n_components), 3 * self.num_joints
        if C < 1:
            raise InputError(f"n_components must be positive, got {n_components}")
        self.register_buffer("weights", torch.full((C,), 1.0 / C, dtype=torch.float64))
        self.register_buffer("means", torch.zeros(C, D, dtype=torch.float64))
        self.register_buffer("covariances", torch.eye(D, dtype=torch.float64).repeat(C, 1, 1))
        self._chol: Optional[torch.Tensor] = None

    @property
    def n_components(self) -> int:
        return int(self.weights.shape[0])

    def _settings(self) -> Dict[str, Any]:
        return {"n_components": self.n_components}

    @classmethod
    def _from_settings(cls, joint_names: Sequence[str], settings: Mapping[str, Any]) -> "GMMPrior":
        return cls(joint_names, n_components=int(settings["n_components"]))

    def _validate_state(self, path) -> None:
        w = self.weights
        if bool((w < 0).any()) or abs(float(w.sum()) - 1) > 1e-6:
            raise BaselineFileError(f"{path}: mixture weights must be non-negative and sum to 1 (sum {float(w.sum()):.6g})")
        _, info = torch.linalg.cholesky_ex(self.covariances)
        if bool((info != 0).any()):
            raise BaselineFileError(f"{path}: covariances of components {info.nonzero().flatten().tolist()} are not positive definite")

    def set_parameters(self, weights: torch.Tensor, means: torch.Tensor, covariances: torch.Tensor) -> None:
        """Replace the mixture (float64 copies); the shapes must match this prior."""
        for name, value in (("weights", weights), ("means", means), ("covariances", covariances)):
            value = torch.as_tensor(np.asarray(value) if not isinstance(value, torch.Tensor) else value, dtype=torch.float64)
            if value.shape != getattr(self, name).shape:
                raise InputError(f"{name} should have shape {tuple(getattr(self, name).shape)}, got {tuple(value.shape)}")
            getattr(self, name).copy_(value)
        self._chol = None

    def _cholesky(self) -> torch.Tensor:
        # Cached: the factorisation of 8 covariances of 60 x 60 is cheap but would otherwise be
        # repeated at every step of an optimisation. Invalidated by set_parameters/load_state_dict.
        if self._chol is None or self._chol.shape != self.covariances.shape:
            self._chol = torch.linalg.cholesky(self.covariances)
        return self._chol

    def _load_from_state_dict(self, *args: Any, **kwargs: Any) -> None:
        self._chol = None
        super()._load_from_state_dict(*args, **kwargs)

    def features(self, poses: torch.Tensor) -> torch.Tensor:
        """``(..., 3K)`` rotation vectors of the re-centred poses."""
        self.check_poses(poses)
        return rotation_vectors(self.recenter(poses)).flatten(-2)

    def log_likelihood(self, poses: torch.Tensor) -> torch.Tensor:
        """``(...)`` log density of the mixture at the poses' features (float64)."""
        x = self.features(poses).to(torch.float64)
        L = self._cholesky()  # (C, D, D)
        diff = x[..., None, :] - self.means  # (..., C, D)
        flat = diff.reshape(-1, *diff.shape[-2:]).transpose(0, 1)  # (C, B, D)
        white = torch.linalg.solve_triangular(L, flat.transpose(1, 2), upper=False)  # (C, D, B)
        maha = (white * white).sum(1).transpose(0, 1).reshape(diff.shape[:-1])  # (..., C)
        D = self.means.shape[1]
        log_det = 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)  # (C,)
        log_comp = torch.log(self.weights) - 0.5 * (D * math.log(2 * math.pi) + log_det + maha)
        return torch.logsumexp(log_comp, dim=-1)

    def cost(self, poses: torch.Tensor) -> torch.Tensor:
        """Negative log-likelihood ``(...)`` in nats, in ``poses``' dtype (may be negative)."""
        return (-self.log_likelihood(poses)).to(poses.dtype)

    def sample(self, n: int, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise InputError(f"n should be a non-negative int, got {n!r}")
        comp = torch.multinomial(self.weights, n, replacement=True, generator=generator) if n else torch.zeros(0, dtype=torch.long)
        z = torch.randn(n, self.means.shape[1], generator=generator, dtype=torch.float64)
        x = self.means[comp] + torch.einsum("nij,nj->ni", self._cholesky()[comp], z)
        centred = qexp(x.reshape(n, self.num_joints, 3) / 2).to(torch.float32)
        return self.uncenter(centred)


def fit_gmm(
    poses: Any,
    settings: Optional[GMMSettings] = None,
    *,
    joint_names: Optional[Sequence[str]] = None,
    reference: Optional[torch.Tensor] = None,
) -> GMMPrior:
    """Fit a :class:`GMMPrior` to training poses.

    Args:
        poses: a :class:`~nrdf_manifolds.data.PoseSet` or ``(N, K, 4)`` BVH-convention rotations
            (see :func:`~nrdf_manifolds.baselines.base.training_poses`).
        settings: :class:`GMMSettings` (default: 8 components, full covariances, seed 0).
        joint_names, reference: see :func:`~nrdf_manifolds.baselines.base.training_poses`.

    Deterministic for a given seed (scikit-learn's k-means initialisation is seeded).
    """
    from sklearn.mixture import GaussianMixture

    settings = settings or GMMSettings()
    local, names, ref = training_poses(poses, joint_names, reference)
    prior = GMMPrior(names, settings.n_components, reference=ref)
    x = prior.features(local).to(torch.float64).numpy()
    if x.shape[0] < settings.n_components:
        raise InputError(f"{x.shape[0]} poses cannot fit {settings.n_components} components")
    start = time.perf_counter()
    gm = GaussianMixture(
        n_components=settings.n_components,
        covariance_type="full",
        reg_covar=settings.reg_covar,
        max_iter=settings.max_iter,
        n_init=settings.n_init,
        random_state=settings.seed,
    ).fit(x)
    prior.set_parameters(gm.weights_ / gm.weights_.sum(), gm.means_, gm.covariances_)
    prior.provenance = {
        "fit": {
            "settings": asdict(settings),
            "poses": int(x.shape[0]),
            "converged": bool(gm.converged_),
            "iterations": int(gm.n_iter_),
            "seconds": round(time.perf_counter() - start, 2),
        },
    }
    return prior.eval()
