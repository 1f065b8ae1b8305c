"""The samplers and label norms by name, without torch (``nrdf make-training-set --help`` and
``nrdf train --help`` list them before importing it)."""

from __future__ import annotations

from typing import Tuple

from ..math.choices import POSE_NORMS

__all__ = ["LABEL_NORMS", "SAMPLERS"]

#: The noise samplers of :func:`~nrdf_manifolds.labels.sampling.sample` (its ``METHODS``).
SAMPLERS: Tuple[str, ...] = ("alg1", "posendf", "flow-matching", "gaussian")
#: The label norms of a training set (:attr:`~nrdf_manifolds.model.settings.TrainSettings.norm`): the
#: geodesic pose norms and ``"chord"`` (Euclidean quaternion distance).
LABEL_NORMS: Tuple[str, ...] = POSE_NORMS + ("chord",)
