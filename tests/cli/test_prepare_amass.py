"""``nrdf prepare`` on AMASS-format files: nested folders, --fps, --body-model, splits by path, and
its one-line errors. The files are synthetic (no AMASS or SMPL file may be shipped)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import write_amass_file, write_body_model_file

from nrdf_manifolds.cli import main
from nrdf_manifolds.data import SMPL_BODY_JOINTS, load_amass
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.math import joint_distance

WALK = Path(__file__).resolve().parents[1] / "data" / "clips" / "dataset-1_walk_normal_001.bvh"


@pytest.fixture
def amass(tmp_path):
    """An AMASS-like download: dataset/subject/clip_poses.npz with shape.npz files beside them."""
    root = tmp_path / "AMASS"
    write_amass_file(root / "CMU" / "01" / "01_01_poses.npz", frames=25, fps=120.0, seed=1)
    write_amass_file(root / "CMU" / "02" / "01_01_poses.npz", frames=13, fps=60.0, seed=2)  # same name, other subject
    write_amass_file(root / "BMLrub" / "s1" / "walk_poses.npz", frames=9, fps=30.0, seed=3)
    for shape in (root / "CMU" / "01", root / "BMLrub" / "s1"):
        np.savez(shape / "shape.npz", betas=np.zeros(16), gender=np.array("male"))
    return root


def test_prepare_reads_nested_folders_resamples_and_names_clips_by_path(amass, tmp_path, capsys):
    out = tmp_path / "set.npz"
    assert main(["prepare", str(amass), "--fps", "30", "--recenter", "--out", str(out)]) == 0
    assert "left_hip" in capsys.readouterr().out
    poses = PoseSet.load(out)
    assert poses.joint_names == SMPL_BODY_JOINTS[1:] and poses.recentered and poses.fps == 30.0
    assert poses.clips == ("AMASS/BMLrub/s1/walk_poses", "AMASS/CMU/01/01_01_poses", "AMASS/CMU/02/01_01_poses")
    assert [int((poses.clip_ids == c).sum()) for c in range(3)] == [9, 7, 7]  # 30 fps: 9, 25 at 120 -> 7, 13 at 60 -> 7
    # the first pose of a clip is the file's rotations of the 21 body joints below the pelvis
    first = load_amass(amass / "CMU" / "01" / "01_01_poses.npz").quaternions[0, 1:22]
    got = poses.local_quaternions()[int(np.flatnonzero(poses.clip_ids == 1)[0])]
    assert float(joint_distance(got, first).max()) < 1e-5
    assert not poses.skeleton.has_offsets


def test_prepare_with_a_body_model_and_splits_then_show(amass, tmp_path, capsys):
    model = write_body_model_file(tmp_path / "model.npz", model="smplh")
    splits = tmp_path / "splits.tsv"
    splits.write_text("file\tsplit\nAMASS/CMU/01/01_01_poses.npz\ttrain\nwalk_poses.npz\ttrain\nAMASS/CMU/02/01_01_poses.npz\tval\n")
    out = tmp_path / "train.npz"
    argv = ["prepare", str(amass), "--body-model", str(model), "--splits", str(splits), "--split", "train", "--quiet", "--out", str(out)]
    assert main(argv) == 0
    poses = PoseSet.load(out)
    assert poses.clips == ("AMASS/BMLrub/s1/walk_poses", "AMASS/CMU/01/01_01_poses") and poses.skeleton.has_offsets
    png = tmp_path / "poses.png"
    assert main(["show", str(out), "--index", "0", "5", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _one_error(capsys):
    err = capsys.readouterr().err
    errors = [line for line in err.replace("\r", "\n").splitlines() if "error:" in line]
    assert len(errors) == 1 and "Traceback" not in err, err
    return errors[0]


def test_show_without_a_body_model_says_one_is_needed(amass, tmp_path, capsys):
    out = tmp_path / "set.npz"
    assert main(["prepare", str(amass), "--quiet", "--out", str(out)]) == 0
    assert main(["show", str(out), "--out", str(tmp_path / "p.png")]) == 2
    assert "body model is required" in _one_error(capsys)
    assert not (tmp_path / "p.png").exists()


@pytest.mark.parametrize(
    "case, message",
    [
        ("width 70", "(F, 72 | 156 | 165)"),
        ("no poses", "no array 'poses'"),
        ("mixed", "mix BVH clips and AMASS files"),
        ("body model for BVH", "--body-model is for AMASS inputs"),
        ("wrong body model", "has 24 joints"),
    ],
)
def test_prepare_errors_are_one_line_and_write_nothing(amass, tmp_path, capsys, case, message):
    clip = amass / "CMU" / "01" / "01_01_poses.npz"
    bad = tmp_path / "bad.npz"
    if case == "width 70":
        arrays = dict(np.load(clip))
        np.savez(bad, **{**arrays, "poses": arrays["poses"][:, :70]})
        argv = [str(bad)]
    elif case == "no poses":
        argv = [str(amass / "CMU" / "01" / "shape.npz")]  # named explicitly: an error, not skipped
    elif case == "mixed":
        argv = [str(clip), str(WALK)]
    elif case == "body model for BVH":
        argv = [str(WALK), "--body-model", str(write_body_model_file(tmp_path / "m.npz"))]
    else:
        argv = [str(clip), "--body-model", str(write_body_model_file(tmp_path / "m.npz", model="smpl"))]
    assert main(["prepare", *argv, "--out", str(tmp_path / "x.npz")]) == 2
    assert message in _one_error(capsys)
    assert not (tmp_path / "x.npz").exists()
