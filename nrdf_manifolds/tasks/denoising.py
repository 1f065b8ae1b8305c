"""Pose denoising (paper Sec. 5.1, Table 1): project every pose of a clip or a pose set onto a
prior's zero set and give the input back with those poses replaced.

:func:`denoise` takes a BVH clip (:class:`~nrdf_manifolds.data.Motion`; an AMASS clip,
:class:`~nrdf_manifolds.data.AmassMotion`, too, for a prior of SMPL joints), a pose set
(:class:`~nrdf_manifolds.data.PoseSet`), a tensor of poses or a path to either file, and a
prior (a shipped name, a checkpoint folder or an :class:`~nrdf_manifolds.model.NRDF`). The
prior's joints are taken from the input in the prior's order, projected in batches with
:func:`~nrdf_manifolds.optim.project` (the library's default settings unless told otherwise),
and put back in the input's own frame: into a copy of the clip (root motion and other joints
untouched), or into a copy of the pose set in its stored (re-centred) frame.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import Any, Optional, Union

import torch
from tqdm import tqdm

from ..checks import check_finite, check_poses
from ..data.amass import is_amass_file, load_amass
from ..data.bvh import Motion, check_rotation_channels, load_bvh
from ..data.poseset import PoseSet
from ..errors import InputError, SettingError, missing_joints
from ..labels.sampling import sample
from ..model.nrdf import NRDF, load_prior
from ..model.official import OfficialNRDF
from ..optim.denoised import Denoised, check_output
from ..optim.projection import project, projection_settings
from ..optim.settings import ProjectionSettings, resolve_settings

__all__ = ["Denoised", "PYMANOPT_BATCH", "check_output", "denoise"]

Source = Union[Motion, PoseSet, torch.Tensor, str, os.PathLike]

#: Poses per projection call for the pymanopt methods, which solve one problem per pose: the
#: progress bar then moves every few poses rather than once per batch.
PYMANOPT_BATCH = 8


def _read(source: Source) -> Union[Motion, PoseSet, torch.Tensor]:
    if isinstance(source, (Motion, PoseSet, torch.Tensor)):
        return source
    path = Path(source)
    if not path.is_file():
        raise InputError(f"{path}: {'not a regular file' if path.exists() else 'no such input file'}")
    if path.suffix.lower() == ".bvh":
        return load_bvh(path)
    if path.suffix.lower() == ".npz":
        # Both are .npz: an AMASS clip has a `poses` array, a pose set has `quaternions`.
        return load_amass(path) if is_amass_file(path) else PoseSet.load(path)
    raise InputError(f"{path}: denoise reads a BVH clip (.bvh) or a pose set (.npz), or an AMASS clip (.npz)")


def _poses_of(data: Union[Motion, PoseSet, torch.Tensor], model: NRDF, what: str) -> torch.Tensor:
    if isinstance(data, torch.Tensor):
        check_poses(data, model.num_joints, name="source", ndim=3, finite=False, unit=False)
        return data
    if isinstance(data, Motion):
        missing = [n for n in model.joint_names if n not in data.skeleton.names]
        if missing:
            raise InputError(f"{what}: the skeleton {missing_joints(missing, len(model.joint_names))}")
        check_rotation_channels(data, model.joint_names)  # before the projection, not after it
    else:
        model.check_joints(data.joint_names, what=what)
    return model.select(data)


def denoise(
    source: Source,
    model: Union[str, os.PathLike, NRDF] = "body",
    *,
    method: str = "rdfgrad",
    settings: Union[None, str, ProjectionSettings] = None,
    batch_size: int = 1024,
    temporal: Optional[float] = None,
    progress: bool = False,
    add_noise: Optional[float] = None,
    seed: int = 0,
    **overrides: Any,
) -> Denoised:
    """Project every pose of ``source`` onto ``model``'s zero set.

    Args:
        source: a :class:`Motion` (BVH clip; it must have the prior's joints, each with three
            rotation channels), a :class:`PoseSet` with exactly the prior's joints, a tensor
            ``(N, K, 4)`` of the prior's joints in the BVH rest-frame convention, or the path of
            a ``.bvh`` / ``.npz`` file.
        model: the prior: a shipped prior's name (``"body"``, ``"hand"``), a checkpoint folder,
            ``"official:FOLDER"`` (:func:`~nrdf_manifolds.model.load_prior`) or a model.
        method, settings, **overrides: the projection, as for :func:`~nrdf_manifolds.optim.project`
            (``settings``: a :class:`~nrdf_manifolds.optim.settings.ProjectionSettings` or a
            preset name, ``None``: the library's defaults; ``overrides``: single settings by name,
            ``lr``, ``step_rule``, ``max_steps``, ``keep_best``...), resolved once by
            :func:`~nrdf_manifolds.optim.projection.projection_settings`.
        batch_size: poses per projection call (bounds memory; the pymanopt methods, one problem
            per pose, use at most :data:`PYMANOPT_BATCH`).
        temporal: weight of the temporal term for a clip (BVH or AMASS with a body model): the
            clip's frames are denoised together (:func:`~nrdf_manifolds.tasks.fit.denoise_motion`)
            so that the result does not jitter; ``None`` (default): the measured-best weight
            (:data:`~nrdf_manifolds.tasks.fit.DEFAULT_FIT`) for such clips, 0 for a pose set, a
            tensor or a clip without joint positions, and 0 when ``method``, ``settings`` or a
            projection option is given (they configure per-pose projection); 0: every pose projected on its own.
        progress: a progress bar counting poses (iterations with the temporal term).
        add_noise: first move every pose by Alg. 1 noise (a random tangent direction, a
            half-normal distance of this scale in rad; :func:`~nrdf_manifolds.labels.sampling.sample`),
            drawn from ``seed``: to try a prior on clean data. The output holds the denoised noisy poses.

    Returns:
        :class:`Denoised`; an input without poses raises :class:`~nrdf_manifolds.errors.NRDFError`.
    """
    check_finite("batch_size", batch_size, 1, 1_000_000, integer=True)
    what = str(source) if isinstance(source, (str, os.PathLike)) else type(source).__name__
    data = _read(source)
    # Checked before any work: a bad option must not surface after the input is read.
    used = projection_settings(method, settings, **overrides)
    overrides = {k: v for k, v in overrides.items() if v is not None}
    model = model if isinstance(model, (NRDF, OfficialNRDF)) else load_prior(model)
    poses = _poses_of(data, model, what)
    if poses.shape[0] == 0:
        raise InputError(f"{what}: no poses to denoise")
    clean = None
    if add_noise is not None:
        check_finite("add_noise", add_noise, 0, 10, lo_open=True)
        check_finite("seed", seed, 0, 2**62, integer=True)
        clean, n = poses, poses.shape[0]
        poses = sample(
            clean, n, method="alg1", generator=torch.Generator().manual_seed(int(seed)), sources=torch.arange(n), sigma=float(add_noise)
        ).poses.to(clean.dtype)
    options = {**({"settings": settings} if settings is not None else {}), **overrides}
    per_pose = method != "rdfgrad" or bool(options)  # projection options given: the user asks for per-pose projection
    weight = _temporal_weight(0.0 if temporal is None and per_pose else temporal, data, model, what)
    if weight > 0:
        if method != "rdfgrad" or options:
            raise SettingError(
                f"temporal={weight:g} denoises the clip as a whole with RDFGrad; method and the projection options "
                f"({', '.join(sorted(options)) or method}) apply to per-pose projection: pass temporal=0 with them"
            )
        assert isinstance(data, Motion)  # _temporal_weight gives a weight > 0 to a clip only
        return _denoise_temporal(data, model, poses, clean, weight, progress)
    size = min(batch_size, PYMANOPT_BATCH) if method.startswith("pymanopt") else batch_size
    out, before, after, steps, history = [], [], [], [], []
    # mininterval 0: every finished batch is drawn (a batch takes far longer than a redraw)
    with tqdm(total=poses.shape[0], desc="denoising", unit="pose", disable=not progress, leave=False, mininterval=0) as bar:
        for start in range(0, poses.shape[0], size):
            batch = poses[start : start + size]
            with torch.no_grad():
                before.append(model(batch))
            result = project(model, batch, method=method, settings=settings, **overrides)
            out.append(result.poses.float())
            after.append(result.distances.float())
            steps.append(result.steps)
            history.append(result.history.float())
            bar.update(batch.shape[0])
    projected = torch.cat(out)
    if isinstance(data, Motion):
        output: Union[Motion, PoseSet, torch.Tensor] = data.with_rotations(projected, list(model.joint_names))
    elif isinstance(data, PoseSet):
        output = replace(data, quaternions=data.to_stored(projected))
    else:
        output = projected
    return Denoised(
        projected,
        torch.cat(steps),
        _stack_histories(history),
        method,
        used.max_steps,
        settings=used,
        distances_before=torch.cat(before),
        distances=torch.cat(after),
        output=output,
        joint_names=tuple(model.joint_names),
        inputs=poses,
        clean=clean,
    )


def _temporal_weight(temporal: Optional[float], data: Union[Motion, PoseSet, torch.Tensor], model: NRDF, what: str) -> float:
    """The temporal weight to use: ``temporal``, or the default for a clip with joint positions (else 0)."""
    from .fit import DEFAULT_FIT
    from .fit.motion import has_positions

    clip = isinstance(data, Motion) and has_positions(data, model)
    if temporal is None:
        return float(DEFAULT_FIT.temporal_weight) if clip else 0.0
    weight = check_finite("temporal", temporal, 0)
    if weight > 0 and not clip:
        kind = (
            "a clip without joint positions (an AMASS clip needs a body model)"
            if isinstance(data, Motion)
            else "not a sequence (a pose set or a tensor of poses)"
        )
        raise SettingError(f"{what}: temporal={weight:g} needs a clip's joint positions, and this input is {kind}; pass temporal=0")
    return weight


def _denoise_temporal(
    data: Motion, model: NRDF, poses: torch.Tensor, clean: Optional[torch.Tensor], weight: float, progress: bool
) -> Denoised:
    """:func:`denoise` of a clip with the temporal term: its ``poses`` (the prior's joints, with any
    added noise) are the observation and the start, its root motion is held
    (:func:`~nrdf_manifolds.tasks.fit.fit_motion` with a :class:`~nrdf_manifolds.tasks.fit.Rotations` term)."""
    from .fit import FitSettings, Rotations, fit_motion
    from .fit.clips import clip_variables

    skeleton = model.skeleton
    assert skeleton is not None  # has_positions(data, model) held (_temporal_weight)
    clip = clip_variables(data, skeleton, tuple(model.joint_names))
    fit = fit_motion(
        model,
        [Rotations.of(poses)],
        init_rotations=poses,
        root_rotations=clip.root_rotations,
        root_positions=clip.root_positions,
        temporal_weight=weight,
        progress=progress,
    )
    with torch.no_grad():
        before, after = model(poses), model(fit.poses)
    output = data.with_rotations(fit.poses, list(model.joint_names))
    steps = torch.full((poses.shape[0],), fit.iterations, dtype=torch.long)
    used = fit.settings
    assert isinstance(used, FitSettings)  # what fit_motion records (FitResult types it object: result.py cannot import solve.py)
    return Denoised(
        fit.poses,
        steps,
        torch.stack([before.float(), after.float()]),
        "rdfgrad",
        used.max_steps,
        settings=resolve_settings(None),
        distances_before=before.float(),
        distances=after.float(),
        output=output,
        joint_names=tuple(model.joint_names),
        inputs=poses,
        clean=clean,
        temporal=weight,
    )


def _stack_histories(parts: "list[torch.Tensor]") -> torch.Tensor:
    """Per-batch histories ``(T_b + 1, B_b)`` side by side, the shorter ones padded with NaN."""
    rows = max(h.shape[0] for h in parts)
    return torch.cat([torch.cat((h, h.new_full((rows - h.shape[0], h.shape[1]), float("nan")))) for h in parts], dim=1)
