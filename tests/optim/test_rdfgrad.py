"""RDFGrad on exact distance fields (DESIGN.md section 3): one step on L2, Polyak on L1."""

from __future__ import annotations

import copy
import math

import geoopt
import pytest
import torch

from nrdf_manifolds import ProductQuaternion, ProductQuaternionExact
from nrdf_manifolds.math import pose_distance, qexp
from nrdf_manifolds.optim import RDFGrad

K = 8


def _rotations(n: int, max_deg: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    axis = torch.nn.functional.normalize(torch.randn(n, K, 3, generator=g, dtype=torch.float64), dim=-1)
    angle = math.radians(max_deg) * torch.rand(n, K, 1, generator=g, dtype=torch.float64)
    return qexp(axis * angle / 2)


def _run(param, opt, target, norm, steps):
    history = []

    def closure():
        opt.zero_grad()
        f = pose_distance(param, target, norm)
        f.sum().backward()
        return f

    for _ in range(steps):
        history.append(opt.step(closure).detach().clone())
    return history


@pytest.mark.parametrize("rgrad", ["exact", "prop2"])
def test_one_step_lands_on_an_exact_l2_field(rgrad):
    start, target = _rotations(5, 60, 0), _rotations(5, 60, 1)
    x = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternion(K, rgrad=rgrad))
    opt = RDFGrad([x], alpha=1.0)
    history = _run(x, opt, target, "l2", 2)
    if rgrad == "exact":  # the exact gradient points along the geodesic: one step suffices
        assert float(history[1].max()) < 1e-6
    else:  # Prop. 2 is rotated off the geodesic: a descent, not a landing
        assert float(history[1].max()) < float(history[0].min())
    ProductQuaternion(K).assert_check_point_on_manifold(x)


def test_every_pose_gets_its_own_step():
    start = _rotations(4, 90, 2)
    target = _rotations(4, 90, 3)
    x = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternion(K, rgrad="exact"))
    history = _run(x, RDFGrad([x]), target, "l2", 1)
    assert float(history[0].std()) > 0.05  # different distances ...
    assert float(pose_distance(x.detach(), target, "l2").max()) < 1e-6  # ... each corrected in one step


def test_l1_field_needs_the_polyak_step():
    start, target = _rotations(6, 90, 4), _rotations(6, 90, 5)
    eq8 = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(K, rgrad="exact"))
    polyak = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(K, rgrad="exact"))
    h8 = _run(eq8, RDFGrad([eq8], alpha=1.0, tol=0), target, "l1", 30)
    hp = _run(polyak, RDFGrad([polyak], step="polyak", tol=0), target, "l1", 200)
    assert float(h8[-1].mean()) > 0.5 * float(h8[0].mean())  # Eq. 8 overshoots by sqrt(K)
    assert float(hp[-1].max()) < 1e-3


def test_converged_poses_stop_moving_and_count_their_steps():
    start, target = _rotations(3, 60, 6), _rotations(3, 60, 7)
    start[0] = target[0]  # already on the zero set
    x = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternion(K, rgrad="exact"))
    opt = RDFGrad([x], tol=1e-5)
    _run(x, opt, target, "l2", 4)
    frozen = x.detach().clone()
    _run(x, opt, target, "l2", 2)
    assert torch.equal(x.detach(), frozen)
    assert not bool(opt.active(x).any())
    assert opt.steps_taken(x).tolist()[1:] == [2, 2]  # moved once, then confirmed no change


def test_zero_gradient_gives_no_nan():
    target = _rotations(2, 30, 8)
    x = geoopt.ManifoldParameter(target.clone(), manifold=ProductQuaternion(K, rgrad="prop2"))
    _run(x, RDFGrad([x], per_joint=True), target, "l2", 2)
    assert torch.isfinite(x).all()


def test_state_dict_round_trip():
    start, target = _rotations(3, 90, 9), _rotations(3, 90, 10)
    a = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternion(K, rgrad="exact"))
    opt_a = RDFGrad([a], step="polyak", alpha=0.5)
    _run(a, opt_a, target, "l1", 3)
    b = geoopt.ManifoldParameter(a.detach().clone(), manifold=a.manifold)
    opt_b = RDFGrad([b], step="polyak", alpha=0.5)
    opt_b.load_state_dict(copy.deepcopy(opt_a.state_dict()))
    _run(a, opt_a, target, "l1", 3)
    _run(b, opt_b, target, "l1", 3)
    assert torch.equal(a.detach(), b.detach())
    assert torch.equal(opt_a.steps_taken(a), opt_b.steps_taken(b))


def test_bad_use_is_rejected():
    x = geoopt.ManifoldParameter(_rotations(2, 30, 11), manifold=ProductQuaternion(K))
    with pytest.raises(TypeError, match="ManifoldParameter"):
        RDFGrad([torch.nn.Parameter(torch.randn(2, K, 4))])
    with pytest.raises(ValueError, match="alpha must be positive"):
        RDFGrad([x], alpha=0)
    with pytest.raises(ValueError, match="per_joint"):
        RDFGrad([x], step="polyak", per_joint=True)
    with pytest.raises(ValueError, match="needs a closure"):
        RDFGrad([x]).step()
    opt = RDFGrad([x])

    def bad_closure():
        opt.zero_grad()
        f = pose_distance(x, x.detach(), "l2").sum()
        f.backward()
        return f

    with pytest.raises(ValueError, match=r"one per pose"):
        opt.step(bad_closure)
