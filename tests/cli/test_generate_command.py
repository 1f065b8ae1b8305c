"""``nrdf generate``: a pose set and a PNG of generated poses, and one-line errors."""

from __future__ import annotations

import pytest
import torch

from nrdf_manifolds.cli import main
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.model import NRDF

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_sample_writes_a_pose_set_and_a_png(tmp_path, capsys):
    out, png = tmp_path / "poses.npz", tmp_path / "grid.png"
    assert (
        main(
            [
                "generate",
                "--model",
                "hand",
                "--n",
                "12",
                "--out",
                str(out),
                "--png",
                str(png),
                "--png-count",
                "4",
                "--seed",
                "3",
                "--max-steps",
                "60",
                "--quiet",
            ]
        )
        == 0
    )
    summary = capsys.readouterr().out
    assert "sampled 12 poses" in summary and str(out) in summary
    poses = PoseSet.load(out)
    model = NRDF.from_pretrained("hand")
    assert len(poses) == 12 and poses.joint_names == model.joint_names and poses.recentered
    assert poses.provenance["generated"]["seed"] == 3
    with torch.no_grad():
        f = model(model.select(poses))
    assert float(f.median()) < 0.02
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The same seed gives the same file contents.
    again = tmp_path / "again.npz"
    assert main(["generate", "--model", "hand", "--n", "12", "--out", str(again), "--seed", "3", "--max-steps", "60", "--quiet"]) == 0
    torch.testing.assert_close(PoseSet.load(again).quaternions, poses.quaternions, atol=0, rtol=0)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--n", "0"], "--n must be an integer in [1, 10000000], got 0"),
        (["--max-steps", "-1"], "--max-steps must be an integer >= 0, got -1"),
        (["--sigma", "-1"], "--sigma must be a finite number in (0, 1000000], got -1.0"),
        (["--tol", "nan"], "--tol must be a finite number >= 0, got nan"),
        (["--tol", "-1"], "--tol must be a finite number >= 0, got -1.0"),
        (["--init", "uniform", "--sigma", "1"], "--init 'uniform' takes no sigma"),
        (["--init", "reference", "--data", "hand-train"], "only used with --init data"),
        (["--data", "body-train"], "pose set has 20 joints (Spine, Chest, Neck, Head...) and lacks 16 of the 16 joints: THUMB_CMC_FE"),
        (["--model", "/nonexistent/prior"], "no such checkpoint folder"),
        (["--png", "{dir}/grid.jpg"], "a PNG image is written, use a .png name"),
    ],
)
def test_bad_arguments_end_with_one_line_and_no_output(tmp_path, capsys, extra, message):
    out = tmp_path / "poses.npz"
    args = ["generate", "--model", "hand", "--n", "4", "--out", str(out), "--quiet"] + [a.format(dir=tmp_path) for a in extra]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("nrdf generate: error:") and message in err and "\n" not in err
    assert list(tmp_path.iterdir()) == []


def test_out_must_be_an_npz(tmp_path, capsys):
    assert main(["generate", "--model", "hand", "--n", "2", "--out", str(tmp_path / "poses.txt"), "--quiet"]) == 2
    assert ".npz" in capsys.readouterr().err and list(tmp_path.iterdir()) == []
