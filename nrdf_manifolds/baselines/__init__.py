"""Baseline pose priors the paper compares NRDF with (Tables 1 and 2).

* a GMM and a VPoser-style VAE (:mod:`.gmm`, :mod:`.vae`);
* gradient prediction w/o time and FM-Grad, networks that predict the direction to the data
  (:mod:`.direction`);
* GAN-S, an adversarial prior with a spherical latent (:mod:`.gan`);
* GFPose-Q and GFPose-A, score-based (diffusion) priors on quaternions and on joint positions
  (:mod:`.score`; the SDE in :mod:`.sde`, rotations fitted to positions in :mod:`.rotation_fit`);

All implement :class:`PosePrior`: ``sample(n, generator)``, ``cost(poses) -> (...)`` where the
prior has one (differentiable, lower = more plausible), ``denoise(poses) -> Denoised`` where it
has its own projection, ``joint_names`` / ``num_joints``, ``save`` / ``load``
(safetensors + JSON, validated, never pickled). The Pose-NDF-style baseline is an
:class:`~nrdf_manifolds.model.NRDF` trained on Pose-NDF's sampler and projected with
``project(..., method="sgd-renorm")`` (``benchmarks/train.py --only posendf-sampler``); it needs
no class here.
"""

from typing import TYPE_CHECKING

from .._lazy import lazy

if TYPE_CHECKING:  # imported on first use (nrdf_manifolds/_lazy.py)
    from .base import Denoised, PosePrior, load_baseline, training_poses
    from .direction import DirectionSettings, FlowMatchingPrior, GradientPredictionPrior, fit_flow_matching, fit_gradient_prediction
    from .gan import GANPrior, GANSettings, fit_gan
    from .gmm import GMMPrior, GMMSettings, fit_gmm
    from .score import ScorePrior, ScoreSettings, fit_gfpose_a, fit_gfpose_q, fit_score
    from .vae import VAEPrior, VAESettings, fit_vae


__all__ = [
    "Denoised",
    "DirectionSettings",
    "FlowMatchingPrior",
    "GradientPredictionPrior",
    "GANPrior",
    "GANSettings",
    "GMMPrior",
    "GMMSettings",
    "PosePrior",
    "ScorePrior",
    "ScoreSettings",
    "VAEPrior",
    "VAESettings",
    "fit_flow_matching",
    "fit_gan",
    "fit_gfpose_a",
    "fit_gfpose_q",
    "fit_gmm",
    "fit_gradient_prediction",
    "fit_score",
    "fit_vae",
    "load_baseline",
    "training_poses",
]

__getattr__, __dir__ = lazy(__name__, __file__)
