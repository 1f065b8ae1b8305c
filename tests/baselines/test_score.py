"""The score-based baselines GFPose-Q and GFPose-A, trained briefly on a slice of the shipped hand poses."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import pytest
import torch

from nrdf_manifolds.baselines.base import PosePrior, load_baseline
from nrdf_manifolds.baselines.score import ScorePrior, ScoreSettings, fit_gfpose_a, fit_rotations, fit_score
from nrdf_manifolds.baselines.vae import VAEPrior
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.errors import BaselineFileError, InputTypeError, PoseError
from nrdf_manifolds.math.quaternion import identity

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SETTINGS = ScoreSettings(
    hidden=128, embed=32, epochs=10, batch_size=128, lr=3e-3, warmup=10, ema_decay=0.9, sample_steps=25, denoise_steps=10, seed=0
)
REPS = ["quaternion", "positions"]


@pytest.fixture(scope="module")
def data():
    train = PoseSet.from_asset("hand-train").subset(slice(0, 5844, 3))  # 1948 poses
    val = PoseSet.from_asset("hand-val").subset(slice(0, 1000, 2)).local_quaternions()
    return train, val


@pytest.fixture(scope="module", params=REPS)
def fitted(request, data):
    train, val = data
    settings = replace(SETTINGS, representation=request.param)
    return fit_score(train, settings, progress=False), settings


def _dsm(prior, val):
    with torch.no_grad():
        return sum(float(prior.dsm_loss(val, torch.Generator().manual_seed(i))) for i in range(3)) / 3


def test_training_lowers_the_held_out_dsm_loss(fitted, data):
    prior, settings = fitted
    train, val = data
    untrained = fit_score(train, replace(settings, epochs=0), progress=False)
    before, after = _dsm(untrained, val), _dsm(prior, val)
    # Measured: 1.42 -> 0.47 (quaternion), 1.39 -> 0.34 (positions).
    assert after < 0.5 * before, (before, after)
    assert prior.provenance["fit"]["poses"] == len(train) and prior.provenance["fit"]["epochs"] == 10
    assert prior.provenance["fit"]["final"]["loss"] < 1
    # Standardised training data: zero mean, unit variance on average over the dimensions (one
    # scale) or in each ("per-dim").
    poses = train.local_quaternions()
    with torch.no_grad():
        x = prior.encode(poses)
        per_dim = fit_score(train, replace(settings, epochs=0, standardise="per-dim"), progress=False).encode(poses)
    torch.testing.assert_close(x.mean(0), torch.zeros(prior.dim), atol=1e-4, rtol=0)
    assert abs(float(x.var(0).mean()) - 1) < 1e-4 and float(x.var(0).max()) > 1.5
    assert bool(torch.all(prior.std == prior.std[0]))
    torch.testing.assert_close(per_dim.mean(0), torch.zeros(prior.dim), atol=1e-4, rtol=0)
    spread = per_dim.std(0)
    floored = spread < 0.99  # the dimensions that barely vary keep their small spread (std floor)
    torch.testing.assert_close(spread[~floored], torch.ones(int((~floored).sum())), atol=1e-4, rtol=0)
    if settings.representation == "quaternion":
        assert bool(floored.any())


def test_training_is_deterministic_for_a_seed(data):
    train, _ = data
    settings = replace(SETTINGS, epochs=2)
    a, b = fit_score(train, settings, progress=False), fit_score(train, settings, progress=False)
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(x, y), name


def test_dimensions_of_the_two_representations(fitted):
    prior, settings = fitted
    assert prior.representation == settings.representation
    assert not prior.HAS_COST and prior.DENOISES
    if settings.representation == "quaternion":
        assert prior.dim == 4 * 16
    else:
        # The 17 hand joints less the wrist (origin) and its five children (fixed rest offsets).
        assert prior.dim == 3 * 11 and len(prior.moving_joints) == 11
    with pytest.raises(InputTypeError, match="no cost"):
        prior.cost(prior.reference[None])


def test_sample_and_denoise_give_unit_canonical_poses_reproducibly(fitted, data):
    prior, _ = fitted
    _, val = data
    s = prior.sample(16, torch.Generator().manual_seed(3))
    assert s.shape == (16, 16, 4) and s.dtype == torch.float32 and bool(torch.isfinite(s).all())
    torch.testing.assert_close(s.norm(dim=-1), torch.ones(16, 16))
    assert bool((s[..., 0] >= 0).all())
    assert torch.equal(prior.sample(16, torch.Generator().manual_seed(3)), s)
    assert not torch.equal(prior.sample(16, torch.Generator().manual_seed(4)), s)
    assert prior.sample(0).shape == (0, 16, 4)
    noisy = val[:12]
    out = prior.denoise(noisy, generator=torch.Generator().manual_seed(0))
    assert out.poses.shape == (12, 16, 4) and bool(torch.isfinite(out.poses).all())
    torch.testing.assert_close(out.poses.norm(dim=-1), torch.ones(12, 16))
    assert bool((out.poses[..., 0] >= 0).all())
    assert out.method == "probability-flow" and out.max_steps == 10
    assert torch.equal(out.steps, torch.full((12,), 10, dtype=torch.int64))
    assert out.history.shape == (10, 12) and bool((out.history >= 0).all())
    assert torch.equal(prior.denoise(noisy).poses, out.poses)
    assert prior.denoise(noisy, t0=0.5, steps=3).history.shape == (3, 12)


def test_positions_sampling_and_fit(data):
    train, _ = data
    prior = fit_gfpose_a(train, replace(SETTINGS, epochs=1), progress=False)
    pos = prior.sample_positions(5, torch.Generator().manual_seed(0), steps=5)
    assert pos.shape == (5, 17, 3) and bool(torch.isfinite(pos).all())
    # The fixed joints are where the rest pose has them: the wrist at the origin and its children.
    rest = prior.positions(identity(1, 16))
    fixed = [j for j in range(17) if j not in prior.moving_joints]
    assert fixed == [0, 1, 5, 8, 11, 14]
    torch.testing.assert_close(pos[:, fixed], rest.expand(5, 17, 3)[:, fixed])
    # sample() is the fit of sample_positions() (same generator draws).
    q = prior.sample(5, torch.Generator().manual_seed(0), steps=5)
    torch.testing.assert_close(q, fit_rotations(prior.skeleton, pos, prior.joint_names, prior.reference))
    leaves = [k for k, j in enumerate(prior.skeleton.indices(prior.joint_names)) if not prior.skeleton.children(j)]
    torch.testing.assert_close(q[:, leaves], prior.reference[leaves].expand(5, len(leaves), 4))
    # denoise() is the fit of denoise_positions().
    val = PoseSet.from_asset("hand-val").local_quaternions()[:6]
    den = prior.denoise_positions(val, t0=0.3, steps=4)
    assert den.shape == (6, 17, 3)
    torch.testing.assert_close(
        prior.denoise(val, t0=0.3, steps=4).poses, fit_rotations(prior.skeleton, den, prior.joint_names, prior.reference)
    )
    q_prior = ScorePrior(prior.joint_names, ScoreSettings(hidden=32, embed=32))
    with pytest.raises(ValueError, match="positions representation"):
        q_prior.sample_positions(2)
    with pytest.raises(ValueError, match="positions representation"):
        q_prior.denoise_positions(val)
    with pytest.raises(ValueError, match="no skeleton"):
        q_prior.positions(q)
    with pytest.raises(ValueError, match="skeleton"):
        fit_score(train.local_quaternions()[:50], replace(SETTINGS, representation="positions"), joint_names=train.joint_names)


# ---------------------------------------------------------------- files
def test_save_load_round_trip_and_refusals(fitted, data, tmp_path):
    prior, settings = fitted
    _, val = data
    folder = prior.save(tmp_path / "score")
    back = ScorePrior.load(folder)
    assert isinstance(load_baseline(folder), ScorePrior) and isinstance(PosePrior.load(folder), ScorePrior)
    assert list(back.state_dict()) == list(prior.state_dict())
    for (name, a), (_, b) in zip(prior.state_dict().items(), back.state_dict().items()):
        assert torch.equal(a, b), name
    assert back.settings == prior.settings and back.joint_names == prior.joint_names and back.dim == prior.dim
    if settings.representation == "positions":
        assert back.skeleton.to_dict() == prior.skeleton.to_dict() and back.moving_joints == prior.moving_joints
    assert torch.equal(back.sample(4, torch.Generator().manual_seed(1)), prior.sample(4, torch.Generator().manual_seed(1)))
    assert torch.equal(back.denoise(val[:4]).poses, prior.denoise(val[:4]).poses)
    with pytest.raises(BaselineFileError, match="not a VAEPrior"):
        VAEPrior.load(folder)
    config = json.loads((folder / "config.json").read_text())
    config["settings"]["score"]["hidden"] = 96
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(BaselineFileError, match="shape"):
        ScorePrior.load(folder)
    config["settings"]["score"]["hidden"] = 50
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(BaselineFileError, match="multiple of 32"):
        ScorePrior.load(folder)
    folder = prior.save(tmp_path / "score2")
    (folder / "prior.safetensors").write_bytes((folder / "prior.safetensors").read_bytes()[:-64])
    with pytest.raises(BaselineFileError, match="does not match"):
        ScorePrior.load(folder)
    # Edited tensors with a matching hash: NaN weights, a non-positive std.
    from safetensors.torch import load_file, save_file

    from nrdf_manifolds.files import file_sha256

    for key, value, message in (("net.out.weight", float("nan"), "NaN"), ("std", 0.0, "std")):
        folder = prior.save(tmp_path / f"score-{key}")
        tensors = load_file(str(folder / "prior.safetensors"))
        tensors[key].view(-1)[0] = value
        save_file(tensors, str(folder / "prior.safetensors"))
        config = json.loads((folder / "config.json").read_text())
        config["weights_sha256"] = file_sha256(folder / "prior.safetensors")
        (folder / "config.json").write_text(json.dumps(config))
        with pytest.raises(BaselineFileError, match=message):
            ScorePrior.load(folder)


# ---------------------------------------------------------------- bad input
def test_bad_poses_are_refused(fitted):
    prior, _ = fitted
    good = prior.reference.expand(3, 16, 4).clone()
    with pytest.raises(PoseError, match="16"):
        prior.denoise(torch.ones(3, 20, 4) / 2)
    with pytest.raises(PoseError, match="non-unit"):
        prior.denoise(good * 1.1)
    bad = good.clone()
    bad[1, 2, 0] = float("nan")
    with pytest.raises(PoseError, match="NaN"):
        prior.denoise(bad)
    with pytest.raises(PoseError, match="poses"):
        prior.dsm_loss(torch.ones(3, 16, 3))
    with pytest.raises(PoseError, match="batch"):
        prior.denoise(good[0])
    with pytest.raises(ValueError, match="t0"):
        prior.denoise(good, t0=0.0)
    with pytest.raises(ValueError, match="non-negative int"):
        prior.sample(-1)


@pytest.mark.parametrize(
    "change,match",
    [
        ({"representation": "angles"}, "representation"),
        ({"hidden": 100}, "multiple of 32"),
        ({"embed": 0}, "embed"),
        ({"dropout": 1.0}, "dropout"),
        ({"beta_min": 30.0}, "beta_min"),
        ({"eps": 0.0}, "eps"),
        ({"epochs": -1}, "epochs"),
        ({"steps": 0}, "steps"),
        ({"lr": 0.0}, "lr"),
        ({"min_lr": 1.0}, "min_lr"),
        ({"ema_decay": 1.0}, "ema_decay"),
        ({"grad_clip": 0.0}, "grad_clip"),
        ({"denoise_t": 1e-4}, "denoise_t"),
        ({"sample_steps": 2.5}, "sample_steps"),
        ({"device": "tpu"}, "device"),
    ],
)
def test_invalid_settings(change, match):
    with pytest.raises(ValueError, match=match):
        ScoreSettings(**change)


def test_the_gfpose_preset_and_training_length():
    g = ScoreSettings.gfpose("positions")
    assert (g.representation, g.hidden, g.embed, g.blocks, g.dropout) == ("positions", 1024, 512, 2, 0.25)
    assert (g.beta_min, g.beta_max, g.eps, g.sampling_eps, g.batch_size) == (0.1, 20.0, 1e-5, 1e-3, 1000)
    assert (g.lr, g.min_lr, g.warmup, g.grad_clip, g.ema_decay, g.sample_steps) == (2e-4, 2e-4, 5000, 1.0, 0.9999, 1000)
    s = ScoreSettings(steps=100, batch_size=256)
    assert s.training_epochs(24128) == math.ceil(100 / 95) and s.training_epochs(1000) == 25
    assert replace(s, epochs=3).training_epochs(10) == 3


def test_training_on_cuda_trains_there_or_is_refused_without_cuda(data):
    """On a GPU machine: trains there and returns CPU tensors; elsewhere the clear refusal."""
    train, _ = data
    settings = replace(SETTINGS, device="cuda", steps=2, epochs=None)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            fit_score(train, settings, progress=False)
        return
    prior = fit_score(train, settings, progress=False)
    assert all(t.device.type == "cpu" for t in prior.state_dict().values())
