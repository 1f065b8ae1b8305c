"""geoopt's and pymanopt's solvers converge on a default-built manifold.

``ProductQuaternion(K)`` (geoopt) and ``nrdf_manifolds.pymanopt.ProductQuaternion(K)`` built with
no ``rgrad`` argument take the exact Riemannian gradient; with it RiemannianSGD, RiemannianAdam,
SteepestDescent and ConjugateGradient reach distance < 1e-3 from the minimiser within 3000 steps
from random starts whose joints rotate by up to 180 degrees, on the squared-distance and on the
Karcher cost. The last test is why the default is not Prop. 2: from a start near 180 degrees the
Prop. 2 variant stalls where the default converges. Solver settings as in table 3 of
``benchmarks/prop2_vs_exact.py``.

The seeds are fixed, and the Karcher ones are not a guarantee for every start: on S^3/{+-1} the
Karcher cost has spurious local minima near the data's cut locus, which any descent method can
converge to from a start far from the data (table 3 meets one, in its note; in a separate
measurement, RiemannianSGD from 500 starts within 180 degrees left about 1% of joints, K = 20,
N = 16, in one). The squared distance to one pose has no such minima.
"""

from __future__ import annotations

import math

import geoopt
import pymanopt
import pytest
import torch
from karcher import geoopt_karcher_mean as G
from karcher import pymanopt_karcher_mean as P
from karcher import rotations_within
from pymanopt.optimizers import ConjugateGradient, SteepestDescent

import nrdf_manifolds.pymanopt as nrdf_pymanopt
from nrdf_manifolds import ProductQuaternion
from nrdf_manifolds.math import pose_distance_squared, project_tangent, qexp

K = 6
TOL = 1e-3
MAX_STEPS = 3000

SOLVERS = {
    "RiemannianSGD": (geoopt.optim.RiemannianSGD, {"lr": 0.2}),
    "RiemannianSGD+momentum": (geoopt.optim.RiemannianSGD, {"lr": 0.2, "momentum": 0.5}),
    "RiemannianAdam": (geoopt.optim.RiemannianAdam, {"lr": 0.02}),
    "SteepestDescent": (SteepestDescent, {}),
    "ConjugateGradient": (ConjugateGradient, {}),
}

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def minimise(solver, cost, start, minimiser, *, rgrad=None, max_steps=MAX_STEPS):
    """Run ``solver`` on ``cost`` (a torch function of a pose ``(K, 4)``) from ``start`` on the
    manifold built with no ``rgrad`` argument (or with ``rgrad``); returns ``(steps, dist)``.

    geoopt's optimisers stop once the distance to ``minimiser`` is below TOL; pymanopt's solvers
    run to their own gradient-norm criterion (1e-6, far below TOL) with their default line
    searches, and must meet it within ``max_steps`` iterations.
    """
    kwargs = {} if rgrad is None else {"rgrad": rgrad}
    metric = ProductQuaternion(K)
    cls, options = SOLVERS[solver]
    if solver in ("SteepestDescent", "ConjugateGradient"):
        manifold = nrdf_pymanopt.ProductQuaternion(K, **kwargs)
        problem = pymanopt.Problem(manifold, pymanopt.function.pytorch(manifold)(cost))
        result = cls(max_iterations=max_steps, min_gradient_norm=1e-6, verbosity=0).run(problem, initial_point=start.numpy())
        dist = float(metric.dist(torch.from_numpy(result.point), minimiser))
        if rgrad is None:  # the default must stop on the gradient, not on a cap or a failed search
            assert "min grad norm" in result.stopping_criterion, result.stopping_criterion
        return result.iterations, dist
    manifold = ProductQuaternion(K, **kwargs)
    x = geoopt.ManifoldParameter(start.clone(), manifold=manifold)
    optimizer = cls([x], **options)
    for step in range(max_steps + 1):
        dist = float(metric.dist(x.detach(), minimiser))
        if dist < TOL or step == max_steps:
            break
        optimizer.zero_grad()
        cost(x).backward()
        optimizer.step()
    return step, dist


def test_default_built_manifolds_take_the_exact_gradient():
    geo, pym = ProductQuaternion(K), nrdf_pymanopt.ProductQuaternion(K)
    assert geo.rgrad == "exact" and pym.rgrad == "exact"
    x = rotations_within(1, K, 180, seed=0)[0]
    g = torch.randn(K, 4, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    exact = project_tangent(x, g)
    torch.testing.assert_close(geo.egrad2rgrad(x, g), exact)
    pym_rgrad = pym.euclidean_to_riemannian_gradient(x.numpy(), g.numpy())
    torch.testing.assert_close(torch.from_numpy(pym_rgrad), exact)


@pytest.fixture(scope="module")
def karcher_problem():
    """8 poses around a random centre; the minimiser from TrustRegions to gradient norm 1e-10."""
    poses = G.make_poses(8, K, spread=0.3, seed=21)
    reference = P.solve(poses, "TrustRegions", tol=1e-10)
    assert reference["grad_norm"] < 1e-10
    return poses, torch.from_numpy(reference["mean"])


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("solver", list(SOLVERS))
def test_default_reaches_the_target_pose_from_random_starts(solver, seed):
    start = rotations_within(1, K, 180, seed=100 + seed)[0]
    target = rotations_within(1, K, 180, seed=200 + seed)[0]
    steps, dist = minimise(solver, lambda x: 0.5 * pose_distance_squared(x, target), start, target)
    assert dist < TOL and steps <= MAX_STEPS


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("solver", list(SOLVERS))
def test_default_reaches_the_karcher_mean_from_random_starts(karcher_problem, solver, seed):
    poses, reference = karcher_problem
    start = rotations_within(1, K, 180, seed=300 + seed)[0]
    cost = lambda x: G.karcher_cost(ProductQuaternion(K), x, poses)  # noqa: E731
    steps, dist = minimise(solver, cost, start, reference)
    assert dist < TOL and steps <= MAX_STEPS


def _near_half_turns():
    """Start and target with every joint rotated by 175 degrees, about axes 120 degrees apart:
    the geodesic between them (120 degrees of relative rotation) crosses w = 0, where the Prop. 2
    field, computed on the w >= 0 representative, turns discontinuously."""
    g = torch.Generator().manual_seed(7)
    a = torch.randn(K, 3, generator=g, dtype=torch.float64)
    a = a / a.norm(dim=-1, keepdim=True)
    p = torch.linalg.cross(a, torch.randn(K, 3, generator=g, dtype=torch.float64))
    p = p / p.norm(dim=-1, keepdim=True)
    b = math.cos(math.radians(120)) * a + math.sin(math.radians(120)) * p
    half = math.radians(175) / 2
    return qexp(a * half), qexp(b * half)


@pytest.mark.parametrize("solver", list(SOLVERS))
def test_prop2_stalls_near_half_turns_where_the_default_converges(solver):
    start, target = _near_half_turns()
    cost = lambda x: 0.5 * pose_distance_squared(x, target)  # noqa: E731
    steps, dist = minimise(solver, cost, start, target)
    assert dist < TOL and steps <= MAX_STEPS
    _, prop2_dist = minimise(solver, cost, start, target, rgrad="prop2", max_steps=500)
    assert prop2_dist > 0.1
