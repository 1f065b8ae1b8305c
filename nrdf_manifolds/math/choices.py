"""The pose norms by name, without torch (``nrdf --help`` lists them before importing it)."""

from __future__ import annotations

from typing import Literal, Tuple

__all__ = ["DEFAULT_NORM", "POSE_NORMS", "PoseNorm"]

PoseNorm = Literal["l1", "mean", "l2"]
#: The norms :func:`~nrdf_manifolds.math.distance.reduce_joint_distances` combines joint distances with.
POSE_NORMS: Tuple[str, ...] = ("l1", "mean", "l2")
#: The pose norm of nearest-neighbour labels when none is named (:class:`~nrdf_manifolds.labels.knn.PoseIndex`,
#: :func:`~nrdf_manifolds.labels.knn.exact_search`, the training-set build): the Riemannian L2, the
#: shipped priors' labels and the only one the pruned re-rank's bound prunes for.
DEFAULT_NORM: PoseNorm = "l2"
