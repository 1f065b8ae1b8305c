"""geoopt's optimisers and pymanopt's solvers reach the Karcher mean (gradient norm < 1e-6, float64).

Exact variant from uniformly random starts; Prop. 2 when every rotation is within 90 degrees of the
identity (docs/deviations.md, "Prop. 2 is not the Riemannian gradient": beyond that the Prop. 2 field is discontinuous at w = 0).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from karcher import geoopt_karcher_mean as G
from karcher import pymanopt_karcher_mean as P
from karcher import rotations_within

from nrdf_manifolds import ProductQuaternion

K = 12
TOL = 1e-6


@pytest.fixture(scope="module")
def random_problem():
    poses = G.make_poses(40, K, spread=0.3, seed=11)
    reference = P.solve(poses, "TrustRegions", tol=1e-10)["mean"]
    return poses, torch.from_numpy(reference)


@pytest.fixture(scope="module")
def near_identity_problem():
    poses = rotations_within(40, K, 90, seed=5)
    start = rotations_within(1, K, 90, seed=6)[0]
    reference = P.solve(poses, "TrustRegions", tol=1e-10, start=start.numpy())["mean"]
    return poses, start, torch.from_numpy(reference)


@pytest.mark.parametrize("solver", list(G.SOLVERS))
@pytest.mark.parametrize("seed", [0, 1])
def test_geoopt_exact_reaches_the_karcher_mean_from_random_starts(random_problem, solver, seed):
    poses, reference = random_problem
    start = ProductQuaternion(K).random(K, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    result = G.solve(poses, solver, rgrad="exact", start=start, tol=TOL)
    assert result["grad_norm"] < TOL
    assert float(ProductQuaternion(K).dist(result["mean"], reference)) < 1e-5


@pytest.mark.parametrize("solver", list(G.SOLVERS))
def test_geoopt_prop2_reaches_the_karcher_mean_within_90_degrees(near_identity_problem, solver):
    poses, start, reference = near_identity_problem
    result = G.solve(poses, solver, rgrad="prop2", start=start, tol=TOL)
    assert result["grad_norm"] < TOL
    assert float(ProductQuaternion(K).dist(result["mean"], reference)) < 1e-5


@pytest.mark.parametrize("solver", list(P.SOLVERS))
@pytest.mark.parametrize("seed", [0, 1])
def test_pymanopt_exact_reaches_the_karcher_mean_from_random_starts(random_problem, solver, seed):
    poses, reference = random_problem
    start = P.make_problem(poses).manifold.random_point(np.random.default_rng(seed))
    result = P.solve(poses, solver, start=start, tol=TOL)
    assert result["grad_norm"] < TOL
    assert float(ProductQuaternion(K).dist(torch.from_numpy(result["mean"]), reference)) < 1e-5


@pytest.mark.parametrize("solver", ["SteepestDescent", "ConjugateGradient"])
def test_pymanopt_prop2_reaches_the_karcher_mean_within_90_degrees(near_identity_problem, solver):
    poses, start, reference = near_identity_problem
    result = P.solve(poses, solver, rgrad="prop2", start=start.numpy(), tol=TOL)
    assert result["grad_norm"] < TOL
    assert float(ProductQuaternion(K).dist(torch.from_numpy(result["mean"]), reference)) < 1e-5


def test_prop2_fails_far_from_the_identity_where_exact_succeeds():
    """The measured finding this library is built around: uniformly random poses, Prop. 2 with
    RiemannianSGD stalls while the exact gradient converges."""
    poses = G.make_poses(40, K, spread=0.3, seed=3)
    start = ProductQuaternion(K).random(K, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    exact = G.solve(poses, "RiemannianSGD", rgrad="exact", start=start, max_steps=300)
    prop2 = G.solve(poses, "RiemannianSGD", rgrad="prop2", start=start, max_steps=300)
    assert exact["grad_norm"] < TOL
    assert prop2["grad_norm"] > 1e-3


def test_examples_agree_with_each_other():
    poses = G.make_poses(24, 8, spread=0.3, seed=2)
    geo = G.main([], poses=poses)
    pym = P.main([], poses=poses)
    means = [r["mean"] for r in geo.values()] + [torch.from_numpy(r["mean"]) for r in pym.values()]
    m = ProductQuaternion(8)
    for a in means:
        assert float(m.dist(a, means[-1])) < 1e-5
    assert all(r["grad_norm"] < TOL for r in list(geo.values()) + list(pym.values()))
