"""nrdf-manifolds: Neural Riemannian Distance Fields (NRDF, CVPR 2024) for geoopt and pymanopt.

Layers, each depending only on the ones before it:
``math`` (quaternions, sphere geometry, distances) -> ``manifolds`` (geoopt / pymanopt adapters).
"""

from . import math
from ._version import __version__
from .errors import HessianUnavailableError, NRDFError, PoseError
from .manifolds import RGRAD_VARIANTS, ProductQuaternion, ProductQuaternionExact

__all__ = [
    "__version__",
    "math",
    "HessianUnavailableError",
    "NRDFError",
    "PoseError",
    "RGRAD_VARIANTS",
    "ProductQuaternion",
    "ProductQuaternionExact",
]
