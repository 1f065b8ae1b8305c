"""The GMM baseline prior, fitted on a slice of the shipped body training poses."""

from __future__ import annotations

import json

import pytest
import torch

from nrdf_manifolds.baselines import GMMPrior, GMMSettings, PosePrior, VAEPrior, fit_gmm, load_baseline
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.errors import BaselineFileError, PoseError
from nrdf_manifolds.math import qmul, random_quaternion

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def fitted():
    train = PoseSet.from_asset("body-train").subset(slice(0, 24128, 8))  # 3016 poses, every clip
    val = PoseSet.from_asset("body-val").subset(slice(0, 4335, 20))
    prior = fit_gmm(train, GMMSettings(n_components=4, seed=0))
    return prior, train, val.local_quaternions()


def test_fit_records_the_joints_and_reference_of_the_pose_set(fitted):
    prior, train, _ = fitted
    assert isinstance(prior, PosePrior) and prior.joint_names == train.joint_names and prior.num_joints == 20
    torch.testing.assert_close(prior.reference, train.reference)
    assert prior.n_components == 4 and abs(float(prior.weights.sum()) - 1) < 1e-9
    assert prior.provenance["fit"]["poses"] == len(train)


def test_samples_are_unit_quaternions_and_reproducible(fitted):
    prior, _, _ = fitted
    a = prior.sample(64, torch.Generator().manual_seed(3))
    assert a.shape == (64, 20, 4) and a.dtype == torch.float32
    torch.testing.assert_close(a.norm(dim=-1), torch.ones(64, 20))
    assert bool((a[..., 0] >= 0).all())
    torch.testing.assert_close(prior.sample(64, torch.Generator().manual_seed(3)), a)
    assert not torch.allclose(prior.sample(64, torch.Generator().manual_seed(4)), a)
    assert prior.sample(0).shape == (0, 20, 4)


def test_cost_is_lower_on_held_out_data_than_on_random_poses(fitted, gen):
    prior, _, val = fitted
    with torch.no_grad():
        held_out = prior.cost(val)
        noise = prior.cost(random_quaternion(len(val), 20, generator=gen))
        samples = prior.cost(prior.sample(len(val), gen))
    assert held_out.shape == (len(val),)
    assert float(held_out.median()) < float(noise.min())
    assert float(samples.median()) < float(noise.min())
    # A sign flip of any joint is the same rotation.
    flipped = val * torch.where(torch.rand(val.shape[:-1] + (1,), generator=gen) < 0.5, -1.0, 1.0)
    torch.testing.assert_close(prior.cost(flipped), held_out, rtol=1e-5, atol=1e-3)


def test_cost_matches_scikit_learn(fitted):
    from sklearn.mixture import GaussianMixture

    prior, _, val = fitted
    gm = GaussianMixture(n_components=4, covariance_type="full")
    gm.weights_, gm.means_, gm.covariances_ = prior.weights.numpy(), prior.means.numpy(), prior.covariances.numpy()
    gm.precisions_cholesky_ = torch.linalg.inv(torch.linalg.cholesky(prior.covariances)).transpose(-1, -2).numpy()
    x = prior.features(val.double()).numpy()
    torch.testing.assert_close(prior.cost(val.double()), torch.from_numpy(-gm.score_samples(x)), rtol=1e-9, atol=1e-6)


def test_gradients_are_finite_at_the_identity_and_at_w_zero(fitted):
    prior, _, _ = fitted
    ident = torch.zeros(1, 20, 4, dtype=torch.float64)
    ident[..., 0] = 1
    # The reference itself re-centres to the identity; a half turn makes w = 0.
    half_turn = torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=torch.float64).expand(1, 20, 4)
    ref = prior.reference[None].double()
    points = [ref, ident, half_turn.clone(), qmul(ref, half_turn)]  # the last: w = 0 after re-centring
    for x in points:
        x = x.clone().requires_grad_(True)
        prior.cost(x).sum().backward()
        assert torch.isfinite(x.grad).all(), x


def test_save_load_round_trip_and_refusals(fitted, tmp_path):
    prior, _, val = fitted
    folder = prior.save(tmp_path / "gmm")
    back = GMMPrior.load(folder)
    assert back.joint_names == prior.joint_names and back.provenance == prior.provenance
    for name in ("weights", "means", "covariances", "reference"):
        assert torch.equal(getattr(back, name), getattr(prior, name))
    torch.testing.assert_close(back.cost(val[:20]), prior.cost(val[:20]))
    assert isinstance(load_baseline(folder), GMMPrior) and isinstance(PosePrior.load(folder), GMMPrior)
    with pytest.raises(BaselineFileError, match="not a VAEPrior"):
        VAEPrior.load(folder)
    with pytest.raises(BaselineFileError, match="no such prior folder"):
        GMMPrior.load(tmp_path / "missing")
    # Tampered tensors: one byte changed.
    data = bytearray((folder / "prior.safetensors").read_bytes())
    data[-5] ^= 0xFF
    (folder / "prior.safetensors").write_bytes(bytes(data))
    with pytest.raises(BaselineFileError, match="does not match"):
        GMMPrior.load(folder)
    # A config for another number of components.
    folder = prior.save(tmp_path / "gmm2")
    config = json.loads((folder / "config.json").read_text())
    config["settings"]["n_components"] = 5
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(BaselineFileError, match="shape"):
        GMMPrior.load(folder)
    # Settings that would allocate without bound, or that JSON spells NaN: refused before anything is built.
    for value, message in ((10**9, r"n_components must be in \[0, 65536\]"), (float("nan"), "n_components must be a finite number")):
        config["settings"]["n_components"] = value
        (folder / "config.json").write_text(json.dumps(config))
        with pytest.raises(BaselineFileError, match=message):
            GMMPrior.load(folder)
    (folder / "config.json").write_text("{not json")
    with pytest.raises(BaselineFileError, match="corrupted"):
        GMMPrior.load(folder)


def test_bad_inputs(fitted):
    prior, train, _ = fitted
    with pytest.raises(PoseError, match="20"):
        prior.cost(torch.ones(3, 19, 4) / 2)
    with pytest.raises(PoseError, match="NaN"):
        prior.cost(torch.full((3, 20, 4), float("nan")))
    with pytest.raises(ValueError, match="non-negative int"):
        prior.sample(-1)
    with pytest.raises(ValueError, match="joint_names"):
        fit_gmm(train.local_quaternions())
    with pytest.raises(ValueError, match="n_components"):
        GMMSettings(n_components=0)


def test_a_prior_folder_with_the_old_digest_key_loads(fitted, tmp_path):
    """Priors saved before the tensor-folder format had one key name hold ``tensors_sha256``."""
    prior, _, val = fitted
    folder = prior.save(tmp_path / "old")
    config = json.loads((folder / "config.json").read_text())
    config["tensors_sha256"] = config.pop("weights_sha256")
    (folder / "config.json").write_text(json.dumps(config, indent=1))
    torch.testing.assert_close(GMMPrior.load(folder).cost(val[:5]), prior.cost(val[:5]))
