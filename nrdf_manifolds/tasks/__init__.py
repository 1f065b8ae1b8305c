"""Downstream uses of a prior: pose denoising (paper Sec. 5.1), pose generation (Sec. 4.2 /
5.2), inverse kinematics (Sec. 5.3), fitting to observations (2-D keypoints, 3-D joints, whole
motions with a temporal term; Sec. 5.3, Table 4), and the metrics they are measured with.

Tasks build on the model, the projection and the data layers (and may use the baselines as
priors); nothing below them imports them.
"""

from typing import TYPE_CHECKING

from .._lazy import lazy

if TYPE_CHECKING:  # imported on first use (nrdf_manifolds/_lazy.py)
    from .denoising import Denoised, denoise
    from .fit import FitResult, fit_motion
    from .generation import INITS, Generated, generate
    from .ik import IKResult, solve_ik


__all__ = ["Denoised", "FitResult", "INITS", "Generated", "IKResult", "denoise", "fit_motion", "generate", "solve_ik"]

__getattr__, __dir__ = lazy(__name__, __file__)
