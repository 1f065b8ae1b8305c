"""What ``nrdf make-training-set`` writes beside a training set so that ``nrdf train`` needs only
its path: the second-stage set and a validation set on held-out poses.

For ``OUT`` = ``train.npz`` (or ``train.shards``):

- ``train.finetune.npz``: the paper's second stage, normalised N(0, I) poses labelled against the
  training poses (``--sampler gaussian``), :func:`finetune_samples` of them;
- ``train.val.npz``: Alg. 1 samples around held-out poses (seed + 1), labelled against the
  training and held-out poses together (the distance to the data manifold as all the data samples
  it), :func:`val_samples` of them. The held-out poses are a given set (the shipped priors:
  body-val, hand-val) or, without one, :func:`split_held_out`'s share of the pose set's clips,
  which the training samples then leave out.

With the shipped sets and sample counts these are, sample for sample, the sets the shipped priors
were trained and validated with (``tools/build_priors.py``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np

__all__ = ["FINETUNE_SAMPLES", "VAL_FRACTION", "VAL_SAMPLES", "companion_paths", "finetune_samples", "split_held_out", "val_samples"]

#: Most second-stage samples (the shipped priors': 100,000 for 100,000 and 200,000 Alg. 1 ones).
FINETUNE_SAMPLES = 100_000
#: Most validation samples (the shipped body prior's 20,000, a fifth of its 100,000 samples).
VAL_SAMPLES = 20_000
#: Share of a pose set's clips held out for validation when no held-out set is given.
VAL_FRACTION = 0.1
#: Fewest held-out poses worth a validation set (fewer: none is made, and the training says so).
MIN_HELD_OUT = 20


def finetune_samples(samples: int) -> int:
    """Second-stage samples for ``samples`` Alg. 1 ones: as many, at most :data:`FINETUNE_SAMPLES`."""
    return min(int(samples), FINETUNE_SAMPLES)


def val_samples(samples: int) -> int:
    """Validation samples for ``samples`` Alg. 1 ones: a fifth as many, at least 1, at most :data:`VAL_SAMPLES`."""
    return max(1, min(int(samples) // 5, VAL_SAMPLES))


def companion_paths(out: Path) -> Dict[str, Path]:
    """``{"finetune": ..., "val": ...}``: the files beside the training set ``out`` (module docstring)."""
    out = Path(out)
    stem = out.name[: -len(out.suffix)] if out.suffix.lower() in (".npz", ".shards") else out.name
    return {"finetune": out.with_name(f"{stem}.finetune.npz"), "val": out.with_name(f"{stem}.val.npz")}


def split_held_out(clip_ids: np.ndarray, fraction: float = VAL_FRACTION) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """``(train rows, held-out rows)`` of a pose set with per-pose ``clip_ids (N,)``: every
    ``round(1 / fraction)``-th clip held out whole, so that held-out poses are not neighbouring
    frames of training ones; with too few clips for that (or clips of very uneven lengths) the last
    ``fraction`` of every clip's frames. ``None`` when fewer than :data:`MIN_HELD_OUT` poses would be held out or ``fraction`` is 0."""
    clip_ids = np.asarray(clip_ids)
    if fraction <= 0 or len(clip_ids) < 2:
        return None
    clips = np.unique(clip_ids)
    every = max(2, int(round(1 / fraction)))
    held = np.isin(clip_ids, clips[every - 1 :: every])
    if not MIN_HELD_OUT <= held.sum() <= 2 * fraction * len(clip_ids):
        # too few clips, or clips of very different lengths: the last frames of every clip instead
        held = np.zeros(len(clip_ids), dtype=bool)
        for c in clips:
            rows = np.flatnonzero(clip_ids == c)
            held[rows[len(rows) - int(round(len(rows) * fraction)) :]] = True
    if held.sum() < MIN_HELD_OUT or held.all():
        return None
    return np.flatnonzero(~held), np.flatnonzero(held)


