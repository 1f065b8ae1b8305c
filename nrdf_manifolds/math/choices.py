"""The pose norms by name, without torch (``nrdf --help`` lists them before importing it)."""

from __future__ import annotations

from typing import Literal, Tuple

__all__ = ["POSE_NORMS", "PoseNorm"]

PoseNorm = Literal["l1", "mean", "l2"]
#: The norms :func:`~nrdf_manifolds.math.distance.reduce_joint_distances` combines joint distances with.
POSE_NORMS: Tuple[str, ...] = ("l1", "mean", "l2")
