"""Gradient prediction and FM-Grad: direction priors trained briefly on a slice of real hand poses."""

from __future__ import annotations

import math

import pytest
import torch

from nrdf_manifolds.baselines import PosePrior, VAEPrior, load_baseline
from nrdf_manifolds.baselines.direction import (
    DirectionSettings,
    FlowMatchingPrior,
    GradientPredictionPrior,
    _direction_loss,
    fit_flow_matching,
    fit_gradient_prediction,
    flow_matching_target,
)
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.errors import BaselineFileError, InputTypeError, PoseError
from nrdf_manifolds.labels.knn import exact_search
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.math import random_quaternion
from nrdf_manifolds.math.sphere import geodesic, project_tangent, sphere_log

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SETTINGS = DirectionSettings(hidden=64, embed=32, samples=4000, epochs=3, batch_size=128, seed=0)
FITS = {"gradient prediction": fit_gradient_prediction, "FM-Grad": fit_flow_matching}


@pytest.fixture(scope="module")
def data():
    train = PoseSet.from_asset("hand-train").subset(slice(0, 5844, 3))  # 1948 poses
    val = PoseSet.from_asset("hand-val").subset(slice(0, 1000, 5)).local_quaternions()
    g = torch.Generator().manual_seed(3)
    noisy = sample(val, 64, method="alg1", sigma=math.pi / 4, generator=g).poses
    return train, val, noisy


@pytest.fixture(scope="module", params=list(FITS))
def fitted(request, data):
    train = data[0]
    return request.param, FITS[request.param](train, SETTINGS, progress=False)


def _held_out_cosine(prior, train, noisy) -> float:
    """Mean cosine between the predicted direction and the exact one to the nearest training pose."""
    data = prior.recenter(train.local_quaternions())
    y = prior.recenter(noisy)
    exact = sphere_log(y, data[exact_search(data, y, 1, norm="l2")[1][:, 0]])
    with torch.no_grad():
        v = prior(noisy)
    return float(torch.nn.functional.cosine_similarity(v.flatten(1), exact.flatten(1), dim=-1).mean())


def test_training_turns_the_predicted_direction_towards_the_data(fitted, data):
    name, prior = fitted
    train, _, noisy = data
    untrained = type(prior)(prior.joint_names, settings=SETTINGS, reference=prior.reference)
    before, after = _held_out_cosine(untrained, train, noisy), _held_out_cosine(prior, train, noisy)
    # Held-out poses the network never saw: an untrained net points anywhere (cos ~ 0).
    assert abs(before) < 0.3 and after > before + 0.35, (name, before, after)
    history = prior.provenance["fit"]["final"]
    assert history["cosine"] > 0.5


def test_denoising_moves_noisy_poses_towards_the_data(fitted, data):
    name, prior = fitted
    train, _, noisy = data
    out = prior.denoise(noisy)
    assert out.poses.shape == noisy.shape and out.steps.shape == (noisy.shape[0],)
    assert torch.isfinite(out.poses).all() and (out.poses[..., 0] >= 0).all()
    torch.testing.assert_close(out.poses.norm(dim=-1), torch.ones(noisy.shape[:2]))
    assert int(out.steps.max()) <= out.max_steps == SETTINGS.step_cap == 800
    assert out.history.shape[1] == noisy.shape[0]
    local = train.local_quaternions()
    before = exact_search(local, noisy, 1, norm="l2")[0].mean()
    after = exact_search(local, out.poses, 1, norm="l2")[0].mean()
    assert after < 0.6 * before, (name, float(before), float(after))
    capped = prior.denoise(noisy, max_steps=5)
    assert int(capped.steps.max()) <= 5


def test_samples_are_unit_quaternions_and_reproducible(fitted):
    _, prior = fitted
    a = prior.sample(6, torch.Generator().manual_seed(1))
    b = prior.sample(6, torch.Generator().manual_seed(1))
    assert a.shape == (6, prior.num_joints, 4) and torch.equal(a, b)
    torch.testing.assert_close(a.norm(dim=-1), torch.ones(6, prior.num_joints))
    assert (a[..., 0] >= 0).all() and prior.sample(0).shape == (0, prior.num_joints, 4)


def test_no_cost_function_is_said_plainly(fitted, data):
    _, prior = fitted
    assert not prior.HAS_COST and prior.DENOISES
    with pytest.raises(InputTypeError, match="no cost function"):
        prior.cost(data[2][:2])


