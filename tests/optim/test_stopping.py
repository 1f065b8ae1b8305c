"""The per-pose stopping rule (optim.stopping) and its zero-set threshold through the projection."""

from __future__ import annotations

import pytest
import torch

from nrdf_manifolds import NRDF, PoseSet, project
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.optim.stopping import still_moving

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_the_change_and_the_zero_criteria():
    active = torch.ones(4, dtype=torch.bool)
    previous = torch.tensor([1.0, 0.5, 2e-3, 4e-6])
    current = torch.tensor([0.5, 0.5 - 1e-6, 1e-3, 3e-6])
    # pose 1 barely changed; pose 3 is below tol
    assert still_moving(active, previous, current, 1e-5).tolist() == [True, False, True, False]
    # the paper's rule alone: pose 3 changed by less than tol too, but pose 2 goes on
    assert still_moving(active, previous, current, 1e-5, stop_on_zero=False).tolist() == [True, False, True, False]
    # a zero threshold of its own: pose 2 (f = 1e-3) is on the zero set at 2e-3, not at the default (tol)
    assert still_moving(active, previous, current, 1e-5, zero_tol=2e-3).tolist() == [True, False, False, False]
    assert still_moving(active, previous, current, 1e-5, stop_on_zero=False, zero_tol=2e-3).tolist() == [True, False, True, False]
    # no previous value (before the first step): only the zero criterion; a NaN stops its pose
    nan = torch.tensor([float("nan"), 1.0, 1e-3, 0.0])
    assert still_moving(active, None, nan, 1e-5, zero_tol=2e-3).tolist() == [False, True, False, False]
    assert not still_moving(~active, previous, current, 1e-5).any()  # a stopped pose never restarts


@pytest.mark.parametrize("rgrad", ["exact", "prop2"])
def test_a_larger_zero_threshold_ends_projections_sooner_below_it(rgrad):
    prior = NRDF.from_pretrained("hand")
    val = PoseSet.from_asset("hand-val")
    x = val.to_local(sample(val.quaternions, 64, generator=torch.Generator().manual_seed(4)).poses)
    fine = project(prior, x, rgrad=rgrad, zero_tol=1e-5)
    coarse = project(prior, x, rgrad=rgrad)  # the default threshold
    assert coarse.settings.zero_tol == 1e-2 and fine.settings.zero_tol == 1e-5
    assert bool((coarse.steps <= fine.steps).all()) and int(coarse.steps.sum()) < int(fine.steps.sum())
    stopped_on_zero = coarse.steps < fine.steps
    assert bool((coarse.distances[stopped_on_zero] < 1e-2).all())
    assert torch.isfinite(coarse.poses).all()
