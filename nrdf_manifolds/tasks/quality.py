"""How good a trained prior is, in words a user understands: the report ``nrdf train`` prints at
its end and writes to ``quality.json`` beside the checkpoint (the shipped priors' cards carry it).

Measured on the validation set (Alg. 1 noise around poses held out of the training, labelled
against all the data, :mod:`nrdf_manifolds.labels.companions`):

- **distance error on held-out noisy poses**: median ``|f - d|`` (rad, L2 pose norm) and relative to ``d``;
- **how far projection moves clean held-out poses**: :func:`~nrdf_manifolds.optim.project` with
  its defaults on the held-out poses themselves, the L2 pose distance (rad) each moved, and their
  median distance to the nearest training pose before and after (a prior that makes them less
  plausible pulls them away from every pose it was trained on);
- **project() steps on noisy held-out poses**: mean and largest number of steps, and the share
  stopped by the step cap rather than by converging.

:func:`warnings` turns these into plain warnings with what to do (:data:`LIMITS`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Dict, List, Mapping, Union

import torch

from ..files import atomic_path
from ..labels.knn import PoseIndex
from ..labels.training_set import ShardedTrainingSet, load_training_set
from ..math.distance import pose_distance
from ..model.nrdf import NRDF
from ..model.training import evaluate
from ..optim.projection import project

__all__ = ["LIMITS", "QUALITY_FILE", "assess", "report_lines", "save_report", "warnings"]

QUALITY_FILE = "quality.json"

#: Where a prior counts as poor (each a warning): fewer data poses than ``poses``; clean held-out
#: poses moved by a median of more than ``clean_moved`` rad, or moved further from the training
#: poses (median) by more than ``farther`` rad; noisy poses needing more than ``steps`` mean
#: project() steps; a median relative distance error above ``relative_error``. The shipped priors
#: are well inside all of them (their cards).
LIMITS: Mapping[str, float] = {"poses": 2000, "clean_moved": 0.05, "farther": 0.02, "steps": 20, "relative_error": 0.3}

#: Poses each projection check runs on (the first of a fixed, seeded draw).
CHECK_POSES = 500


def _rows(n: int, k: int, seed: int) -> torch.Tensor:
    return torch.randperm(n, generator=torch.Generator().manual_seed(seed))[: min(n, k)]


def assess(
    model: NRDF,
    train_set: Union[str, os.PathLike],
    val_set: Union[str, os.PathLike],
    *,
    poses: int = CHECK_POSES,
    progress: bool = False,
) -> Dict[str, Any]:
    """The quality report (module docstring) of ``model`` trained on ``train_set``, on ``val_set``
    (paths of :func:`~nrdf_manifolds.labels.training_set.load_training_set` sets); ``poses`` caps
    the poses each projection check runs on. Returns a JSON-ready dict; :func:`warnings` reads it."""
    ts, vs = load_training_set(train_set), load_training_set(val_set)
    model = model.eval()
    rows = _rows(len(vs), 20_000, 12345)
    if isinstance(vs, ShardedTrainingSet):  # read just those rows
        vs, rows = vs.subset(rows), torch.arange(rows.numel())
    noisy_all, labels = vs.noisy[rows], vs.labels("l2")[rows].float()
    around = vs.around
    assert around is not None  # both layouts fill it in (with the data poses when the set has no separate centres)
    clean = vs.to_local(around)
    err = evaluate(model, vs.to_local(noisy_all), labels, clean)

    held = clean[_rows(clean.shape[0], poses, 1)]
    moved = project(model, held)
    travel = pose_distance(held, moved.poses.to(held.dtype), "l2")
    index = PoseIndex(ts.to_local(ts.clean), norm="l2")
    # [0]: the distances; query() returns (distances, indices) without return_certified
    before = index.query(held, candidates=200)[0]
    after = index.query(moved.poses.to(held.dtype), candidates=200)[0]
    noisy = vs.to_local(noisy_all[_rows(noisy_all.shape[0], poses, 2)])
    steps = project(model, noisy)
    cap = steps.settings.max_steps
    return {
        "data_poses": int(ts.clean.shape[0]),
        "held_out_poses": int(clean.shape[0]),
        "noisy": {
            "samples": int(labels.numel()),
            "median_abs_error": err["median_abs"],
            "median_rel_error": err["median_rel"],
            "median_distance": err["median_label"],
            "clean_median_f": err["clean_median"],
        },
        "clean_projection": {
            "poses": int(held.shape[0]),
            "moved_median": float(travel.median()),
            "moved_max": float(travel.max()),
            "nearest_training_before": float(before.flatten().median()),
            "nearest_training_after": float(after.flatten().median()),
            "farther_share": float((after.flatten() > before.flatten() + 1e-3).float().mean()),
        },
        "noisy_projection": {
            "poses": int(noisy.shape[0]),
            "steps_mean": float(steps.steps.float().mean()),
            "steps_max": int(steps.steps.max()),
            "at_cap_share": float((steps.steps >= cap).float().mean()),
            "max_steps": int(cap),
        },
        "limits": dict(LIMITS),
    }


def warnings(report: Mapping[str, Any]) -> List[str]:
    """Plain warnings, each with what to do, where ``report`` (:func:`assess`) passes a :data:`LIMITS` line."""
    lim, out = {**LIMITS, **report.get("limits", {})}, []
    more = (
        "nrdf prepare MORE_CLIPS --recenter --out set.npz, then nrdf make-training-set set.npz --samples N --out train.npz "
        "and nrdf train train.npz --out prior"
    )
    n, c, s, e = report["data_poses"], report["clean_projection"], report["noisy_projection"], report["noisy"]
    if n < lim["poses"]:
        out.append(
            f"trained on only {n:,} data poses (fewer than {lim['poses']:,.0f}): the prior knows little more than those poses and "
            f"pulls others toward them; train on more clips of the motions it should accept ({more})"
        )
    if c["moved_median"] > lim["clean_moved"]:
        out.append(
            f"projection moves clean held-out poses a median {c['moved_median']:.3f} rad (more than {lim['clean_moved']:g} rad): "
            "the prior does not accept plausible poses it was not trained on, and denoising will change real motion; "
            f"train on more poses ({more})"
        )
    if c["nearest_training_after"] > c["nearest_training_before"] + lim["farther"]:
        out.append(
            f"projection makes clean held-out poses less plausible: their median distance to the nearest training pose grows "
            f"from {c['nearest_training_before']:.3f} to {c['nearest_training_after']:.3f} rad; train on more poses ({more})"
        )
    if s["steps_mean"] > lim["steps"]:
        out.append(
            f"project() needs a mean {s['steps_mean']:.1f} steps on noisy held-out poses ({s['at_cap_share']:.0%} stopped at the "
            f"{s['max_steps']}-step cap; the shipped priors take 3-5): the field's gradient does not point at the data; "
            "train with the defaults (the second stage needs TRAIN.finetune.npz from nrdf make-training-set) and more --epochs"
        )
    if e["median_rel_error"] > lim["relative_error"]:
        out.append(
            f"the predicted distance of noisy held-out poses is off by a median {e['median_rel_error']:.0%} of the true distance "
            f"(more than {lim['relative_error']:.0%}): train longer (--epochs) or on more samples (make-training-set --samples)"
        )
    return out


def report_lines(report: Mapping[str, Any]) -> List[str]:
    """The report as printed by ``nrdf train``: one line per measurement, then ``warning: ...`` lines."""
    e, c, s = report["noisy"], report["clean_projection"], report["noisy_projection"]
    lines = [
        f"quality on {report['held_out_poses']:,} held-out poses (trained on {report['data_poses']:,}):",
        f"  distance error on noisy held-out poses: median {e['median_abs_error']:.4f} rad, {e['median_rel_error']:.1%} of the true "
        f"distance (median true distance {e['median_distance']:.3f} rad, {e['samples']:,} samples)",
        f"  projection moves clean held-out poses: median {c['moved_median']:.4f} rad, max {c['moved_max']:.3f} rad; their median "
        f"distance to the nearest training pose {c['nearest_training_before']:.3f} rad before, {c['nearest_training_after']:.3f} rad after "
        f"({c['poses']} poses)",
        f"  project() on noisy held-out poses: mean {s['steps_mean']:.1f} steps, max {s['steps_max']}, "
        f"{s['at_cap_share']:.0%} at the {s['max_steps']}-step cap ({s['poses']} poses)",
    ]
    found = warnings(report)
    return lines + ([f"warning: {w}" for w in found] if found else ["  no warnings: the prior passes every check"])


def save_report(report: Mapping[str, Any], folder: Union[str, os.PathLike]) -> Path:
    """Write ``report`` to ``folder/quality.json`` atomically; returns its path."""
    path = Path(folder) / QUALITY_FILE
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps({**report, "warnings": warnings(report)}, indent=1))
    return path
