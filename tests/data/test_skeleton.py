"""Skeleton: forward kinematics, gradients, joint selection, groups, serialisation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from nrdf_manifolds.data import Skeleton, load_bvh
from nrdf_manifolds.errors import PoseError
from nrdf_manifolds.math.quaternion import identity, qrotate, random_quaternion

CLIPS = Path(__file__).resolve().parent / "clips"
BODY = load_bvh(CLIPS / "dataset-1_walk_normal_001.bvh")
HAND = load_bvh(CLIPS / "cube_med2_rightHand_first200.bvh")


def _cumulative_offsets(sk: Skeleton) -> np.ndarray:
    out = np.zeros((len(sk), 3))
    for j, p in enumerate(sk.parents):
        out[j] = sk.offsets[j] + (out[p] if p >= 0 else 0.0)
    return out


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ---------------------------------------------------------------------------- forward kinematics
@pytest.mark.parametrize("motion", [BODY, HAND], ids=["body", "hand"])
def test_identity_pose_gives_rest_offsets(motion):
    sk = motion.skeleton
    pos = sk.forward_kinematics(identity(len(sk), dtype=torch.float64))
    np.testing.assert_allclose(pos.numpy(), _cumulative_offsets(sk), atol=1e-12)
    shifted = sk.forward_kinematics(identity(len(sk), dtype=torch.float64), root_positions=torch.tensor([1.0, 2, 3]))
    np.testing.assert_allclose((shifted - pos).numpy(), np.broadcast_to(np.array([1.0, 2, 3]) - sk.offsets[0], pos.shape))


def test_fill_rotations_puts_the_given_joints_in_place_and_the_identity_elsewhere():
    sk = BODY.skeleton
    joints = sk.prior_joints()[:5][::-1]  # any order
    local = random_quaternion(3, len(joints), generator=_gen(), dtype=torch.float64).requires_grad_(True)
    full = sk.fill_rotations(local, joints)
    assert full.shape == (3, len(sk), 4)
    idx = sk.indices(joints)
    torch.testing.assert_close(full[:, idx], local)
    rest = [j for j in range(len(sk)) if j not in idx]
    torch.testing.assert_close(full[:, rest], identity(3, len(rest), dtype=torch.float64))
    full.sum().backward()  # differentiable: every given rotation gets its gradient
    torch.testing.assert_close(local.grad, torch.ones_like(local))
    with pytest.raises(PoseError, match="joints"):
        sk.fill_rotations(local, joints[:2])


def test_batched_fk_matches_per_pose_fk():
    sk = HAND.skeleton
    quats = random_quaternion(2, 3, len(sk), generator=_gen(), dtype=torch.float64)
    roots = torch.randn(2, 3, 3, generator=_gen(1), dtype=torch.float64)
    batched = sk.forward_kinematics(quats, roots)
    assert batched.shape == (2, 3, len(sk), 3)
    for a in range(2):
        for b in range(3):
            torch.testing.assert_close(batched[a, b], sk.forward_kinematics(quats[a, b], roots[a, b]))
    # A single root position broadcasts over the batch.
    torch.testing.assert_close(sk.forward_kinematics(quats, roots[0, 0])[1, 2], sk.forward_kinematics(quats[1, 2], roots[0, 0]))


def test_root_rotation_turns_the_body_about_its_root():
    sk = BODY.skeleton.drop(["joint_Root"])
    quats = random_quaternion(4, len(sk), generator=_gen(2), dtype=torch.float64)
    turn = random_quaternion(4, generator=_gen(3), dtype=torch.float64)
    root = torch.randn(4, 3, generator=_gen(4), dtype=torch.float64)
    plain = sk.forward_kinematics(quats, root)
    turned, rots = sk.forward_kinematics(quats, root, turn, return_rotations=True)
    expected = root[:, None] + qrotate(turn[:, None], plain - root[:, None])
    torch.testing.assert_close(turned, expected)
    assert rots.shape == (4, len(sk), 4)


def test_bone_lengths_invariant_under_random_poses():
    for motion in (BODY, HAND):
        sk = motion.skeleton
        pos = sk.forward_kinematics(random_quaternion(16, len(sk), generator=_gen(5), dtype=torch.float64))
        np.testing.assert_allclose(sk.bone_lengths(pos).numpy(), np.broadcast_to(sk.bone_lengths(), (16, len(sk))), atol=1e-10)
        np.testing.assert_allclose(sk.bone_lengths(pos.numpy()), sk.bone_lengths(pos).numpy())


@pytest.mark.parametrize("where", ["identity", "random"])
def test_fk_gradients_are_finite(where):
    sk = BODY.skeleton
    if where == "identity":
        quats = identity(8, len(sk))
    else:
        quats = random_quaternion(8, len(sk), generator=_gen(6))
    quats.requires_grad_(True)
    root = torch.zeros(8, 3, requires_grad=True)
    turn = identity(8).requires_grad_(True)
    pos = sk.forward_kinematics(quats, root, turn)
    (pos[..., 1].min(dim=-1).values.sum() + pos.square().mean()).backward()
    for g in (quats.grad, root.grad, turn.grad):
        assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0


def test_fk_gradcheck_float64():
    sk = HAND.skeleton.select(HAND.skeleton.groups["index"]).select([0, 1])
    quats = random_quaternion(2, len(sk), generator=_gen(7), dtype=torch.float64).requires_grad_(True)
    offsets = torch.randn(len(sk), 3, generator=_gen(8), dtype=torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda q, o: sk.forward_kinematics(q, offsets=o), (quats, offsets))


def test_fk_shape_errors_name_the_expected_shape():
    sk = BODY.skeleton
    with pytest.raises(PoseError, match=r"`quats` should have shape \(\.\.\., K=22, 4\)"):
        sk.forward_kinematics(torch.zeros(5, 21, 4))
    with pytest.raises(ValueError, match=r"`quats` should be a torch.Tensor of shape \(\.\.\., K=22, 4\), got ndarray"):
        sk.forward_kinematics(np.zeros((22, 4)))
    with pytest.raises(ValueError, match=r"root_positions must have shape \(\.\.\., 3\)"):
        sk.forward_kinematics(identity(5, 22), root_positions=torch.zeros(5, 2))
    with pytest.raises(ValueError, match=r"root_rotations must have shape \(\.\.\., 4\)"):
        sk.forward_kinematics(identity(5, 22), root_rotations=torch.zeros(5, 3))
    with pytest.raises(ValueError, match="broadcast"):
        sk.forward_kinematics(identity(5, 22), root_positions=torch.zeros(4, 3))
    with pytest.raises(ValueError, match=r"offsets must have shape \(\.\.\., 22, 3\)"):
        sk.forward_kinematics(identity(22), offsets=torch.zeros(21, 3))
    with pytest.raises(ValueError, match="single root"):
        sk.select(sk.prior_joints()).forward_kinematics(identity(20))


# ---------------------------------------------------------------------------- selection
def test_dropping_joint_root_keeps_the_motion():
    # joint_Root never turns, so a Hips-rooted skeleton placed at root_positions reproduces the
    # file's own forward kinematics.
    sk = BODY.skeleton
    keep = [n for n in sk.names if n != "joint_Root"]
    sub = sk.select(keep)
    assert sub.names == tuple(keep) and sub.roots == [0] and sub.names[0] == "Hips"
    for j, name in enumerate(sub.names[1:], start=1):
        assert sub.names[sub.parents[j]] == sk.names[sk.parents[sk.index(name)]]
    np.testing.assert_array_equal(sub.offsets[0], sk.offsets[0] + sk.offsets[1])
    pos = sub.forward_kinematics(BODY.quaternions[:, sk.indices(keep)].double(), BODY.root_positions.double())
    np.testing.assert_allclose(pos.numpy(), BODY.positions(torch.float64)[:, 1:].numpy(), atol=1e-3)
    assert sub.drop([]).names == sub.names and sk.subset(keep).names == sub.names


def test_dropped_joint_offsets_compose():
    sk = BODY.skeleton
    sub = sk.drop(["LowerLeg_L", "joint_Root"])
    foot = sub.index("Foot_L")
    assert sub.names[sub.parents[foot]] == "UpperLeg_L"
    np.testing.assert_allclose(sub.offsets[foot], sk.offsets[sk.index("Foot_L")] + sk.offsets[sk.index("LowerLeg_L")])
    rest_full = _cumulative_offsets(sk)
    rest_sub = sub.forward_kinematics(identity(len(sub), dtype=torch.float64)).numpy()
    np.testing.assert_allclose(rest_sub, rest_full[sk.indices(sub.names)], atol=1e-12)
    assert sorted(sub.names[j] for j in sub.end_sites) == ["Hand_L", "Hand_R", "Head", "Toes_L", "Toes_R"]


def test_select_errors():
    sk = BODY.skeleton
    with pytest.raises(ValueError, match="unknown joint"):
        sk.select(["Hips", "Tail"])
    with pytest.raises(ValueError, match="duplicate"):
        sk.select(["Hips", "Hips"])
    with pytest.raises(ValueError, match="out of range"):
        sk.index(22)


# ---------------------------------------------------------------------------- semantics
def test_prior_joints_and_groups_body():
    sk = BODY.skeleton
    prior = sk.prior_joints()
    assert len(prior) == 20 and "joint_Root" not in prior and "Hips" not in prior
    assert sk.kind == "body" and sk.orientation_joint == "Hips"
    assert sk.select(prior).prior_joints() == prior  # idempotent
    g = sk.groups
    assert set(g) == {"left_arm", "right_arm", "left_leg", "right_leg", "wrists", "ankles", "end_effectors"}
    assert g["end_effectors"] == ("Hand_L", "Hand_R", "Foot_L", "Foot_R")
    assert g["left_leg"] == ("UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L")
    for limb in ("left_arm", "right_arm", "left_leg", "right_leg"):
        chain = sk.indices(g[limb])
        assert all(sk.parents[b] == a for a, b in zip(chain, chain[1:])), limb
    assert abs(sk.chain_length("left_leg") - sk.chain_length("right_leg")) < 1e-3


def test_prior_joints_and_groups_hand():
    sk = HAND.skeleton
    prior = sk.prior_joints()
    assert len(prior) == 16 and "WRIST" not in prior
    assert sk.kind == "hand" and sk.orientation_joint == "WRIST"
    g = sk.groups
    assert g["fingertips"] == ("THUMB_IP_FE", "INDEX_DIP_FE", "MIDDLE_DIP_FE", "RING_DIP_FE", "PINKY_DIP_FE")
    assert len(g["thumb"]) == 4 and all(len(g[f]) == 3 for f in ("index", "middle", "ring", "pinky"))
    assert sorted(sum((g[f] for f in ("thumb", "index", "middle", "ring", "pinky")), ())) == sorted(prior)
    assert all(sk.children(sk.index(t)) == [] and sk.index(t) in sk.end_sites for t in g["fingertips"])


def test_unknown_kind():
    sk = Skeleton(("a", "b"), (-1, 0), np.zeros((2, 3)))
    assert sk.kind == "unknown" and sk.groups == {} and sk.prior_joints() == ["b"]


# ---------------------------------------------------------------------------- construction
def test_to_dict_round_trip_through_json():
    for sk in (BODY.skeleton, HAND.skeleton, BODY.skeleton.select(BODY.skeleton.prior_joints())):
        data = json.loads(json.dumps(sk.to_dict()))
        back = Skeleton.from_dict(data)
        assert back.names == sk.names and back.parents == sk.parents
        np.testing.assert_array_equal(back.offsets, sk.offsets)
        assert back.end_sites.keys() == sk.end_sites.keys()
        for j in sk.end_sites:
            np.testing.assert_array_equal(back.end_sites[j], sk.end_sites[j])
    with pytest.raises(ValueError, match="format"):
        Skeleton.from_dict({"names": []})


def test_constructor_validates():
    with pytest.raises(ValueError, match="unique"):
        Skeleton(("a", "a"), (-1, 0), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="precede"):  # a cycle cannot be expressed
        Skeleton(("a", "b"), (1, 0), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        Skeleton(("a", "b"), (-1, 0), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="end site"):
        Skeleton(("a",), (-1,), np.zeros((1, 3)), {3: [0, 0, 0]})
    sk = Skeleton(["a", "b"], [-1, 0], torch.ones(2, 3))
    assert sk.names == ("a", "b") and sk.offsets.dtype == np.float64 and not sk.offsets.flags.writeable


def test_offsets_beyond_any_real_skeleton_complex_or_nan_in_a_description_are_refused():
    """A description read from a file: offsets of 1e300 (forward kinematics and a figure's axis
    limits overflow), complex offsets (a cast drops the imaginary part), and NaN offsets written
    out as a list (unknown offsets are stored as null, which stays allowed)."""
    good = Skeleton(("a", "b"), (-1, 0), np.array([[0.0, 0, 0], [0, 10, 0]]))
    for offsets, message in (([[0, 0, 0], [0, 1e300, 0]], r"at most 1e\+06"), ([[0, 0, 0], [float("nan")] * 3], "finite")):
        with pytest.raises(ValueError, match=message):
            Skeleton.from_dict({**good.to_dict(), "offsets": offsets})
    with pytest.raises(ValueError, match="must be real"):
        Skeleton(("a", "b"), (-1, 0), np.zeros((2, 3)) + 1j)
    with pytest.raises(ValueError, match="end site offset of joint 1"):
        Skeleton(("a", "b"), (-1, 0), np.zeros((2, 3)), {1: [0, float("inf"), 0]})
    unknown = Skeleton.from_dict({**good.to_dict(), "offsets": None})
    assert not unknown.has_offsets and Skeleton.from_dict(good.to_dict()).offsets.tolist() == good.offsets.tolist()
