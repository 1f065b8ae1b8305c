"""The VPoser-style VAE baseline prior, trained briefly on a slice of the shipped hand poses."""

from __future__ import annotations

import json

import pytest
import torch

from nrdf_manifolds.baselines import GMMPrior, PosePrior, VAEPrior, VAESettings, fit_vae, load_baseline
from nrdf_manifolds.baselines.vae import matrix_to_6d, sixd_to_matrix
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.errors import BaselineFileError, PoseError
from nrdf_manifolds.math import qmul, random_quaternion, to_matrix

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SETTINGS = VAESettings(latent_dim=8, hidden=64, epochs=4, batch_size=128, seed=0)


@pytest.fixture(scope="module")
def fitted():
    train = PoseSet.from_asset("hand-train").subset(slice(0, 5844, 3))  # 1948 poses
    val = PoseSet.from_asset("hand-val").subset(slice(0, 1000, 5)).local_quaternions()
    return fit_vae(train, SETTINGS, progress=False), train, val


def test_six_d_round_trip(gen):
    m = to_matrix(random_quaternion(50, generator=gen, dtype=torch.float64))
    torch.testing.assert_close(sixd_to_matrix(matrix_to_6d(m)), m)
    r = sixd_to_matrix(torch.randn(50, 6, generator=gen, dtype=torch.float64))
    torch.testing.assert_close(r @ r.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(50, 3, 3))
    torch.testing.assert_close(torch.linalg.det(r), torch.ones(50, dtype=torch.float64))


def test_training_is_deterministic_for_a_seed(fitted):
    prior, train, _ = fitted
    again = fit_vae(train, SETTINGS, progress=False)
    for (name, a), (_, b) in zip(prior.state_dict().items(), again.state_dict().items()):
        assert torch.equal(a, b), name
    assert prior.joint_names == train.joint_names and prior.latent_dim == 8
    assert prior.provenance["fit"]["poses"] == len(train)


def test_encode_decode_shapes_and_unit_samples(fitted, gen):
    prior, _, val = fitted
    mu, logvar = prior.encode(val[:7])
    assert mu.shape == logvar.shape == (7, 8)
    poses = prior.decode(mu)
    assert poses.shape == (7, 16, 4)
    s = prior.sample(32, torch.Generator().manual_seed(1))
    assert s.shape == (32, 16, 4) and s.dtype == torch.float32
    torch.testing.assert_close(s.norm(dim=-1), torch.ones(32, 16))
    assert bool((s[..., 0] >= 0).all())
    torch.testing.assert_close(prior.sample(32, torch.Generator().manual_seed(1)), s)
    with pytest.raises(ValueError, match=r"\(\.\.\., 8\)"):
        prior.decode(torch.zeros(3, 5))


def test_cost_is_lower_on_held_out_data_than_on_random_poses(fitted, gen):
    prior, _, val = fitted
    with torch.no_grad():
        held_out = prior.cost(val)
        noise = prior.cost(random_quaternion(len(val), 16, generator=gen))
    assert held_out.shape == (len(val),) and bool((held_out >= 0).all())
    assert float(held_out.median()) < 0.1 * float(noise.median())
    assert float(held_out.max()) < float(noise.min())
    # Rotation matrices do not see the quaternion's sign.
    flipped = -val
    torch.testing.assert_close(prior.cost(flipped), held_out)


def test_gradients_are_finite_at_the_identity_and_at_w_zero(fitted):
    prior, _, _ = fitted
    ident = torch.zeros(2, 16, 4)
    ident[..., 0] = 1
    half_turn = torch.tensor([0.0, 0.0, 1.0, 0.0]).expand(2, 16, 4)
    for x in (ident, prior.reference.expand(2, 16, 4), half_turn, qmul(prior.reference, half_turn)):
        x = x.clone().requires_grad_(True)
        prior.cost(x).sum().backward()
        assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_save_load_round_trip_and_refusals(fitted, tmp_path):
    prior, _, val = fitted
    folder = prior.save(tmp_path / "vae")
    back = VAEPrior.load(folder)
    assert isinstance(load_baseline(folder), VAEPrior) and isinstance(PosePrior.load(folder), VAEPrior)
    for (name, a), (_, b) in zip(prior.state_dict().items(), back.state_dict().items()):
        assert torch.equal(a, b), name
    assert back.beta == prior.beta and back.latent_dim == prior.latent_dim and back.joint_names == prior.joint_names
    with torch.no_grad():
        torch.testing.assert_close(back.cost(val[:10]), prior.cost(val[:10]))
    with pytest.raises(BaselineFileError, match="not a GMMPrior"):
        GMMPrior.load(folder)
    config = json.loads((folder / "config.json").read_text())
    config["settings"]["latent_dim"] = 9
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(BaselineFileError, match="shape"):
        VAEPrior.load(folder)
    folder = prior.save(tmp_path / "vae2")
    (folder / "prior.safetensors").write_bytes((folder / "prior.safetensors").read_bytes()[:-100])
    with pytest.raises(BaselineFileError, match="does not match"):
        VAEPrior.load(folder)
    folder = prior.save(tmp_path / "vae3")
    (folder / "prior.safetensors").unlink()
    with pytest.raises(BaselineFileError, match="missing"):
        VAEPrior.load(folder)
    # A tensor file with NaN weights but a matching hash is still refused.
    from safetensors.torch import load_file, save_file

    folder = prior.save(tmp_path / "vae4")
    tensors = load_file(str(folder / "prior.safetensors"))
    tensors["encoder.0.weight"][0, 0] = float("nan")
    save_file(tensors, str(folder / "prior.safetensors"))
    config = json.loads((folder / "config.json").read_text())
    from nrdf_manifolds.files import file_sha256

    config["weights_sha256"] = file_sha256(folder / "prior.safetensors")
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(BaselineFileError, match="NaN"):
        VAEPrior.load(folder)


def test_bad_inputs(fitted):
    prior, _, _ = fitted
    with pytest.raises(PoseError, match="16"):
        prior.cost(torch.ones(3, 20, 4) / 2)
    with pytest.raises(PoseError, match="non-unit"):
        prior.cost(torch.ones(3, 16, 4))
    with pytest.raises(ValueError, match="beta"):
        VAESettings(beta=0)
    with pytest.raises(ValueError, match="epochs"):
        VAESettings(epochs=0)
