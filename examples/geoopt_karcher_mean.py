"""Karcher mean of a set of poses with geoopt's optimisers on ``ProductQuaternion``.

The Karcher (Frechet) mean of poses p_1..p_N minimises f(x) = 1/(2N) sum_i dist(x, p_i)^2 on
(S^3/{+-1})^K; its Riemannian gradient is -1/N sum_i Log_x(p_i). The script solves it with
``RiemannianSGD`` (with and without momentum) and ``RiemannianAdam`` and prints each solution's
gradient norm and how far the solutions are from each other.

The solvers start from the first data pose. A uniformly random start also works most of the time,
but not always: on S^3/{+-1} the cost is not convex far from the data, and near the data's cut
locus (poses a quarter turn of the quaternion away) it has spurious local minima.

    python examples/geoopt_karcher_mean.py [--joints 21] [--poses 64] [--rgrad exact|prop2]
"""

from __future__ import annotations

import argparse
from typing import Dict, Optional

import geoopt
import torch

from nrdf_manifolds import ProductQuaternion, ProductQuaternionExact

SOLVERS = {
    # name: (optimiser class, keyword arguments). lr = 1 without momentum is the classic
    # fixed-point iteration x <- Exp_x(mean_i Log_x p_i).
    "RiemannianSGD": (geoopt.optim.RiemannianSGD, {"lr": 1.0}),
    "RiemannianSGD+momentum": (geoopt.optim.RiemannianSGD, {"lr": 0.5, "momentum": 0.5}),
    "RiemannianAdam": (geoopt.optim.RiemannianAdam, {"lr": 0.05, "amsgrad": True}),
}


def make_poses(n: int, K: int, *, spread: float, seed: int, dtype=torch.float64) -> torch.Tensor:
    """``n`` poses ``(n, K, 4)`` scattered around a random pose: Exp_c(spread * P_c(normal))."""
    g = torch.Generator().manual_seed(seed)
    manifold = ProductQuaternion(K)
    center = manifold.random(K, 4, generator=g, dtype=dtype)
    noise = manifold.proju(center, spread * torch.randn(n, K, 4, generator=g, dtype=dtype))
    return manifold.expmap(center, noise)


def karcher_cost(manifold: ProductQuaternion, x: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """f(x) = 1/(2N) sum_i dist(x, p_i)^2 (``dist2`` is smooth at x = p_i)."""
    return 0.5 * manifold.dist2(x, poses).mean()


def solve(
    poses: torch.Tensor,
    solver: str,
    *,
    rgrad: str = "exact",
    start: Optional[torch.Tensor] = None,
    tol: float = 1e-6,
    max_steps: int = 2000,
) -> Dict[str, object]:
    """Minimise the Karcher cost with one of :data:`SOLVERS`; stop when the exact Riemannian
    gradient norm is below ``tol``. Returns the mean, the gradient norm and the steps taken."""
    K = poses.shape[-2]
    manifold = ProductQuaternionExact(K, rgrad=rgrad)
    if start is None:
        start = poses[0]
    x = geoopt.ManifoldParameter(start.clone(), manifold=manifold)
    cls, kwargs = SOLVERS[solver]
    optimizer = cls([x], **kwargs)
    for step in range(max_steps + 1):
        optimizer.zero_grad()
        karcher_cost(manifold, x, poses).backward()
        with torch.no_grad():
            grad_norm = float(manifold.norm(x, manifold.proju(x, x.grad)))
        if grad_norm < tol or step == max_steps:
            break
        optimizer.step()
    return {"mean": x.detach().clone(), "grad_norm": grad_norm, "steps": step}


def main(argv=None, poses: Optional[torch.Tensor] = None) -> Dict[str, Dict[str, object]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--joints", type=int, default=21, help="K, joints per pose")
    parser.add_argument("--poses", type=int, default=64, help="N, poses to average")
    parser.add_argument("--spread", type=float, default=0.3, help="std of the tangent noise (rad)")
    parser.add_argument("--rgrad", choices=("exact", "prop2"), default="exact", help="egrad2rgrad variant")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if poses is None:
        poses = make_poses(args.poses, args.joints, spread=args.spread, seed=args.seed)

    results = {name: solve(poses, name, rgrad=args.rgrad) for name in SOLVERS}
    manifold = ProductQuaternion(poses.shape[-2])
    reference = results["RiemannianSGD"]["mean"]
    print(f"Karcher mean of {poses.shape[0]} poses, K={poses.shape[-2]}, rgrad={args.rgrad}")
    print(f"{'solver':<24}{'steps':>7}{'|grad f|':>12}{'dist to RiemannianSGD':>24}")
    for name, res in results.items():
        gap = float(manifold.dist(res["mean"], reference))
        print(f"{name:<24}{res['steps']:>7}{res['grad_norm']:>12.2e}{gap:>24.2e}")
    return results


if __name__ == "__main__":
    main()
