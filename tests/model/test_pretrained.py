"""The shipped priors: they load, fit their data, and stay small."""

from __future__ import annotations

import pytest
import torch

from nrdf_manifolds import PoseSet
from nrdf_manifolds.labels.knn import PoseIndex
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.checkpoint import pretrained_folder

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # small tensors; see conftest


@pytest.mark.parametrize("name, K", [("body", 20), ("hand", 16)])
def test_shipped_prior_fits_its_data(name, K):
    model = NRDF.from_pretrained(name)
    train = PoseSet.from_asset(f"{name}-train")
    val = PoseSet.from_asset(f"{name}-val")
    assert model.num_joints == K and model.joint_names == train.joint_names
    with torch.no_grad():
        # Data poses, seen and unseen, are on the zero set.
        assert float(model(model.select(train)[::10]).median()) < 0.02
        assert float(model(model.select(val)).median()) < 0.05
        # Fresh noisy poses around the training data: distances within 15 % (median).
        noisy = sample(train.quaternions, 600, generator=torch.Generator().manual_seed(7))
        labels, _ = PoseIndex(train.quaternions, norm="l2").query(noisy.poses, candidates=1000)

        pred = model(train.to_local(noisy.poses))
        rel = ((pred - labels[:, 0]).abs() / labels[:, 0]).median()
        assert float(rel) < 0.15, float(rel)


@pytest.mark.parametrize("name", ["body", "hand"])
def test_shipped_prior_files(name):
    folder = pretrained_folder(name)
    assert (folder / "model.safetensors").stat().st_size < 10e6
    card = (folder / "MODEL_CARD.md").read_text()
    assert "Validation" in card and "CC BY-NC" in card and "build_priors" in card
