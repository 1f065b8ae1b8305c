"""Optimisers on the product-quaternion manifold: RDFGrad (paper Eq. 8), its settings and the
stopping rule every projection shares."""

from .rdfgrad import RDFGrad
from .settings import PRESETS, ProjectionSettings, default_settings
from .stopping import still_moving

__all__ = ["RDFGrad", "PRESETS", "ProjectionSettings", "default_settings", "still_moving"]
