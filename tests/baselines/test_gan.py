"""The GAN-S baseline prior (spherical latent, HMR-style discriminator), trained briefly on a
slice of the shipped hand poses."""

from __future__ import annotations

import json

import pytest
import torch

from nrdf_manifolds.baselines.base import PosePrior, load_baseline
from nrdf_manifolds.baselines.fitting import seeded_init
from nrdf_manifolds.baselines.gan import GANPrior, GANSettings, fit_gan
from nrdf_manifolds.baselines.vae import VAEPrior
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.errors import BaselineFileError, PoseError, SettingError
from nrdf_manifolds.labels.knn import exact_search
from nrdf_manifolds.math import qmul, random_quaternion

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SETTINGS = GANSettings(hidden=128, joint_features=16, disc_hidden=128, epochs=6, batch_size=64, lr_g=5e-4, lr_d=5e-4, seed=0)
K = 16


def _untrained(train: PoseSet, settings: GANSettings) -> GANPrior:
    """The prior fit_gan starts from: the same seeded initialisation, no training."""
    return seeded_init(
        settings.seed,
        lambda: GANPrior(
            train.joint_names,
            latent_dim=settings.latent_dim,
            hidden=settings.hidden,
            joint_features=settings.joint_features,
            disc_hidden=settings.disc_hidden,
            loss=settings.loss,
            reference=train.reference,
        ),
    ).eval()


@pytest.fixture(scope="module")
def fitted():
    train = PoseSet.from_asset("hand-train").subset(slice(0, 5844, 3))  # 1948 poses
    val = PoseSet.from_asset("hand-val").subset(slice(0, 1000, 5)).local_quaternions()
    return fit_gan(train, SETTINGS, progress=False), train, val


def _nearest(train: torch.Tensor, samples: torch.Tensor) -> float:
    d, _ = exact_search(train, samples, 1, norm="l2")
    return float(d.mean())


def test_training_brings_samples_to_the_data_and_the_cost_separates_real_from_random(fitted, gen):
    prior, train, val = fitted
    poses = train.local_quaternions()
    before = _nearest(poses, _untrained(train, SETTINGS).sample(500, torch.Generator().manual_seed(3)))
    after = _nearest(poses, prior.sample(500, torch.Generator().manual_seed(3)))
    held_out = _nearest(poses, val)
    # Samples come to the training poses: nearest-neighbour distances fall by far more than half,
    # to within a few times the held-out real poses' own distance.
    assert after < 0.35 * before and after < 4 * held_out, (before, after, held_out)
    with torch.no_grad():
        real = prior.cost(val)
        noise = prior.cost(random_quaternion(len(val), K, generator=gen))
    assert real.shape == (len(val),) and bool((real >= 0).all()) and bool((noise >= 0).all())
    assert float(real.median()) < 0.85 * float(noise.median()), (float(real.median()), float(noise.median()))
    assert float(real.mean()) < float(noise.mean())
    # Rotation matrices do not see the quaternion's sign.
    torch.testing.assert_close(prior.cost(-val), real)
    fit = prior.provenance["fit"]
    assert fit["poses"] == len(train) and fit["settings"]["loss"] == "lsgan" and fit["settings"]["betas"] == (0.5, 0.999)
    assert set(fit["final"]) >= {"loss_d", "loss_g", "d_real", "d_fake", "epoch"}


def test_training_is_deterministic_for_a_seed(fitted):
    prior, train, _ = fitted
    again = fit_gan(train, SETTINGS, progress=False)
    for (name, a), (_, b) in zip(prior.state_dict().items(), again.state_dict().items()):
        assert torch.equal(a, b), name
    assert prior.joint_names == train.joint_names and prior.latent_dim == 32 and not prior.training


def test_latents_are_unit_vectors_and_samples_canonical_unit_quaternions(fitted):
    prior, _, _ = fitted
    z = prior.generate_latent(64, torch.Generator().manual_seed(1))
    assert z.shape == (64, 32)
    torch.testing.assert_close(torch.linalg.vector_norm(z, dim=-1), torch.ones(64))
    assert prior.generate_latent(0).shape == (0, 32)
    s = prior.sample(32, torch.Generator().manual_seed(1))
    assert s.shape == (32, K, 4) and s.dtype == torch.float32 and bool(torch.isfinite(s).all())
    torch.testing.assert_close(s.norm(dim=-1), torch.ones(32, K))
    assert bool((s[..., 0] >= 0).all())
    torch.testing.assert_close(prior.sample(32, torch.Generator().manual_seed(1)), s, rtol=0, atol=0)
    assert not torch.equal(prior.sample(32, torch.Generator().manual_seed(2)), s)
    # sample() is decode() of generate_latent() with the same generator.
    torch.testing.assert_close(prior.decode(prior.generate_latent(32, torch.Generator().manual_seed(1))).detach(), s)
    assert prior.decode(z.reshape(4, 16, 32)).shape == (4, 16, K, 4)
    assert prior.discriminate(s).shape == (32, K + 1)
    with pytest.raises(ValueError, match=r"\(\.\.\., 32\)"):
        prior.decode(torch.zeros(3, 5))
    with pytest.raises(ValueError, match="non-negative int"):
        prior.sample(-1)


