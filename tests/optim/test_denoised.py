"""One result type for every denoising: the tasks' and the baseline priors'."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from nrdf_manifolds.errors import InputError
from nrdf_manifolds.optim import Denoised


def _poses(n: int = 3, k: int = 2) -> torch.Tensor:
    return torch.nn.functional.normalize(torch.randn(n, k, 4, generator=torch.Generator().manual_seed(0)), dim=-1)


def test_the_tasks_and_the_baselines_return_the_same_class():
    from nrdf_manifolds import baselines, tasks
    from nrdf_manifolds.baselines import base

    assert tasks.Denoised is baselines.Denoised is Denoised
    assert "Denoising" not in baselines.__all__ and "Denoising" not in base.__all__


def test_it_is_frozen_and_a_baseline_result_needs_no_field_values():
    poses = _poses()
    res = Denoised(poses, torch.zeros(3, dtype=torch.long), None, "direction-field", 10)
    assert res.distances is None and res.settings is None and res.output is None and res.joint_names == ()
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.poses = poses  # type: ignore[misc]
    with pytest.raises(InputError, match="no file format"):
        res.save("out.npz")
    with pytest.raises(InputError, match="inputs"):
        res.moved()


def test_moved_is_the_l2_distance_from_the_inputs():
    poses = _poses()
    res = Denoised(poses, torch.zeros(3, dtype=torch.long), None, "rdfgrad", 0, inputs=poses.clone())
    assert float(res.moved().abs().max()) < 1e-3
