r"""Fitting a skeleton's motion to observations with a pose prior (paper Sec. 5.3, Eq. 16 with the
data terms Eq. 17 and Eq. 18, Table 4): 2-D keypoints through a camera, 3-D joints, observed
rotations, an optional temporal term, and any prior with a cost, over all frames of a clip at once.

.. math::
    \min_{\theta_{1..T},\, R_{1..T},\, t_{1..T}} \; \sum_t \Big(\sum_o \mathcal L_o(t)
    + \lambda\,\mathcal L_\theta(\theta_t)\Big) + \mu\,\mathcal L_\mathrm{temporal}

* Observation terms :math:`\mathcal L_o` (:mod:`.terms`): :class:`Keypoints2D` (Eq. 18: the
  Geman-McClure error of reprojected joints through a :class:`PinholeCamera`, with confidences and
  joint weights), :class:`Joints3D` (Eq. 17, IK's data term), :class:`Rotations` (denoising).
* :class:`Temporal`: squared joint-position velocity and acceleration across frames.
* The prior, through IK's strategies (:mod:`nrdf_manifolds.tasks.ik.strategies`): an NRDF either
  as the paper's hybrid (each data step followed by an RDFGrad step onto the zero set) or as a
  penalty :math:`\lambda f(\theta)`; a cost prior (GMM, Pose-NDF-style, FM-Dis, GAN-S) as a
  penalty; a VAE through its latent code; or none.
* The root rotation ``R`` and position ``t`` of every frame are either given (held fixed) or
  solved for with the pose.

API: :func:`fit_motion` (:mod:`.solve`), :class:`FitSettings` and :data:`DEFAULT_FIT`,
:class:`FitResult` (:mod:`.result`), the terms and the camera.
"""

from typing import TYPE_CHECKING

from ..._lazy import lazy

if TYPE_CHECKING:  # imported on first use (nrdf_manifolds/_lazy.py)
    from .camera import PinholeCamera
    from .result import FitResult
    from .solve import DEFAULT_FIT, SCHEMES, FitSettings, fit_motion
    from .terms import Joints3D, Keypoints2D, Rotations, Temporal, gmof

__all__ = [
    "DEFAULT_FIT",
    "SCHEMES",
    "FitResult",
    "FitSettings",
    "Joints3D",
    "Keypoints2D",
    "PinholeCamera",
    "Rotations",
    "Temporal",
    "fit_motion",
    "gmof",
]

__getattr__, __dir__ = lazy(__name__, __file__)
