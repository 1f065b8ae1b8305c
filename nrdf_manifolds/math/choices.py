"""The pose norms by name, without torch (``nrdf --help`` lists them before importing it)."""

from __future__ import annotations

from typing import Literal, Tuple

__all__ = ["DEFAULT_POSE_NORM", "POSE_NORMS", "PoseNorm"]

PoseNorm = Literal["l1", "mean", "l2"]
#: The norms :func:`~nrdf_manifolds.math.distance.reduce_joint_distances` combines joint distances with.
POSE_NORMS: Tuple[str, ...] = ("l1", "mean", "l2")
#: The pose norm every layer uses unless told otherwise (training sets' nearest poses and labels,
#: the training label): L2, the Riemannian distance on the product manifold, whose gradient has
#: unit norm (docs/deviations.md, "The label norm decides whether RDFGrad works").
DEFAULT_POSE_NORM: str = "l2"