def test_flow_matching_target_is_the_velocity_of_the_remaining_geodesic(gen):
    """Closed form on one joint: on the great circle theta(s) = cos(s) a + sin(s) w (w a unit
    tangent at a), the point at t of the way to theta(L) has Log towards it equal to
    (1 - t) L (-sin(tL) a + cos(tL) w)."""
    a = random_quaternion(200, generator=gen, dtype=torch.float64)
    w = project_tangent(a, torch.randn(200, 4, generator=gen, dtype=torch.float64))
    w = w / w.norm(dim=-1, keepdim=True)
    L = torch.rand(200, 1, generator=gen, dtype=torch.float64) * 1.5  # < pi/2: the shortest arc
    b = torch.cos(L) * a + torch.sin(L) * w
    t = torch.rand(200, 1, generator=gen, dtype=torch.float64)
    theta_t = geodesic(a, b, t)
    torch.testing.assert_close(theta_t, torch.cos(t * L) * a + torch.sin(t * L) * w)
    expected = (1 - t) * L * (-torch.sin(t * L) * a + torch.cos(t * L) * w)
    torch.testing.assert_close(flow_matching_target(theta_t[:, None], b[:, None])[:, 0], expected)


def test_losses_match_their_formulas(gen):
    v = torch.randn(5, 3, 4, generator=gen, dtype=torch.float64)
    u = torch.randn(5, 3, 4, generator=gen, dtype=torch.float64)
    vf, uf = v.flatten(1), u.flatten(1)
    cos = torch.nn.functional.cosine_similarity(vf, uf, dim=-1)
    torch.testing.assert_close(_direction_loss("cosine", v, u), -cos)
    torch.testing.assert_close(_direction_loss("mse", v, u), ((vf - uf / uf.norm(dim=-1, keepdim=True)) ** 2).sum(-1))
    torch.testing.assert_close(_direction_loss("eq40", v, u), -((vf * uf).sum(-1) / (vf.norm(dim=-1) ** 2 * uf.norm(dim=-1) ** 2)).abs())
    # the cosine loss ignores the output's scale; the printed Eq. 40 does not (it favours |v| -> 0)
    torch.testing.assert_close(_direction_loss("cosine", 3 * v, u), _direction_loss("cosine", v, u))
    assert bool((_direction_loss("eq40", 0.1 * v, u) < _direction_loss("eq40", v, u)).all())


def test_numerics_at_the_identity_antipodes_and_w_zero(fitted):
    _, prior = fitted
    K = prior.num_joints
    ident = torch.zeros(1, K, 4)
    ident[..., 0] = 1
    w0 = torch.zeros(1, K, 4)
    w0[..., 1] = 1
    for x in (ident, -ident, w0, prior.reference[None].clone(), -prior.reference[None]):
        out = prior.denoise(x, max_steps=3)
        assert torch.isfinite(out.poses).all()
        with torch.no_grad():
            assert torch.isfinite(prior(x)).all()


def test_save_load_round_trip_and_refusals(fitted, tmp_path, data):
    name, prior = fitted
    folder = prior.save(tmp_path / "prior")
    back = type(prior).load(folder)
    assert isinstance(load_baseline(folder), type(prior)) and isinstance(PosePrior.load(folder), type(prior))
    for (k, a), (_, b) in zip(prior.state_dict().items(), back.state_dict().items()):
        assert torch.equal(a, b), k
    assert back.settings == prior.settings and back.joint_names == prior.joint_names
    noisy = data[2][:8]
    assert torch.equal(back.denoise(noisy, max_steps=10).poses, prior.denoise(noisy, max_steps=10).poses)
    other = GradientPredictionPrior if isinstance(prior, FlowMatchingPrior) else FlowMatchingPrior
    for kind in (other, VAEPrior):
        with pytest.raises(BaselineFileError, match=f"not a {kind.__name__}"):
            kind.load(folder)
    (folder / "prior.safetensors").write_bytes((folder / "prior.safetensors").read_bytes()[:-64])
    with pytest.raises(BaselineFileError, match="does not match"):
        type(prior).load(folder)


def test_bad_inputs(fitted):
    _, prior = fitted
    K = prior.num_joints
    with pytest.raises(PoseError, match=f"K={K}|{K}"):
        prior.denoise(torch.nn.functional.normalize(torch.randn(2, K + 1, 4), dim=-1))
    with pytest.raises(PoseError, match="unit"):
        prior.denoise(torch.ones(2, K, 4))
    bad = torch.nn.functional.normalize(torch.randn(2, K, 4), dim=-1)
    bad[0, 0, 0] = float("nan")
    with pytest.raises(PoseError, match="NaN|finite"):
        prior.denoise(bad)
    with pytest.raises(ValueError, match="n should be"):
        prior.sample(-1)
    for bad_settings in ({"hidden": 50}, {"tau": 0}, {"t0": 1.0}, {"loss": "l1"}, {"epochs": 0}, {"max_steps": 0}):
        with pytest.raises(ValueError):
            DirectionSettings(**bad_settings)
