"""nrdf-manifolds: Neural Riemannian Distance Fields (NRDF, CVPR 2024) for geoopt and pymanopt.

Layers, each importing only from the ones before it (``tests/test_layers.py`` holds the rule):
``math`` (quaternions, sphere geometry, distances) -> ``manifolds`` (geoopt / pymanopt adapters)
-> ``data`` (BVH, AMASS, skeletons, pose sets) -> ``viz`` (figures) -> ``labels`` (Alg. 1 sampling,
nearest neighbours, training sets) -> ``model`` (the network, checkpoints, training) -> ``optim``
(RDFGrad, the projection driver) -> ``baselines`` -> ``tasks`` (denoising, generation, IK,
metrics) -> ``cli``. Beneath them all: ``errors``, ``checks``, ``files`` and ``_lazy`` (each package's
public names are imported on first use, so that ``import nrdf_manifolds`` and ``nrdf --help`` cost no torch).
"""

from typing import TYPE_CHECKING

from ._lazy import lazy
from ._version import __version__
from .checks import check_poses
from .errors import (  # the whole hierarchy, exported here once (nrdf_manifolds/errors.py)
    AmassError,
    BaselineFileError,
    BvhError,
    CheckpointError,
    FaissGpuError,
    FileFormatError,
    HessianUnavailableError,
    IndexFileError,
    InputError,
    InputTypeError,
    KeypointsError,
    NRDFError,
    OutputPathError,
    PoseError,
    PoseSetError,
    RunError,
    SettingError,
    TrainingError,
    TrainingSetError,
)

if TYPE_CHECKING:  # imported on first use (nrdf_manifolds/_lazy.py)
    from . import data, math
    from .data import Motion, PoseSet, Skeleton, load_amass, load_bvh, write_amass, write_bvh
    from .manifolds import RGRAD_VARIANTS, ProductQuaternion, ProductQuaternionExact
    from .model import NRDF, load_prior
    from .optim import ProjectionSettings, RDFGrad, project
    from .tasks import denoise, fit_motion, generate, solve_ik


__all__ = [
    "__version__",
    "data",
    "math",
    "Motion",
    "NRDF",
    "RDFGrad",
    "ProjectionSettings",
    "PoseSet",
    "Skeleton",
    "load_amass",
    "load_bvh",
    "project",
    "denoise",
    "fit_motion",
    "load_prior",
    "generate",
    "solve_ik",
    "write_amass",
    "write_bvh",
    "check_poses",
    "NRDFError",
    "InputError",
    "InputTypeError",
    "PoseError",
    "SettingError",
    "TrainingError",
    "OutputPathError",
    "FileFormatError",
    "BvhError",
    "AmassError",
    "PoseSetError",
    "KeypointsError",
    "TrainingSetError",
    "IndexFileError",
    "CheckpointError",
    "BaselineFileError",
    "RunError",
    "FaissGpuError",
    "HessianUnavailableError",
    "RGRAD_VARIANTS",
    "ProductQuaternion",
    "ProductQuaternionExact",
]

__getattr__, __dir__ = lazy(__name__, __file__)
