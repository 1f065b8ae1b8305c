"""Training data for a distance field: noisy poses around the data (the paper's Alg. 1 and the
baselines' samplers), their nearest data poses (FAISS with exact geodesic re-ranking), and the
labelled training sets built from both (Eq. 15).

Depends on ``math`` and ``data`` only; the model layer reads what it writes.
"""

from typing import TYPE_CHECKING

from .._lazy import lazy

if TYPE_CHECKING:  # imported on first use (nrdf_manifolds/_lazy.py)
    from .knn import IndexSettings, PoseIndex, exact_search
    from .sampling import Samples, sample
    from .training_set import BuildSettings, ShardedTrainingSet, TrainingSet, build_training_set, load_training_set


__all__ = [
    "BuildSettings",
    "IndexSettings",
    "PoseIndex",
    "Samples",
    "ShardedTrainingSet",
    "TrainingSet",
    "build_training_set",
    "exact_search",
    "load_training_set",
    "sample",
]

__getattr__, __dir__ = lazy(__name__, __file__)
