"""Optimisers on the product-quaternion manifold: RDFGrad (paper Eq. 8), its settings, the
stopping rule every projection shares, and the projection driver that runs RDFGrad and the
baselines (Euclidean SGD + renormalisation, geoopt's and pymanopt's solvers) on a field, and the
result of a denoising (:class:`Denoised`, shared by the tasks and the baseline priors)."""

from typing import TYPE_CHECKING

from .._lazy import lazy

if TYPE_CHECKING:  # imported on first use (nrdf_manifolds/_lazy.py)
    from .denoised import Denoised
    from .projection import METHODS, Projection, project, projection_settings
    from .rdfgrad import RDFGrad
    from .settings import PRESETS, ProjectionSettings, default_settings
    from .stopping import still_moving


__all__ = [
    "METHODS",
    "PRESETS",
    "Denoised",
    "Projection",
    "ProjectionSettings",
    "RDFGrad",
    "default_settings",
    "project",
    "projection_settings",
    "still_moving",
]

__getattr__, __dir__ = lazy(__name__, __file__)
