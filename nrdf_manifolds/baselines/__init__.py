"""Baseline pose priors the paper compares NRDF with (Table 2): a GMM and a VPoser-style VAE.

Both implement :class:`PosePrior`: ``cost(poses) -> (...)`` (differentiable, lower = more
plausible), ``sample(n, generator)``, ``joint_names`` / ``num_joints``, ``save`` / ``load``
(safetensors + JSON, validated, never pickled). The Pose-NDF-style baseline is an
:class:`~nrdf_manifolds.model.NRDF` trained on Pose-NDF's sampler and projected with
``project(..., method="sgd-renorm")`` (``benchmarks/train.py --only posendf-sampler``); it needs
no class here.
"""

from .base import BaselineFileError, PosePrior, load_baseline, training_poses
from .gmm import GMMPrior, GMMSettings, fit_gmm
from .vae import VAEPrior, VAESettings, fit_vae

__all__ = [
    "BaselineFileError",
    "GMMPrior",
    "GMMSettings",
    "PosePrior",
    "VAEPrior",
    "VAESettings",
    "fit_gmm",
    "fit_vae",
    "load_baseline",
    "training_poses",
]
