"""The pymanopt adapter: its contract, agreement with the geoopt adapter, and pymanopt's checks."""

from __future__ import annotations

import math

import numpy as np
import pymanopt
import pytest
import torch
from karcher import pymanopt_karcher_mean as P
from pymanopt.optimizers import TrustRegions
from pymanopt.tools.diagnostics import check_directional_derivative

import nrdf_manifolds
from nrdf_manifolds.errors import HessianUnavailableError, PoseError
from nrdf_manifolds.pymanopt import ProductQuaternion

K = 5


@pytest.fixture(params=["exact", "prop2"])
def manifold(request) -> ProductQuaternion:
    return ProductQuaternion(K, rgrad=request.param)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(42)


def test_basic_properties(manifold, rng):
    assert manifold.dim == 3 * K
    assert manifold.typical_dist == pytest.approx(math.sqrt(K) * math.pi / 2)
    x = manifold.random_point(rng)
    assert x.shape == (K, 4)
    np.testing.assert_allclose(np.linalg.norm(x, axis=-1), 1, atol=1e-12)
    u = manifold.random_tangent_vector(x, rng)
    assert manifold.norm(x, u) == pytest.approx(1)
    np.testing.assert_allclose((x * u).sum(-1), 0, atol=1e-12)
    np.testing.assert_array_equal(manifold.zero_vector(x), np.zeros((K, 4)))
    assert manifold.inner_product(x, u, u) == pytest.approx(manifold.norm(x, u) ** 2)
    np.testing.assert_array_equal(manifold.to_tangent_space(x, u), manifold.projection(x, u))
    assert "ProductQuaternion(K=5" in str(manifold)


def test_maps_are_consistent(manifold, rng):
    x = manifold.random_point(rng)
    y = manifold.random_point(rng)
    u = manifold.log(x, y)
    assert manifold.norm(x, u) == pytest.approx(manifold.dist(x, y))
    np.testing.assert_allclose(np.abs((manifold.exp(x, u) * y).sum(-1)), 1, atol=1e-12)
    assert manifold.dist(x, -y) == pytest.approx(manifold.dist(x, y))
    r = manifold.retraction(x, 0.1 * u)
    np.testing.assert_allclose(np.linalg.norm(r, axis=-1), 1, atol=1e-12)
    v = manifold.transport(x, r, u)
    np.testing.assert_allclose((r * v).sum(-1), 0, atol=1e-12)
    m = manifold.pair_mean(x, y)
    assert manifold.dist(m, x) == pytest.approx(manifold.dist(x, y) / 2)


@pytest.mark.parametrize("rgrad", ["exact", "prop2"])
def test_agrees_with_the_geoopt_adapter(rgrad, rng):
    npm = ProductQuaternion(K, rgrad=rgrad)
    tm = nrdf_manifolds.ProductQuaternion(K, rgrad=rgrad)
    x, y = npm.random_point(rng), npm.random_point(rng)
    g = rng.normal(size=(K, 4))
    u = npm.projection(x, g)
    xt, yt, gt, ut = (torch.from_numpy(a) for a in (x, y, g, u))
    np.testing.assert_allclose(npm.exp(x, u), tm.expmap(xt, ut).numpy(), atol=1e-14)
    np.testing.assert_allclose(npm.retraction(x, u), tm.retr(xt, ut).numpy(), atol=1e-14)
    np.testing.assert_allclose(npm.log(x, y), tm.logmap(xt, yt).numpy(), atol=1e-14)
    np.testing.assert_allclose(npm.dist(x, y), float(tm.dist(xt, yt)), atol=1e-14)
    np.testing.assert_allclose(npm.euclidean_to_riemannian_gradient(x, g), tm.egrad2rgrad(xt, gt).numpy(), atol=1e-14)


def test_bad_shapes_raise_pose_error(rng):
    m = ProductQuaternion(K)
    x = m.random_point(rng)
    with pytest.raises(PoseError, match=r"K=5, 4\).*\(6, 4\)"):
        m.exp(np.ones((6, 4)), x)
    with pytest.raises(PoseError, match=r"one pose of shape \(5, 4\)"):
        m.dist(np.ones((2, K, 4)), np.ones((2, K, 4)))


def test_prop2_has_no_hessian_and_trust_regions_says_so(rng):
    poses = P.make_poses(10, K, spread=0.3, seed=0)
    problem = P.make_problem(poses, rgrad="prop2")
    with pytest.raises(HessianUnavailableError, match="rgrad='exact'"):
        TrustRegions(verbosity=0, max_iterations=3).run(problem, initial_point=poses[0].numpy())


@pytest.mark.parametrize(
    "rgrad, quadratic, slope",
    [
        ("exact", False, 2),  # the gradient is right: the linear model's error is O(h^2)
        ("exact", True, 3),  # ... and so is the Riemannian Hessian: the quadratic model's is O(h^3)
        ("prop2", False, 1),  # Prop. 2 is not the gradient: the linear model is only O(h)
    ],
)
def test_directional_derivative_check_slopes(rng, capsys, rgrad, quadratic, slope):
    poses = P.make_poses(15, K, spread=0.4, seed=1)
    problem = P.make_problem(poses, rgrad=rgrad)
    x = problem.manifold.random_point(rng)
    d = problem.manifold.random_tangent_vector(x, rng)
    _, _, _, poly = check_directional_derivative(problem, x, d, use_quadratic_model=quadratic)
    assert poly[0] == pytest.approx(slope, abs=0.15)


def test_pytorch_cost_works_in_a_problem():
    m = ProductQuaternion(K)
    target = torch.from_numpy(m.random_point(np.random.default_rng(0)))

    @pymanopt.function.pytorch(m)
    def cost(x):
        return nrdf_manifolds.math.pose_distance_squared(x, target)

    problem = pymanopt.Problem(m, cost)
    x = m.random_point(np.random.default_rng(1))
    grad = problem.riemannian_gradient(x)
    np.testing.assert_allclose(grad, -2 * m.log(x, target.numpy()), atol=1e-10)
