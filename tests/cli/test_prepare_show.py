"""``nrdf prepare`` and ``nrdf show`` end to end, and their one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from nrdf_manifolds.cli import main
from nrdf_manifolds.data.poseset import PoseSet

CLIPS = Path(__file__).resolve().parents[1] / "data" / "clips"
WALK = CLIPS / "dataset-1_walk_normal_001.bvh"
BOW = CLIPS / "dataset-1_bow_normal_001.bvh"


def test_prepare_then_show(tmp_path, capsys):
    out = tmp_path / "set.npz"
    assert main(["prepare", str(WALK), str(BOW), "--recenter", "--split", "train", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "UpperLeg_L" in printed and "wrote" in printed
    poses = PoseSet.load(out)
    assert poses.recentered and poses.split == "train" and len(poses.clips) == 2
    png = tmp_path / "poses.png"
    assert main(["show", str(out), "--index", "0", "10", "-1", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_prepare_with_splits_and_reference(tmp_path):
    splits = tmp_path / "splits.tsv"
    splits.write_text(f"file\tsplit\n{WALK.name}\ttrain\n{BOW.name}\tval\n")
    train = tmp_path / "train.npz"
    val = tmp_path / "val.npz"
    assert main(["prepare", str(CLIPS), "--splits", str(splits), "--split", "train", "--recenter", "--quiet", "--out", str(train)]) == 0
    assert (
        main(["prepare", str(CLIPS), "--splits", str(splits), "--split", "val", "--reference", str(train), "--quiet", "--out", str(val)])
        == 0
    )
    a, b = PoseSet.load(train), PoseSet.load(val)
    assert a.clips == (WALK.stem,) and b.clips == (BOW.stem,)
    assert torch.allclose(a.reference, b.reference, atol=1e-6)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["prepare", "missing.bvh", "--out", "{tmp}/x.npz"], "missing.bvh: cannot read (No such file or directory)"),
        (["prepare", "{bad}", "--out", "{tmp}/x.npz"], "line"),
        (["prepare", str(WALK), "--splits", "{tmp}/none.tsv", "--out", "{tmp}/x.npz"], "--splits needs --split"),
        (["show", "{tmp}/none.npz", "--out", "{tmp}/x.png"], "no such pose set"),
        (["prepare", str(WALK), str(CLIPS / "cube_med2_rightHand_first200.bvh"), "--out", "{tmp}/x.npz"], "skeleton differs"),
    ],
    ids=["missing", "malformed", "splits without split", "show missing", "two skeletons"],
)
def test_errors_are_one_line_and_write_nothing(tmp_path, capsys, argv, message):
    bad = tmp_path / "bad.bvh"
    bad.write_text(WALK.read_text()[:2000])  # truncated inside the hierarchy
    argv = [a.format(tmp=tmp_path, bad=bad) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    errors = [line for line in err.replace("\r", "\n").splitlines() if "error:" in line]
    assert len(errors) == 1 and message in errors[0] and "Traceback" not in err
    assert not (tmp_path / "x.npz").exists() and not (tmp_path / "x.png").exists()


def test_show_rejects_out_of_range_indices(tmp_path, capsys):
    out = tmp_path / "set.npz"
    main(["prepare", str(WALK), "--quiet", "--out", str(out)])
    assert main(["show", str(out), "--index", "100000", "--out", str(tmp_path / "p.png")]) == 2
    assert "out of range" in capsys.readouterr().err


@pytest.mark.slow  # starts `python -m nrdf_manifolds.cli` in a subprocess (seconds of imports)
def test_console_script_help():
    done = subprocess.run([sys.executable, "-m", "nrdf_manifolds.cli", "prepare", "--help"], capture_output=True, text=True)
    assert done.returncode == 0 and "--recenter" in done.stdout and "--reference" in done.stdout
