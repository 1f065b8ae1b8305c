"""Karcher mean of a set of poses with pymanopt's solvers on ``nrdf_manifolds.pymanopt.ProductQuaternion``.

The cost f(x) = 1/(2N) sum_i dist(x, p_i)^2 is written in torch with
``@pymanopt.function.pytorch`` (pymanopt differentiates it, Hessian-vector products included) and
solved by ``SteepestDescent``, ``ConjugateGradient`` and ``TrustRegions``. The script prints each
solution's gradient norm and the distances between the solutions.

The solvers start from the first data pose. A uniformly random start also works most of the time,
but not always: on S^3/{+-1} the cost is not convex far from the data, and near the data's cut
locus (poses a quarter turn of the quaternion away) it has spurious local minima.

    python examples/pymanopt_karcher_mean.py [--joints 21] [--poses 64]
"""

from __future__ import annotations

import argparse
from typing import Dict, Optional

import numpy as np
import pymanopt
import torch
from pymanopt.optimizers import ConjugateGradient, SteepestDescent, TrustRegions

from nrdf_manifolds import ProductQuaternion as TorchProductQuaternion
from nrdf_manifolds.math import pose_distance_squared
from nrdf_manifolds.pymanopt import ProductQuaternion

SOLVERS = {
    "SteepestDescent": SteepestDescent,
    "ConjugateGradient": ConjugateGradient,
    "TrustRegions": TrustRegions,
}


def make_poses(n: int, K: int, *, spread: float, seed: int) -> torch.Tensor:
    """``n`` poses ``(n, K, 4)`` float64 scattered around a random pose."""
    g = torch.Generator().manual_seed(seed)
    manifold = TorchProductQuaternion(K)
    center = manifold.random(K, 4, generator=g, dtype=torch.float64)
    noise = manifold.proju(center, spread * torch.randn(n, K, 4, generator=g, dtype=torch.float64))
    return manifold.expmap(center, noise)


def make_problem(poses: torch.Tensor, rgrad: str = "exact") -> pymanopt.Problem:
    """The Karcher-mean problem on ``ProductQuaternion(K, rgrad=rgrad)``."""
    manifold = ProductQuaternion(poses.shape[-2], rgrad=rgrad)
    poses = poses.to(torch.float64)

    @pymanopt.function.pytorch(manifold)
    def cost(x):
        return 0.5 * pose_distance_squared(x, poses).mean()

    return pymanopt.Problem(manifold, cost)


def solve(
    poses: torch.Tensor,
    solver: str,
    *,
    rgrad: str = "exact",
    start: Optional[np.ndarray] = None,
    tol: float = 1e-8,
) -> Dict[str, object]:
    """Run one of :data:`SOLVERS` to gradient norm ``tol``; returns the mean (numpy ``(K, 4)``),
    the final gradient norm and the iterations."""
    problem = make_problem(poses, rgrad)
    if start is None:
        start = poses[0].numpy()
    result = SOLVERS[solver](min_gradient_norm=tol, max_iterations=500, verbosity=0).run(problem, initial_point=start)
    return {"mean": result.point, "grad_norm": float(result.gradient_norm), "steps": result.iterations}


def main(argv=None, poses: Optional[torch.Tensor] = None) -> Dict[str, Dict[str, object]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--joints", type=int, default=21, help="K, joints per pose")
    parser.add_argument("--poses", type=int, default=64, help="N, poses to average")
    parser.add_argument("--spread", type=float, default=0.3, help="std of the tangent noise (rad)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if poses is None:
        poses = make_poses(args.poses, args.joints, spread=args.spread, seed=args.seed)

    results = {name: solve(poses, name) for name in SOLVERS}
    manifold = ProductQuaternion(poses.shape[-2])
    reference = results["TrustRegions"]["mean"]
    print(f"Karcher mean of {poses.shape[0]} poses, K={poses.shape[-2]}")
    print(f"{'solver':<20}{'iterations':>11}{'|grad f|':>12}{'dist to TrustRegions':>23}")
    for name, res in results.items():
        gap = manifold.dist(res["mean"], reference)
        print(f"{name:<20}{res['steps']:>11}{res['grad_norm']:>12.2e}{gap:>23.2e}")
    return results


if __name__ == "__main__":
    main()
