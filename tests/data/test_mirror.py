"""Left-right mirroring on real motion capture: forward kinematics mirrors, twice is identity, bad skeletons refused."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from nrdf_manifolds.data.mirror import Mirror, mirror_of, mirror_partner, mirror_pose_set, with_mirrored
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.data.skeleton import Skeleton
from nrdf_manifolds.errors import PoseSetError
from nrdf_manifolds.math import pose_distance
from nrdf_manifolds.math.quaternion import qnormalize

CLIPS = Path(__file__).resolve().parent / "clips"
BODY_CLIPS = [CLIPS / "dataset-1_walk_normal_001.bvh", CLIPS / "dataset-1_bow_normal_001.bvh"]
HAND_CLIP = CLIPS / "cube_med2_rightHand_first200.bvh"


@pytest.fixture(scope="module")
def raw() -> PoseSet:
    """Two Bandai Namco clips in the raw BVH convention (not re-centred: joints near w = 0)."""
    return PoseSet.from_bvh(BODY_CLIPS)


@pytest.fixture(scope="module")
def shipped() -> PoseSet:
    """A slice of the shipped, re-centred body-train set."""
    return PoseSet.from_asset("body-train").subset(slice(0, 24128, 60))


def _positions(ps: PoseSet, local: torch.Tensor) -> torch.Tensor:
    x = ps.skeleton.forward_kinematics(ps.full_quaternions(local))
    return x - x[..., :1, :]


@pytest.mark.parametrize("which", ["raw", "shipped"])
def test_forward_kinematics_mirrors(which, request):
    """The mirrored pose's joints sit where the original's mirror images do, left and right swapped."""
    ps = request.getfixturevalue(which)
    mirror = mirror_of(ps)
    mirrored = mirror_pose_set(ps, mirror)
    names = list(ps.skeleton.names)
    swap = [names.index(mirror_partner(n)) for n in names]
    root_reflection = mirror.parent_reflections[list(ps.joint_names).index("Spine")].float()
    expected = (_positions(ps, ps.local_quaternions()) @ root_reflection.T)[:, swap]
    got = _positions(mirrored, mirrored.local_quaternions())
    # The skeleton's two sides differ by 0.04 cm (one offset of LowerLeg_R); bones are up to 41 cm.
    assert float((expected - got).abs().max()) < 0.1
    # and it moved them: the mirror images are other poses
    assert float(pose_distance(mirrored.quaternions, ps.quaternions).median()) > 0.1


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_mirroring_twice_gives_the_poses_back(shipped, dtype):
    mirror = mirror_of(shipped)
    local = qnormalize(shipped.local_quaternions().to(dtype))
    twice = mirror.apply(mirror.apply(local))
    assert twice.dtype == dtype
    assert float(pose_distance(twice, local).max()) < (1e-3 if dtype == torch.float32 else 1e-7)


def test_reflections_are_improper_and_paired(shipped):
    mirror = mirror_of(shipped)
    eye = torch.eye(3, dtype=torch.float64)
    for k, p in enumerate(mirror.partners):
        n = mirror.reflections[k]
        assert torch.det(n) == pytest.approx(-1.0)
        assert torch.allclose(n @ mirror.reflections[p], eye)  # N_m(j) = N_j^-1
    assert [mirror.joint_names[p] for p in mirror.partners][:8] == [
        "Spine", "Chest", "Neck", "Head", "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R"]  # fmt: skip


def test_with_mirrored_doubles_the_set_and_round_trips(shipped, tmp_path):
    both = with_mirrored(shipped)
    assert len(both) == 2 * len(shipped)
    assert both.clips[-1].endswith("(mirrored)")
    assert torch.equal(both.quaternions[: len(shipped)], shipped.quaternions)
    loaded = PoseSet.load(both.save(tmp_path / "both.npz"))
    assert torch.equal(loaded.quaternions, both.quaternions)
    assert torch.isfinite(both.quaternions).all()


@pytest.mark.parametrize(
    "name,other",
    [("Hand_L", "Hand_R"), ("Foot_R", "Foot_L"), ("hand.L", "hand.R"), ("left_wrist", "right_wrist"),
     ("right_hip", "left_hip"), ("LeftArm", "RightArm"), ("L_Hip", "R_Hip"), ("Spine", "Spine"), ("INDEX_MCP", "INDEX_MCP")],
)  # fmt: skip
def test_partner_names(name, other):
    assert mirror_partner(name) == other


def test_a_skeleton_without_sides_is_refused():
    hand = PoseSet.from_bvh([HAND_CLIP])
    with pytest.raises(PoseSetError, match="left/right partner"):
        mirror_of(hand)


def test_a_missing_partner_is_named(shipped):
    joints = [n for n in shipped.joint_names if n != "Hand_R"]
    with pytest.raises(PoseSetError, match="'Hand_L'.*'Hand_R' is not"):
        Mirror.fit(shipped.skeleton, joints, shipped.reference[[shipped.joint_names.index(n) for n in joints]])


def test_sides_that_do_not_mirror_are_named(shipped):
    s = shipped.skeleton
    offsets = np.array(s.offsets)
    offsets[s.names.index("LowerArm_R")] *= 1.5  # a right upper arm 50% longer than the left
    lopsided = Skeleton(names=s.names, parents=s.parents, offsets=offsets, end_sites=s.end_sites)
    with pytest.raises(PoseSetError, match="UpperArm_L.*UpperArm_R"):
        Mirror.fit(lopsided, shipped.joint_names, shipped.reference)


def test_a_mean_pose_that_is_not_symmetric_is_refused(shipped):
    mean = shipped.reference.clone()
    k = shipped.joint_names.index("UpperArm_R")
    mean[k] = torch.tensor([0.0, 0.0, 0.0, 1.0])  # the right arm turned 180 degrees from the left's mirror image
    with pytest.raises(PoseSetError, match="mean rotation of 'UpperArm_L'"):
        Mirror.fit(shipped.skeleton, shipped.joint_names, mean)


def test_bad_shapes_are_refused(shipped):
    mirror = mirror_of(shipped)
    with pytest.raises(PoseSetError, match=r"\(\.\.\., 20, 4\)"):
        mirror.apply(torch.ones(3, 19, 4))
    with pytest.raises(PoseSetError, match="mean_pose"):
        Mirror.fit(shipped.skeleton, shipped.joint_names, shipped.reference[:5])
    other = replace(shipped, joint_names=shipped.joint_names)  # same joints: accepted
    assert len(mirror_pose_set(other, mirror)) == len(shipped)
