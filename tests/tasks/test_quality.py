"""The quality report of a trained prior: quiet on the shipped priors, warnings on a poor one."""

from __future__ import annotations

import json

import pytest

from nrdf_manifolds.cli import main
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.tasks.quality import QUALITY_FILE, assess, report_lines, warnings

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("name", ["body", "hand"])
def test_the_shipped_priors_pass_every_check(name, tmp_path):
    train, val = tmp_path / "t.npz", tmp_path / "v.npz"
    # the shipped training poses (a few samples: assess reads the data poses) and noisy held-out poses labelled against all
    assert main(["make-training-set", f"{name}-train", "--samples", "20", "--samples-only", "--out", str(train), "--quiet"]) == 0
    assert (
        main(
            [
                "make-training-set",
                f"{name}-val",
                "--label-set",
                f"{name}-train",
                "--label-set",
                f"{name}-val",
                "--samples",
                "400",
                "--seed",
                "1",
                "--out",
                str(val),
                "--quiet",
            ]
        )
        == 0
    )
    report = assess(NRDF.from_pretrained(name), train, val, poses=100)
    assert warnings(report) == [], report_lines(report)
    assert report["noisy_projection"]["steps_mean"] < 8 and report["clean_projection"]["moved_median"] < 0.01
    assert report["noisy"]["median_rel_error"] < 0.15


def test_a_poor_prior_is_reported_as_poor(tmp_path, capsys):
    """300 hand poses, one epoch of a tiny network: nrdf train's report says what is wrong and what to do."""
    poses = PoseSet.from_asset("hand-train")
    poses.subset(list(range(0, 3000, 10))).save(tmp_path / "few.npz")
    train = tmp_path / "train.npz"
    assert main(["make-training-set", str(tmp_path / "few.npz"), "--samples", "500", "--out", str(train), "--quiet"]) == 0
    capsys.readouterr()
    assert (
        main(
            [
                "train",
                str(train),
                "--out",
                str(tmp_path / "prior"),
                "--epochs",
                "1",
                "--finetune-epochs",
                "1",
                "--batch-size",
                "64",
                "--encoder-hidden",
                "4",
                "--encoder-out",
                "4",
                "--decoder",
                "8",
                "--quiet",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "recipe hand:" in out and "quality on 31 held-out poses (trained on 269)" in out
    assert "warning: trained on only 269 data poses" in out and "nrdf make-training-set" in out
    saved = json.loads((tmp_path / "prior" / QUALITY_FILE).read_text())
    assert len(saved["warnings"]) >= 2 and any("clean held-out poses" in w or "steps" in w for w in saved["warnings"])
    assert out.rstrip().splitlines()[-1].startswith("wrote ")
    # the checkpoint knows its training set: generate needs no --data
    assert (
        main(["generate", "--model", str(tmp_path / "prior"), "--n", "3", "--max-steps", "3", "--out", str(tmp_path / "g.npz"), "--quiet"])
        == 0
    )
    assert f"the checkpoint's training set {train}" in capsys.readouterr().out
    assert PoseSet.load(tmp_path / "g.npz").provenance["generated"]["data"] == str(train)


def test_denoise_warns_when_a_poor_prior_moves_clean_input_far(tmp_path, capsys):

    poses = PoseSet.from_asset("hand-train")
    poses.subset(list(range(0, 3000, 10))).save(tmp_path / "few.npz")
    train = tmp_path / "train.npz"
    assert main(["make-training-set", str(tmp_path / "few.npz"), "--samples", "500", "--out", str(train), "--quiet"]) == 0
    assert (
        main(
            [
                "train",
                str(train),
                "--out",
                str(tmp_path / "prior"),
                "--epochs",
                "1",
                "--finetune-epochs",
                "1",
                "--batch-size",
                "64",
                "--encoder-hidden",
                "4",
                "--encoder-out",
                "4",
                "--decoder",
                "8",
                "--quiet",
            ]
        )
        == 0
    )
    capsys.readouterr()
    clean = tmp_path / "clean.npz"
    PoseSet.from_asset("hand-val").subset(list(range(0, 1000, 50))).save(clean)
    assert main(["denoise", str(clean), "--model", str(tmp_path / "prior"), "--out", str(tmp_path / "d.npz"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "warning: the input looked clean to the prior" in out and out.rstrip().splitlines()[-1].startswith("wrote ")
    # the shipped prior leaves the same clean poses where they are, without a warning
    assert main(["denoise", str(clean), "--model", "hand", "--out", str(tmp_path / "s.npz"), "--quiet"]) == 0
    assert "warning" not in capsys.readouterr().out