def test_gradients_are_finite_at_the_identity_and_at_w_zero(fitted):
    prior, _, _ = fitted
    ident = torch.zeros(2, K, 4)
    ident[..., 0] = 1
    half_turn = torch.tensor([0.0, 0.0, 1.0, 0.0]).expand(2, K, 4)
    for x in (ident, prior.reference.expand(2, K, 4), half_turn, qmul(prior.reference, half_turn)):
        x = x.clone().requires_grad_(True)
        c = prior.cost(x)
        assert c.shape == (2,) and bool((c >= 0).all())
        c.sum().backward()
        assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_save_load_round_trip_and_refusals(fitted, tmp_path):
    prior, _, val = fitted
    folder = prior.save(tmp_path / "gan")
    back = GANPrior.load(folder)
    assert isinstance(load_baseline(folder), GANPrior) and isinstance(PosePrior.load(folder), GANPrior)
    assert prior.state_dict().keys() == back.state_dict().keys()
    for (name, a), (_, b) in zip(prior.state_dict().items(), back.state_dict().items()):
        assert torch.equal(a, b), name
    assert back._settings() == prior._settings() and back.joint_names == prior.joint_names
    assert back.provenance == json.loads(json.dumps(prior.provenance))
    with torch.no_grad():
        torch.testing.assert_close(back.cost(val[:10]), prior.cost(val[:10]), rtol=0, atol=0)
    torch.testing.assert_close(
        back.sample(8, torch.Generator().manual_seed(5)), prior.sample(8, torch.Generator().manual_seed(5)), rtol=0, atol=0
    )
    with pytest.raises(BaselineFileError, match="not a VAEPrior"):
        VAEPrior.load(folder)
    config = json.loads((folder / "config.json").read_text())
    config["settings"]["disc_hidden"] = 64
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(BaselineFileError, match="shape"):
        GANPrior.load(folder)
    config["settings"]["disc_hidden"] = prior.disc_hidden
    config["settings"]["loss"] = "wasserstein"
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(BaselineFileError, match="invalid settings"):
        GANPrior.load(folder)
    folder = prior.save(tmp_path / "gan2")
    (folder / "prior.safetensors").write_bytes((folder / "prior.safetensors").read_bytes()[:-100])
    with pytest.raises(BaselineFileError, match="does not match"):
        GANPrior.load(folder)


def test_the_nonsaturating_loss_trains_and_its_cost_is_non_negative(fitted, tmp_path):
    _, train, val = fitted
    settings = GANSettings(hidden=32, joint_features=8, disc_hidden=32, epochs=1, batch_size=256, loss="nonsaturating")
    prior = fit_gan(train.subset(slice(0, 512)), settings, progress=False)
    c = prior.cost(val[:20])
    assert c.shape == (20,) and bool(torch.isfinite(c).all()) and bool((c >= 0).all())
    expected = torch.nn.functional.softplus(-prior.discriminate(val[:20])).sum(-1)
    torch.testing.assert_close(c, expected)
    back = GANPrior.load(prior.save(tmp_path / "ns"))
    assert back.loss == "nonsaturating"


def test_bad_inputs(fitted):
    prior, train, _ = fitted
    with pytest.raises(PoseError, match="16"):
        prior.cost(torch.ones(3, 20, 4) / 2)
    with pytest.raises(PoseError, match="non-unit"):
        prior.cost(torch.ones(3, K, 4))
    nan = torch.ones(3, K, 4) / 2
    nan[1, 2, 0] = float("nan")
    with pytest.raises(PoseError, match="NaN"):
        prior.cost(nan)
    with pytest.raises(PoseError, match="NaN"):
        prior.discriminate(nan)
    for bad, word in (
        (dict(latent_dim=1), "latent_dim"),
        (dict(hidden=0), "hidden"),
        (dict(joint_features=0), "joint_features"),
        (dict(disc_hidden=2.5), "disc_hidden"),
        (dict(epochs=0), "epochs"),
        (dict(batch_size=0), "batch_size"),
        (dict(loss="wgan"), "loss"),
        (dict(lr_g=0), "lr_g"),
        (dict(lr_d=float("nan")), "lr_d"),
        (dict(min_lr=1.0), "min_lr"),
        (dict(betas=(0.5, 1.0)), "betas"),
        (dict(betas=(0.5,)), "betas"),
        (dict(ema_decay=1.0), "ema_decay"),
        (dict(device="tpu"), "device"),
    ):
        with pytest.raises(ValueError, match=word):
            GANSettings(**bad)
    with pytest.raises(ValueError, match="loss"):
        GANPrior(train.joint_names, loss="wgan")
    with pytest.raises(TypeError, match="GANSettings"):
        fit_gan(train, object(), progress=False)


def test_cuda_training_returns_a_cpu_prior_or_is_refused_without_cuda(fitted):
    """On a GPU machine: trains there and returns CPU tensors; elsewhere the clear refusal, before any work."""
    _, train, val = fitted
    settings = GANSettings(hidden=32, joint_features=8, disc_hidden=32, epochs=1, batch_size=256, device="cuda")
    if not torch.cuda.is_available():
        with pytest.raises(SettingError, match="CUDA is not available"):
            fit_gan(train, settings, progress=False)
        return
    prior = fit_gan(train.subset(slice(0, 512)), settings, progress=False)
    assert all(t.device.type == "cpu" for t in prior.state_dict().values())
    assert torch.isfinite(prior.cost(val[:10])).all() and prior.sample(4).shape == (4, K, 4)
