"""Denoising a whole clip with the temporal term: the clip's own rotations as the observation
(:class:`~.terms.Rotations`), its root motion held, the temporal term across frames and the prior
(:func:`~.solve.fit_motion`), so that a denoised clip does not jitter where per-frame projection
(:func:`~nrdf_manifolds.optim.project` of every frame on its own) does.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence, cast

from torch import nn

from ...data.bvh import Motion
from ...data.skeleton import Skeleton
from ...errors import PoseError
from .clips import clip_variables
from .result import FitResult
from .solve import FitSettings, fit_motion
from .terms import Rotations

__all__ = ["denoise_motion", "has_positions"]


def has_positions(motion: Motion, model: nn.Module) -> bool:
    """Whether joint positions of ``motion`` can be computed for the temporal term: the model has
    a skeleton and the clip's rest offsets are known (an AMASS clip read without a body model has
    none)."""
    skeleton = getattr(model, "skeleton", None)
    if skeleton is None:
        return False
    rows = [motion.skeleton.index(n) for n in skeleton.names if n in motion.skeleton.names]
    return len(rows) == len(skeleton) and bool(__import__("numpy").isfinite(motion.skeleton.offsets[rows]).all())


def denoise_motion(
    model: nn.Module,
    motion: Motion,
    *,
    strategy: Any = None,
    settings: Optional[FitSettings] = None,
    temporal_weight: Optional[float] = None,
    prior_weight: Optional[float] = None,
    max_steps: Optional[int] = None,
    progress: bool = False,
) -> FitResult:
    """Denoise every frame of ``motion`` together: :func:`~.solve.fit_motion` of the clip's own
    rotations of the prior's joints (the observation and the start), root motion given, with the
    temporal term (``temporal_weight``; ``None``: ``settings``', default :data:`~.solve.DEFAULT_FIT`)
    and the prior (``strategy``, as :func:`~.solve.fit_motion`'s; default ``model`` in the hybrid
    scheme; ``prior_weight`` its weight).

    Returns:
        :class:`~.result.FitResult` on ``model.skeleton``.
    """
    # cast: the model is a prior-protocol module (NRDF, OfficialNRDF); nn.Module types its attributes Tensor | Module
    skeleton = cast(Optional[Skeleton], model.skeleton)
    if skeleton is None:
        raise PoseError("denoise_motion needs the model's skeleton (its checkpoint does not record one)")
    v = clip_variables(motion, skeleton, tuple(cast(Sequence[str], model.joint_names)))
    return fit_motion(
        model,
        [Rotations.of(v.poses)],
        strategy=strategy,
        settings=settings,
        init_rotations=v.poses,
        root_rotations=v.root_rotations,
        root_positions=v.root_positions,
        temporal_weight=temporal_weight,
        prior_weight=prior_weight,
        max_steps=max_steps,
        progress=progress,
    )