def build_training_bundle(
    poses,
    out,
    settings,
    *,
    val_poses=None,
    val_fraction: Optional[float] = None,
    val_count: Optional[int] = None,
    finetune_count: Optional[int] = None,
    progress: bool = True,
    overwrite: bool = False,
    sharded: Optional[bool] = None,
) -> Dict[str, object]:
    """Build the training set ``out`` around ``poses`` (a :class:`~nrdf_manifolds.data.poseset.PoseSet`,
    a path or a shipped set's name) with ``settings`` (:class:`~nrdf_manifolds.labels.training_set.BuildSettings`,
    Alg. 1) and the sets beside it (module docstring): the second stage (``finetune_count`` samples,
    default :func:`finetune_samples`; 0: none) and the validation set (``val_count``, default
    :func:`val_samples`) around ``val_poses`` or, without them, around the clips
    :func:`split_held_out` holds out of ``poses`` (``val_fraction``, default :data:`VAL_FRACTION`; 0: none).

    Returns ``{"train": path, "finetune": path or None, "val": path or None, "held_out": a
    sentence saying which poses the validation set is around (or why there is none)}``.
    """
    from dataclasses import replace

    from ..data.poseset import PoseSet, load_pose_set
    from ..errors import TrainingSetError
    from .training_set import build_training_set

    out = Path(out)
    paths = companion_paths(out)
    fraction = VAL_FRACTION if val_fraction is None else float(val_fraction)
    if not 0 <= fraction < 1:
        raise TrainingSetError(f"val_fraction must be in [0, 1), got {fraction:g}")
    n_ft = finetune_samples(settings.samples) if finetune_count is None else int(finetune_count)
    n_val = val_samples(settings.samples) if val_count is None else int(val_count)
    for name, n in (("finetune_count", n_ft), ("val_count", n_val)):
        if n < 0 or (name == "val_count" and n == 0):
            raise TrainingSetError(f"{name} must be {'>= 0' if name == 'finetune_count' else '>= 1'}, got {n}")
    label_for_val: Union[None, PoseSet, List[Any]]
    train_poses, label_for_val, held = poses, None, None
    if val_poses is not None:
        held = val_poses
        label_for_val = [poses, val_poses]
        note = f"validation samples around the held-out poses {val_poses}"
    elif fraction > 0:
        whole = poses if isinstance(poses, PoseSet) else load_pose_set(poses)
        split = split_held_out(whole.clip_ids, fraction)
        if split is None:
            note = (
                f"no validation set: {len(whole)} poses are too few to hold out {fraction:.0%} of them "
                f"(at least {MIN_HELD_OUT}); pass val_poses="
            )
        else:
            train_poses, held, label_for_val = whole.subset(split[0]), whole.subset(split[1]), whole
            clips, held_clips = np.unique(whole.clip_ids), np.unique(whole.clip_ids[split[1]])
            whole_clips = np.isin(whole.clip_ids[split[0]], held_clips).sum() == 0
            which = f"{len(held_clips)} of {len(clips)} clips" if whole_clips else f"the last {fraction:.0%} of each clip's frames"
            note = (
                f"validation samples around {len(split[1]):,} held-out poses ({which}), "
                f"left out of the training samples ({len(split[0]):,} poses)"
            )
    else:
        note = "no validation set (--val-fraction 0)"
    written: Dict[str, object] = {"train": None, "finetune": None, "val": None, "held_out": note}
    written["train"] = build_training_set(train_poses, out, settings, progress=progress, overwrite=overwrite, sharded=sharded)
    if n_ft:
        gauss = replace(settings, samples=n_ft, sampler="gaussian")
        written["finetune"] = build_training_set(
            train_poses, paths["finetune"], gauss, progress=progress, overwrite=overwrite, sharded=False
        )
    if held is not None:
        val = replace(settings, samples=n_val, seed=settings.seed + 1)
        written["val"] = build_training_set(
            held, paths["val"], val, label_set=label_for_val, progress=progress, overwrite=overwrite, sharded=False
        )
    return written
