"""The field measurements several benchmarks share: a prior's gradient against exact distance fields
(in distribution, on held-out poses, a step away) and its denoising of held-out noisy poses.

``field_gradient`` reports them for the shipped priors and any checkpoint; ``mirror`` and
``recipe_variants`` compare trained body models with :func:`measure_body_model` (cached per weights).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, Optional

import torch

from benchmarks import _provenance
from benchmarks.common import SETS, agreement_row, clean_poses, labelled_set
from nrdf_manifolds import PoseSet
from nrdf_manifolds.files import atomic_path, json_safe
from nrdf_manifolds.labels.knn import PoseIndex
from nrdf_manifolds.labels.training_set import TrainingSet
from nrdf_manifolds.math import pose_distance, pose_distance_gradient
from nrdf_manifolds.math.sphere import project_tangent, sphere_exp
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.checkpoint import read_config
from nrdf_manifolds.model.diagnostics import compare_gradients, gradient_agreement
from nrdf_manifolds.optim.projection import project
from nrdf_manifolds.tasks.metrics import mpjpe, positions_cm

__all__ = ["ROUGHNESS_STEP", "denoising", "measure", "measure_body_model"]

#: How far (rad, L2) the roughness row moves each pose.
ROUGHNESS_STEP = 0.1


def _nearest(ts: TrainingSet) -> torch.Tensor:
    return ts.to_local(ts.clean[ts.nearest.long()])


def measure(
    prior: str, work: Path, samples: int, candidates: int, model_path: Optional[Path] = None, denoise_n: int = 256
) -> Dict[str, Any]:
    spec = SETS[prior]
    model = NRDF.from_pretrained(prior) if model_path is None else NRDF.load(model_path)
    train_poses = PoseSet.from_asset(spec["train"])
    model.check_joints(train_poses.joint_names, f"the {prior} pose sets")
    skeleton = train_poses.skeleton
    out: Dict[str, Any] = {}
    denoised: Dict[str, Any] = {}
    train_name = spec["train"]

    def field_values(x: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return torch.cat([model(x[i : i + 8192]) for i in range(0, x.shape[0], 8192)])

    own = labelled_set(work, f"{prior}-in-distribution", train_name, [train_name], samples, 2, candidates)
    x = own.to_local(own.noisy)
    d = own.labels("l2")
    # How fast the exact field turns: its gradient 0.1 rad away (a random tangent direction, the
    # nearest training pose searched again there) against its gradient here. Near 1, the field
    # turns slowly at that scale and a smooth network can follow it.
    # (In the stored, re-centred frame: distances and cosines are the same in both.)
    g = torch.Generator().manual_seed(0)
    here, here_nearest = own.noisy, own.clean[own.nearest.long()]
    v = project_tangent(here, torch.randn(here.shape, generator=g, dtype=here.dtype))
    moved = sphere_exp(here, ROUGHNESS_STEP * v / torch.linalg.vector_norm(v, dim=(-2, -1), keepdim=True))
    _, moved_index = PoseIndex(own.clean, norm="l2").query(moved, k=1, candidates=candidates)
    moved_nearest = own.clean[moved_index[:, 0]]
    out["in distribution"] = {
        "prior vs training poses' field": agreement_row(gradient_agreement(model, x, _nearest(own)), field_values(x), d, d),
        f"training poses' exact field {ROUGHNESS_STEP:g} rad away vs training poses' field": agreement_row(
            compare_gradients(pose_distance_gradient(moved, moved_nearest), pose_distance_gradient(here, here_nearest), d),
            pose_distance(moved, moved_nearest),
            d,
            d,
        ),
    }
    for held, others in spec["held_out"].items():
        union = labelled_set(work, f"{held}-all", held, [train_name, *others], samples, 1, candidates)
        strict = labelled_set(work, f"{held}-train", held, [train_name], samples, 1, candidates)
        if not torch.equal(union.noisy, strict.noisy):
            raise SystemExit(f"{held}: the two labellings drew different noisy poses (same seed expected)")
        x = union.to_local(union.noisy)
        d_all, d_train = union.labels("l2"), strict.labels("l2")
        near_all, near_train = _nearest(union), _nearest(strict)
        f = field_values(x)
        rows = {
            "prior vs all data's field": agreement_row(gradient_agreement(model, x, near_all), f, d_all, d_all),
            "prior vs training poses' field": agreement_row(gradient_agreement(model, x, near_train), f, d_train, d_all),
            "training poses' exact field vs all data's": agreement_row(
                compare_gradients(pose_distance_gradient(x, near_train), pose_distance_gradient(x, near_all), d_all), d_train, d_all, d_all
            ),
        }
        out[held] = rows
        denoised[held] = denoising(model, union, skeleton, denoise_n)
    return {"agreement": out, "denoising": denoised}


def denoising(model: NRDF, ts: TrainingSet, skeleton, n: int) -> Dict[str, float]:
    """``project(model, noisy)`` with the library's defaults on the first ``n`` noisy poses: mean
    steps, share stopped before the cap, and the joint error (cm, root at the origin) to the
    held-out pose each was drawn around, the pose denoising should give back."""
    x = ts.to_local(ts.noisy[:n])
    source = ts.to_local(ts.around[ts.source[:n].long()])
    res = project(model, x)

    def cm(poses: torch.Tensor) -> float:
        names = model.joint_names
        return float(mpjpe(positions_cm(skeleton, names, poses.double()), positions_cm(skeleton, names, source.double())).mean())

    return {
        "n": int(x.shape[0]),
        "steps": float(res.steps.double().mean()),
        "stopped": float((res.steps < res.settings.max_steps).double().mean()),
        "source_cm": cm(res.poses),
        "noisy_source_cm": cm(x),
    }


def measure_body_model(model: Path, work: Path, samples: int) -> Dict[str, Any]:
    """:func:`measure` of a body model on body-val and body-test (its sets cached in
    ``work / "field"``), with :func:`clean_poses` under ``"clean"``. Kept in
    ``work / "measured"`` under the model's weights digest, ``samples`` and the commit of the code that
    measured it, and read back from there; a run from a dirty tree neither reads nor keeps one."""
    commit = _provenance.clean_commit()
    cached = work / "measured" / f"{model.name}-{read_config(model)['weights_sha256'][:16]}-n{samples}-{(commit or 'dirty')[:12]}.json"
    if commit and cached.is_file():
        return json.loads(cached.read_text())
    (work / "field").mkdir(parents=True, exist_ok=True)
    measured = measure("body", work / "field", samples, 1000, model)
    measured["clean"] = clean_poses(model)
    measured = json.loads(json.dumps(json_safe(measured), allow_nan=False))
    if commit:
        cached.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(cached) as tmp:
            tmp.write_text(json.dumps(measured))
    return measured
