"""The documented command that regenerates the shipped priors, end to end on a tiny recipe."""

from __future__ import annotations

import pytest
import torch

from nrdf_manifolds.labels.training_set import TrainingSet
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.checkpoint import read_config
from tools import build_priors

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_torch_thread")]

TINY = {
    "train": "hand-train",
    "val": "hand-val",
    "test": "hand-val",
    "samples": 800,
    "val_samples": 300,
    "finetune_samples": 300,
    "check_samples": 300,
    "recipe": "hand",
    "extra_args": [
        "--epochs",
        "1",
        "--finetune-epochs",
        "1",
        "--batch-size",
        "128",
        "--norm",
        "l2",
        "--encoder-hidden",
        "8",
        "--encoder-out",
        "4",
        "--decoder",
        "16",
    ],
}


@pytest.fixture
def tiny(monkeypatch, tmp_path):
    monkeypatch.setitem(build_priors.RECIPES, "hand", dict(TINY))
    monkeypatch.setattr(build_priors, "PRIORS_DIR", tmp_path / "priors")
    return tmp_path


def test_regenerates_a_prior_with_its_card(tiny):
    work = tiny / "work"
    assert build_priors.main(["--only", "hand", "--work", str(work)]) == 0
    folder = tiny / "priors" / "hand"
    model = NRDF.load(folder)
    assert model.joint_names[0].startswith("THUMB") and (folder / "loss.png").stat().st_size > 0
    facts = read_config(folder)["provenance"]["training"]
    assert facts["val_set"]["labels_split"] == "train+val" and facts["finetune_set"] == "hand-train.finetune.npz"
    # the validation labels reach the held-out poses; the train-only copy has the same samples
    union, strict = TrainingSet.load(work / "hand-train.val.npz"), TrainingSet.load(work / "hand-val-train.npz")
    assert torch.equal(union.noisy, strict.noisy) and float(union.labels().median()) < float(strict.labels().median())
    card = (folder / "MODEL_CARD.md").read_text()
    for heading in ("train and val together", "labelled against the training poses alone", "Other recordings", "In distribution"):
        assert heading in card
    assert card.count("| true distance (rad) |") == 5 and "reused" not in card  # one more: the gradient table
    assert "The field's gradient against the exact distance field's" in card and "## Quality report" in card
    # a second run reuses the sets it is told to and says so
    assert build_priors.main(["--only", "hand", "--work", str(work), "--reuse-sets"]) == 0
    assert "(hand-train.npz, hand-val-train.npz, hand-test.npz" in (folder / "MODEL_CARD.md").read_text()


def test_a_failed_training_leaves_the_installed_prior_alone(tiny, monkeypatch):
    folder = tiny / "priors" / "hand"
    folder.mkdir(parents=True)
    for name in ("model.safetensors", "config.json", "MODEL_CARD.md"):
        (folder / name).write_text(f"old {name}")
    monkeypatch.setitem(build_priors.RECIPES["hand"], "extra_args", ["--epochs", "0"])
    assert build_priors.main(["--only", "hand", "--work", str(tiny / "work")]) == 2
    assert all((folder / n).read_text() == f"old {n}" for n in ("model.safetensors", "config.json", "MODEL_CARD.md"))
