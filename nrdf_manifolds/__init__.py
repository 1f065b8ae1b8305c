"""nrdf-manifolds: Neural Riemannian Distance Fields (NRDF, CVPR 2024) for geoopt and pymanopt.

Layers, each depending only on the ones before it:
``math`` (quaternions, sphere geometry, distances) -> ``data`` (BVH, skeletons, pose sets) and
``manifolds`` (geoopt / pymanopt adapters) -> ``optim`` (RDFGrad) -> ``sampling`` / ``knn`` /
``training_data`` / ``model`` / ``train`` / ``baselines`` -> ``project`` / ``metrics`` ->
``tasks`` (generation, IK) -> ``cli``.
"""

from . import data, math
from ._version import __version__
from .data import Motion, PoseSet, Skeleton, load_bvh, write_bvh
from .errors import BvhError, HessianUnavailableError, NRDFError, PoseError, PoseSetError
from .manifolds import RGRAD_VARIANTS, ProductQuaternion, ProductQuaternionExact
from .model import NRDF
from .optim import ProjectionSettings, RDFGrad
from .optim.projection import project
from .tasks import generate, solve_ik

__all__ = [
    "__version__",
    "data",
    "math",
    "BvhError",
    "HessianUnavailableError",
    "Motion",
    "NRDF",
    "RDFGrad",
    "ProjectionSettings",
    "PoseSet",
    "PoseSetError",
    "Skeleton",
    "load_bvh",
    "project",
    "generate",
    "solve_ik",
    "write_bvh",
    "NRDFError",
    "PoseError",
    "RGRAD_VARIANTS",
    "ProductQuaternion",
    "ProductQuaternionExact",
]
