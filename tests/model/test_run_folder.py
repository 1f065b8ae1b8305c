"""A training run's folder: stale temporary files go, the kept weights of an interrupted save stay;
a diverged run's error names the settings by their Python names."""

from __future__ import annotations

from nrdf_manifolds.errors import TrainingError
from nrdf_manifolds.model.checkpoint import CONFIG, PREVIOUS, WEIGHTS
from nrdf_manifolds.model.run_folder import LOSS_CURVE, diverged, remove_stale
from nrdf_manifolds.model.settings import TrainSettings


def test_remove_stale_keeps_the_previous_weights(tmp_path):
    stale = [f".{WEIGHTS}.x1y2.tmp", f".{CONFIG}.a9.tmp", f".{LOSS_CURVE}.q.png"]
    for name in stale + [PREVIOUS, WEIGHTS, CONFIG, "notes.txt"]:
        (tmp_path / name).write_bytes(b"x")
    remove_stale(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([PREVIOUS, WEIGHTS, CONFIG, "notes.txt"])


def test_a_diverged_run_names_what_to_lower_by_its_python_name(tmp_path):
    plain = diverged(tmp_path, "epoch 2, batch 1: the loss is nan", [{"epoch": 1}], TrainSettings())
    assert isinstance(plain, TrainingError)
    assert str(plain).endswith(f"{tmp_path} keeps the checkpoint of epoch 1 (try a lower lr)")
    huge = diverged(tmp_path, "epoch 1: the weights are no longer finite", [], TrainSettings(clean_weight=1e300))
    assert "no checkpoint was written (try a lower clean_weight 1e+300)" in str(huge) and "--" not in str(huge)
