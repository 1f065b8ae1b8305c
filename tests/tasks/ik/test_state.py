"""IKState: the optimisers it builds and the per-hypothesis records (first stop kept)."""

from __future__ import annotations

import pytest
import torch

from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.tasks.ik import NoPrior, visibility_mask
from nrdf_manifolds.tasks.ik.problem import IKProblem, joint_index, skeleton_scale
from nrdf_manifolds.tasks.ik.state import IKState

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def setup():
    body = NRDF.from_pretrained("body")
    data = PoseSet.from_asset("body-val")
    sk = body.skeleton
    visible = torch.from_numpy(visibility_mask(sk, "end-effectors"))
    problem = IKProblem(
        model=body,
        skeleton=sk,
        index=joint_index(sk, body.joint_names),
        visible=visible,
        target=data.positions([0, 0])[:, visible],
        hypotheses=2,
        max_steps=7,
        stop=3.0,
        lr=0.02,
        scale=skeleton_scale(sk),
    )
    return problem, body.select(data.subset([5, 6]))


def _begin(problem, poses):
    variable = NoPrior().pose_variable(poses, problem)
    R0 = torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    return IKState.begin(problem, variable, 0.5, R0, torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]))


def test_begin_builds_one_adam_over_pose_and_root(setup):
    problem, poses = setup
    state = _begin(problem, poses)
    lrs = [g["lr"] for g in state.optimiser.param_groups]
    assert lrs == [0.5, 0.02, 0.02 * problem.scale]  # the root position's step scales with the skeleton
    assert state.root_rotation.shape == (2, 1, 4) and state.root_position.requires_grad
    assert state.records.steps.tolist() == [7, 7] and not bool(state.done.any())
    assert state.prior_optimiser is None


def test_records_keep_each_hypothesis_at_its_first_stop(setup):
    problem, poses = setup
    state = _begin(problem, poses)
    state.poses, state.errors = poses.clone(), torch.tensor([1.0, 5.0])
    state.mark_stops(problem.stop, 2, NoPrior().value_at_stop)
    assert state.done.tolist() == [True, False] and state.records.steps.tolist() == [2, 7]
    torch.testing.assert_close(state.records.poses[0], poses[0])
    torch.testing.assert_close(state.records.root_positions[0], torch.tensor([1.0, 2.0, 3.0]))
    torch.testing.assert_close(state.records.root_rotations[0], torch.tensor([1.0, 0.0, 0.0, 0.0]))
    # Later iterations change the current state; the first hypothesis' record stays.
    state.poses, state.errors = poses.flip(0).clone(), torch.tensor([0.5, 2.5])
    state.mark_stops(problem.stop, 3, NoPrior().value_at_stop)
    assert state.done.tolist() == [True, True] and state.records.steps.tolist() == [2, 3]
    torch.testing.assert_close(state.records.errors, torch.tensor([1.0, 2.5]))
    torch.testing.assert_close(state.records.poses, torch.stack((poses[0], poses[0])))  # row 1 of the flipped poses
