"""``nrdf denoise`` on a corrupted real clip and on a pose set."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from nrdf_manifolds.cli import main
from nrdf_manifolds.data import PoseSet, load_bvh, write_bvh
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.math import qconj, qmul
from nrdf_manifolds.model import NRDF

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CLIPS = Path(__file__).resolve().parents[1] / "data" / "clips"
WALK = CLIPS / "dataset-1_walk_normal_001.bvh"


@pytest.mark.slow  # seconds (a training or a whole clip's fit): CI runs it with -m slow
def test_denoise_a_corrupted_bvh_clip(tmp_path, capsys):
    prior = NRDF.from_pretrained("body")
    motion = load_bvh(WALK)
    clean = prior.select(motion)
    centred = qmul(qconj(prior.reference), clean)
    noisy = sample(centred, clean.shape[0], generator=torch.Generator().manual_seed(0), sources=torch.arange(clean.shape[0]), sigma=0.3)
    corrupted = tmp_path / "noisy.bvh"
    write_bvh(motion, corrupted, quaternions=qmul(prior.reference, noisy.poses), joints=list(prior.joint_names))
    out = tmp_path / "denoised.bvh"
    assert main(["denoise", str(corrupted), "--out", str(out), "--quiet"]) == 0
    assert "median f" in capsys.readouterr().out
    before, after = load_bvh(corrupted), load_bvh(out)
    torch.testing.assert_close(after.root_positions, before.root_positions)
    hips = before.skeleton.index("Hips")
    torch.testing.assert_close(after.quaternions[:, hips], before.quaternions[:, hips], atol=1e-5, rtol=0)
    with torch.no_grad():
        f_before, f_after = prior(prior.select(before)), prior(prior.select(after))
    assert float(f_after.median()) < 0.1 * float(f_before.median())


def test_denoise_a_pose_set_and_reject_a_mismatched_one(tmp_path, capsys):
    out = tmp_path / "hand.npz"
    val = PoseSet.from_asset("hand-val").subset(slice(0, 50))
    src = val.save(tmp_path / "in.npz")
    assert main(["denoise", str(src), "--model", "hand", "--out", str(out), "--quiet", "--max-steps", "20"]) == 0
    back = PoseSet.load(out)
    assert len(back) == 50 and back.recentered and back.joint_names == val.joint_names
    assert main(["denoise", str(src), "--model", "body", "--out", str(tmp_path / "x.npz"), "--quiet"]) == 2
    assert "the model takes 20" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()


def test_bvh_round_trip_changes_only_the_prior_joints_rotation_channels(tmp_path):
    prior = NRDF.from_pretrained("body")
    motion = load_bvh(WALK)
    out = tmp_path / "denoised.bvh"
    assert main(["denoise", str(WALK), "--out", str(out), "--quiet", "--max-steps", "10"]) == 0
    after = load_bvh(out)
    assert after.header == motion.header and after.values.shape == motion.values.shape
    assert after.frame_time == motion.frame_time
    changeable = set()
    for joint in prior.joint_names:
        changeable |= {c for name, c in motion.channel_columns(joint).items() if name.endswith("rotation")}
    fixed = [c for c in range(motion.values.shape[1]) if c not in changeable]
    assert len(fixed) > 0 and len(changeable) == 3 * len(prior.joint_names)
    np.testing.assert_array_equal(after.values[:, fixed], motion.values[:, fixed])
    moved = np.abs(after.values[:, sorted(changeable)] - motion.values[:, sorted(changeable)]).max()
    assert moved > 1e-3  # the prior's joints were projected, not copied


def test_a_given_unit_without_any_skeleton_says_the_joint_movement_is_unknown():
    """--unit-cm with a tensor's poses (no skeleton) and a prior whose checkpoint records none:
    the movement in rad is printed, the one in cm said unknown (was an AttributeError)."""
    from nrdf_manifolds.cli.denoise import movement_lines
    from nrdf_manifolds.tasks import denoise

    prior = NRDF.from_pretrained("hand")
    prior.skeleton = None  # as loaded from a checkpoint saved without its skeleton
    poses = PoseSet.from_asset("hand-val").subset(slice(0, 8)).local_quaternions()
    lines = movement_lines(denoise(poses, prior, max_steps=5), prior, unit_cm=1.0)
    moved = [line for line in lines if line.startswith("moved the poses")]
    assert len(moved) == 1 and " rad " in moved[0]
    assert "joint movement unknown: no skeleton of the prior's joints" in moved[0] and " cm" not in moved[0].split("unknown")[0]
