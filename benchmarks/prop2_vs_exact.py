"""Prop. 2 against the exact Riemannian gradient: direction quality and convergence (docs/design.md).

Table 1: the cosine between the Prop. 2 direction and the exact gradient P(q) g for random q with
rotation angle in each bin and random Euclidean gradients g; for Prop. 2 as the library applies it
(on the w >= 0 representative) and as the formula reads when applied to the w < 0 representative.

Table 2: steps geoopt's RiemannianSGD (lr 0.05, momentum 0.5, exponential-map steps) needs to bring
the squared distance to a target pose below 1e-3, K = 20, float64, with every rotation of start and
target within 90, 150 and 179 degrees of the identity; at most 3000 steps. Medians over trials.

Table 3, solvers on a default-built manifold: geoopt's RiemannianSGD (lr 0.2, with and without
momentum 0.5) and RiemannianAdam (lr 0.02) on ``ProductQuaternion(K)``, pymanopt's SteepestDescent
and ConjugateGradient (their default line searches) on ``nrdf_manifolds.pymanopt.ProductQuaternion(K)``,
each built three ways: with no ``rgrad`` argument (the default), with ``rgrad="exact"`` and with
``rgrad="prop2"``. Two costs: 0.5 dist^2 to a target pose, and the Karcher cost (mean of 0.5 dist^2
to N poses scattered around a random centre; its minimiser is computed by pymanopt's TrustRegions
to gradient norm 1e-10, not taken to be the centre). Starts, targets and centres have every joint
rotated by a uniform angle within 90 or within 180 degrees of the identity about a random axis.
Steps until the product distance to the minimiser is below --solver-tol (1e-3), at most
--max-steps; a trial that does not get there counts as --max-steps. One more row runs
RiemannianAdam with a per-pose ``component_inner`` (one second-moment scalar per pose instead of
one per joint), the override the geoopt adapter replaces.

    python -m benchmarks.prop2_vs_exact [--trials 5] [--solver-trials 5] [--out-dir benchmark-results]

Writes prop2_vs_exact.json (every number of the three tables, with per-trial
steps and final distances) and prop2_vs_exact.png (table 2's loss curves) to --out-dir.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from pathlib import Path
from typing import Any, Callable, Dict, List

import geoopt
import matplotlib
import numpy as np
import pymanopt

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from pymanopt.optimizers import ConjugateGradient, SteepestDescent, TrustRegions  # noqa: E402
from pymanopt.optimizers.line_search import AdaptiveLineSearcher, BackTrackingLineSearcher  # noqa: E402
from tqdm import tqdm  # noqa: E402

import nrdf_manifolds.pymanopt as nrdf_pymanopt  # noqa: E402
from benchmarks import _provenance
from nrdf_manifolds import ProductQuaternion, ProductQuaternionExact  # noqa: E402
from nrdf_manifolds.files import atomic_path, json_safe  # noqa: E402
from nrdf_manifolds.math import (  # noqa: E402
    pose_distance_squared,
    project_tangent,
    prop2_direction,
    qexp,
    qmul,
    transport_to_identity,
)
from nrdf_manifolds.viz import save_figure  # noqa: E402

BINS = ((0, 30), (30, 60), (60, 90), (90, 180))
RANGES = (90, 150, 179)

#: Table 3. name -> (library, optimiser, keyword arguments, per-pose component_inner). For pymanopt
#: the keyword argument is the line search the solver uses by default (pymanopt 2.2.1), wrapped by
#: :class:`_StopWithin` to count steps.
SOLVERS = {
    "RiemannianSGD lr 0.2": ("geoopt", geoopt.optim.RiemannianSGD, {"lr": 0.2}, False),
    "RiemannianSGD lr 0.2, momentum 0.5": ("geoopt", geoopt.optim.RiemannianSGD, {"lr": 0.2, "momentum": 0.5}, False),
    "RiemannianAdam lr 0.02": ("geoopt", geoopt.optim.RiemannianAdam, {"lr": 0.02}, False),
    "RiemannianAdam lr 0.02, per-pose component_inner": ("geoopt", geoopt.optim.RiemannianAdam, {"lr": 0.02}, True),
    "SteepestDescent": ("pymanopt", SteepestDescent, {"line_searcher": BackTrackingLineSearcher}, False),
    "ConjugateGradient": ("pymanopt", ConjugateGradient, {"line_searcher": AdaptiveLineSearcher}, False),
}
#: How the manifold is built: "default" passes no rgrad argument.
VARIANTS = ("default", "exact", "prop2")
COSTS = ("dist2", "karcher")
SOLVER_RANGES = (90, 180)


def rotations(n: int, lo_deg: float, hi_deg: float, gen: torch.Generator, shape=()) -> torch.Tensor:
    """Unit quaternions (w >= 0) with rotation angle uniform in [lo, hi] degrees, random axes."""
    axis = torch.randn(*shape, n, 3, generator=gen, dtype=torch.float64)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    angle = torch.deg2rad(lo_deg + (hi_deg - lo_deg) * torch.rand(*shape, n, 1, generator=gen, dtype=torch.float64))
    return qexp(axis * angle / 2)


def cosine_table(samples: int, gen: torch.Generator) -> List[Dict[str, float]]:
    rows = []
    for lo, hi in BINS:
        q = rotations(samples, lo, hi, gen)
        g = torch.randn(samples, 4, generator=gen, dtype=torch.float64)
        exact = project_tangent(q, g)

        def cos(direction):
            return ((direction * exact).sum(-1) / (direction.norm(dim=-1) * exact.norm(dim=-1))).numpy()

        ours = cos(prop2_direction(q, g))
        # The paper's formula taken literally at the w < 0 representative -q.
        literal = cos(qmul(-q, transport_to_identity(-q, project_tangent(-q, g))))
        rows.append(
            {
                "bin": f"{lo}-{hi}",
                "min": float(ours.min()),
                "mean": float(ours.mean()),
                "literal_w<0_min": float(literal.min()),
                "literal_w<0_mean": float(literal.mean()),
            }
        )
    return rows


def steps_to_target(rgrad: str, max_deg: float, seed: int, *, K: int, tol: float, max_steps: int):
    gen = torch.Generator().manual_seed(seed)
    manifold = ProductQuaternionExact(K, rgrad=rgrad)
    start = rotations(K, 0, max_deg, gen)
    target = rotations(K, 0, max_deg, gen)
    x = geoopt.ManifoldParameter(start, manifold=manifold)
    opt = geoopt.optim.RiemannianSGD([x], lr=0.05, momentum=0.5)
    curve = []
    for step in range(max_steps + 1):
        opt.zero_grad()
        loss = manifold.dist2(x, target)
        curve.append(float(loss.detach()))
        if curve[-1] < tol or step == max_steps:
            break
        loss.backward()
        opt.step()
    return step, curve


# ---------------------------------------------------------------------------- table 3


class PerPoseProductQuaternion(ProductQuaternion):
    """``ProductQuaternion`` with one RiemannianAdam second-moment scalar per pose (geoopt's
    behaviour for a manifold whose ``component_inner`` is its full inner product)."""

    def component_inner(self, x, u, v=None):
        return self.inner(x, u, v, keepdim=True)


def build_manifold(library: str, variant: str, K: int, per_pose: bool = False):
    """The manifold a user gets: ``variant == "default"`` passes no ``rgrad`` argument."""
    if library == "pymanopt":
        cls = nrdf_pymanopt.ProductQuaternion
    else:
        cls = PerPoseProductQuaternion if per_pose else ProductQuaternion
    return cls(K) if variant == "default" else cls(K, rgrad=variant)


def solver_problem(cost: str, max_deg: float, seed: int, *, K: int, poses: int, spread: float):
    """``(start, cost function of x, minimiser, info)`` for one trial, float64.

    ``dist2``: 0.5 dist^2 to a target. ``karcher``: mean over ``poses`` poses
    ``Exp_c(P_c(spread * normal))`` of 0.5 dist^2, ``c`` a random centre; the minimiser is
    pymanopt's TrustRegions (exact gradient and Hessian) from ``c`` to gradient norm 1e-10.
    """
    gen = torch.Generator().manual_seed(10_000 * (cost == "karcher") + 1_000 * int(max_deg) + seed)
    start = rotations(K, 0, max_deg, gen)
    if cost == "dist2":
        target = rotations(K, 0, max_deg, gen)
        return start, lambda x: 0.5 * pose_distance_squared(x, target), target, {}
    centre = rotations(K, 0, max_deg, gen)
    noise = project_tangent(centre, spread * torch.randn(poses, K, 4, generator=gen, dtype=torch.float64))
    data = ProductQuaternion(K).expmap(centre, noise)

    def karcher(x):
        return 0.5 * pose_distance_squared(x, data).mean()

    manifold = nrdf_pymanopt.ProductQuaternion(K)
    problem = pymanopt.Problem(manifold, pymanopt.function.pytorch(manifold)(karcher))
    ref = TrustRegions(min_gradient_norm=1e-10, max_iterations=200, verbosity=0).run(problem, initial_point=centre.numpy())
    info = {
        "reference_grad_norm": float(ref.gradient_norm),
        "reference_cost": float(ref.cost),
        "reference_iterations": int(ref.iterations),
        "reference_dist_to_centre": manifold.dist(ref.point, centre.numpy()),
    }
    return start, karcher, torch.from_numpy(ref.point), info


class _StopWithin:
    """Wraps a pymanopt line search: counts the steps and, once the new iterate is within ``tol``
    of the minimiser (or after ``max_steps``), reports a zero step so that pymanopt's
    ``min_step_size`` criterion ends the run. The step itself is the wrapped search's."""

    def __init__(self, inner, distance: Callable[[np.ndarray], float], tol: float, max_steps: int):
        self.inner, self.distance, self.tol, self.max_steps = inner, distance, tol, max_steps
        self.curve: List[float] = []
        self.rejected = 0

    def search(self, objective, manifold, x, d, f0, df0):
        step_size, newx = self.inner.search(objective, manifold, x, d, f0, df0)
        self.rejected += step_size == 0
        self.curve.append(self.distance(newx))
        if self.curve[-1] < self.tol or len(self.curve) >= self.max_steps:
            return 0.0, newx
        return step_size, newx


def run_solver(name: str, variant: str, start, cost_fn, minimiser, *, tol: float, max_steps: int) -> Dict[str, object]:
    """Steps until ``dist(x, minimiser) < tol`` (``max_steps`` if never), the final distance, and
    for pymanopt the reason the run ended."""
    library, cls, kwargs, per_pose = SOLVERS[name]
    K = start.shape[-2]
    metric = ProductQuaternion(K)
    manifold = build_manifold(library, variant, K, per_pose)
    if library == "geoopt":
        x = geoopt.ManifoldParameter(start.clone(), manifold=manifold)
        opt = cls([x], **kwargs)
        curve = []
        for step in range(max_steps + 1):
            curve.append(float(metric.dist(x.detach(), minimiser)))
            if curve[-1] < tol or step == max_steps:
                break
            opt.zero_grad()
            cost_fn(x).backward()
            opt.step()
        result = {"steps": step, "reached": curve[-1] < tol, "final_dist": curve[-1], "stop": None}
        return result | _final_state(cost_fn, x.detach(), minimiser)

    target = minimiser.numpy()
    problem = pymanopt.Problem(manifold, pymanopt.function.pytorch(manifold)(cost_fn))
    searcher = _StopWithin(kwargs["line_searcher"](), lambda p: manifold.dist(p, target), tol, max_steps)
    # Only the wrapper (or a failed line search) ends the run; max_iterations is a backstop.
    opt = cls(
        line_searcher=searcher,
        min_gradient_norm=0.0,
        max_iterations=max_steps + 2,
        max_time=math.inf,
        verbosity=0,
    )
    result = opt.run(problem, initial_point=start.numpy())
    search = opt.line_searcher  # run() works on a deep copy of the wrapper
    final = manifold.dist(result.point, target)
    reached = final < tol
    return {
        "steps": len(search.curve) if reached else max_steps,
        "steps_taken": len(search.curve),
        "reached": reached,
        "final_dist": final,
        "rejected_line_searches": int(search.rejected),
        "stop": result.stopping_criterion if len(search.curve) < max_steps and not reached else None,
    } | _final_state(cost_fn, torch.from_numpy(result.point), minimiser)


def _final_state(cost_fn, x: torch.Tensor, minimiser: torch.Tensor) -> Dict[str, float]:
    """Cost and exact Riemannian gradient norm at the final point, and the minimiser's cost: tells
    a stall (gradient not small) from a spurious local minimum (gradient ~0, cost above)."""
    x = x.clone().requires_grad_(True)
    cost = cost_fn(x)
    (grad,) = torch.autograd.grad(cost, x)
    return {
        "final_cost": float(cost.detach()),
        "final_grad_norm": float(project_tangent(x.detach(), grad).norm()),
        "minimiser_cost": float(cost_fn(minimiser)),
    }


def solver_table(args) -> tuple:
    """Rows of table 3 (one per cost, range, solver and variant) and the Karcher references."""
    problems = {
        (cost, deg): [
            solver_problem(cost, deg, seed, K=args.joints, poses=args.karcher_poses, spread=args.karcher_spread)
            for seed in range(args.solver_trials)
        ]
        for cost in COSTS
        for deg in SOLVER_RANGES
    }
    references = {f"{cost}/{deg}": [info for *_, info in trials] for (cost, deg), trials in problems.items() if cost == "karcher"}
    settings = [(c, d, s, v) for c in COSTS for d in SOLVER_RANGES for s in SOLVERS for v in VARIANTS]
    rows = []
    for cost, deg, solver, variant in tqdm(settings, desc="solver runs"):
        runs = [
            {"trial": trial} | run_solver(solver, variant, start, fn, minimiser, tol=args.solver_tol, max_steps=args.max_steps)
            for trial, (start, fn, minimiser, _) in enumerate(problems[(cost, deg)])
        ]
        steps = [r["steps"] for r in runs]
        finals = [r["final_dist"] for r in runs]
        rows.append(
            {
                "cost": cost,
                "max_deg": deg,
                "solver": solver,
                "variant": variant,
                "median_steps": statistics.median(steps),
                "max_steps": max(steps),
                "reached": sum(r["reached"] for r in runs),
                "trials": len(runs),
                "median_final_dist": statistics.median(finals),
                "max_final_dist": max(finals),
                "runs": runs,
            }
        )
    for row in rows:
        exact = _row(rows, row, "exact")
        row["steps_over_exact"] = row["median_steps"] / max(exact["median_steps"], 1)
    return rows, references


def _row(rows, like, variant):
    key = (like["cost"], like["max_deg"], like["solver"], variant)
    return next(r for r in rows if (r["cost"], r["max_deg"], r["solver"], r["variant"]) == key)


def _steps(row) -> str:
    """Median / max steps; ">=" where some trial did not get there (its count is the cap)."""
    ge = ">=" if row["reached"] < row["trials"] else ""
    return f"{ge}{row['median_steps']:g} / {row['max_steps']:g}"


def solver_lines(rows, args) -> List[str]:
    lines = [
        "",
        "### Solvers on a default-built manifold",
        "",
        f"K = {args.joints}, float64; steps until the distance to the minimiser is below {args.solver_tol:g} "
        f"(at most {args.max_steps}; a trial that does not get there counts as {args.max_steps}), "
        f"median / max over {args.solver_trials} random starts (the max is the step by which every trial "
        "is there). "
        "`dist2`: 0.5 dist^2 to a random target; `karcher`: mean of 0.5 dist^2 to "
        f"{args.karcher_poses} poses (tangent noise {args.karcher_spread:g} around a random centre), "
        "minimiser from TrustRegions to gradient norm 1e-10. Starts, targets and centres: every joint "
        "rotated by up to the given angle from the identity. default = `ProductQuaternion(K)` (geoopt, "
        "retraction = normalisation) / `nrdf_manifolds.pymanopt.ProductQuaternion(K)` with no `rgrad` "
        "argument; exact / prop2 = built with `rgrad=`. pymanopt solvers use their default line searches. "
        "Ratios are of median steps (a prop2 ratio with >= is a lower bound: prop2 hit the cap).",
        "",
        "| cost | within (deg) | solver | default: steps | reached | final dist (max) | exact: steps "
        "| reached | prop2: steps | reached | prop2 final dist (median) | default / exact | prop2 / exact |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        if row["variant"] != "default":
            continue
        e, p = _row(rows, row, "exact"), _row(rows, row, "prop2")
        ge = ">=" if p["reached"] < p["trials"] else ""
        lines.append(
            f"| {row['cost']} | {row['max_deg']} | {row['solver']} | {_steps(row)} "
            f"| {row['reached']}/{row['trials']} | {row['max_final_dist']:.1e} "
            f"| {_steps(e)} | {e['reached']}/{e['trials']} | {_steps(p)} "
            f"| {p['reached']}/{p['trials']} | {p['median_final_dist']:.2g} | {row['steps_over_exact']:.2f} "
            f"| {ge}{p['steps_over_exact']:.1f} |"
        )
    return lines + [""] + solver_notes(rows)


def solver_notes(rows) -> List[str]:
    """One line per trial that some default-built solver did not finish: where it ended."""
    missed: Dict[tuple, List[tuple]] = {}
    for row in rows:
        for run in row["runs"]:
            if row["variant"] == "default" and not run["reached"]:
                key = (row["cost"], row["max_deg"], run["trial"])
                missed.setdefault(key, []).append((row["solver"], run))
    notes = []
    for (cost, deg, trial), entries in missed.items():
        solvers = "; ".join(name for name, _ in entries)
        grad = max(run["final_grad_norm"] for _, run in entries)
        costs = sorted({f"{run['final_cost']:.4f}" for _, run in entries})
        local_min = all(r["final_grad_norm"] < 1e-6 and r["final_cost"] > r["minimiser_cost"] + 1e-9 for _, r in entries)
        what = (
            "a spurious local minimum of the cost (a critical point above the minimiser), not a stall"
            if local_min
            else "not a critical point: a stall"
        )
        notes.append(
            f"Default-built runs that did not get there, {cost} within {deg} deg, trial {trial} ({solvers}): "
            f"exact gradient norm <= {grad:.1e} at cost {' / '.join(costs)} against the minimiser's "
            f"{entries[0][1]['minimiser_cost']:.4f}, i.e. {what}."
        )
    below = [
        (row["solver"], row["variant"], run["trial"])
        for row in rows
        for run in row["runs"]
        if run["final_cost"] < run["minimiser_cost"] - 1e-9
    ]
    notes.append(
        "No run ended below its minimiser's cost (the Karcher references are the lowest points found)."
        if not below
        else f"Runs that ended below their minimiser's cost (reference not global): {below}."
    )
    return notes


def write_atomic(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def main(argv=None) -> Dict[str, object]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=100_000, help="directions per angle bin")
    parser.add_argument("--trials", type=int, default=5, help="start/target pairs per setting")
    parser.add_argument("--joints", type=int, default=20)
    parser.add_argument("--tol", type=float, default=1e-3)
    parser.add_argument("--max-steps", type=int, default=3000)
    parser.add_argument(
        "--solver-trials",
        type=int,
        default=None,
        help="random starts per setting of table 3 (default: --trials)",
    )
    parser.add_argument("--solver-tol", type=float, default=1e-3, help="table 3: distance to the minimiser")
    parser.add_argument("--karcher-poses", type=int, default=16, help="table 3: N, poses of the Karcher cost")
    parser.add_argument("--karcher-spread", type=float, default=0.3, help="table 3: tangent noise of those poses (rad)")
    parser.add_argument("--skip-solvers", action="store_true", help="leave out table 3")
    parser.add_argument(
        "--out-dir",
        type=Path,
        default=Path("benchmark-results"),
        help="folder for the table, JSON and PNG (the committed ones: benchmarks/results)",
    )
    args = parser.parse_args(argv)
    if args.solver_trials is None:
        args.solver_trials = args.trials
    torch.set_num_threads(1)

    cos_rows = cosine_table(args.samples, torch.Generator().manual_seed(0))
    conv_rows = []
    curves = {}
    settings = [(deg, rgrad) for deg in RANGES for rgrad in ("exact", "prop2")]
    for deg, rgrad in tqdm(settings, desc="RiemannianSGD runs"):
        results = [steps_to_target(rgrad, deg, seed, K=args.joints, tol=args.tol, max_steps=args.max_steps) for seed in range(args.trials)]
        steps = [s for s, _ in results]
        finals = [c[-1] for _, c in results]
        reached = sum(c[-1] < args.tol for _, c in results)
        conv_rows.append(
            {
                "max_deg": deg,
                "rgrad": rgrad,
                "median_steps": statistics.median(steps),
                "reached": reached,
                "trials": args.trials,
                "median_final_loss": statistics.median(finals),
            }
        )
        curves[(deg, rgrad)] = results[0][1]

    lines = [
        "### Direction: cosine(Prop. 2, exact gradient) by rotation angle",
        "",
        f"{args.samples} random (q, g) per bin.",
        "",
        "| rotation angle (deg) | min | mean | literal formula at w<0: min | mean |",
        "|---|---|---|---|---|",
    ]
    for r in cos_rows:
        lines.append(f"| {r['bin']} | {r['min']:.3f} | {r['mean']:.3f} | {r['literal_w<0_min']:.3f} | {r['literal_w<0_mean']:.3f} |")
    lines += [
        "",
        f"### Convergence: geoopt RiemannianSGD (lr 0.05, momentum 0.5) to dist^2 < {args.tol:g}, K = {args.joints}, float64",
        "",
        f"Median over {args.trials} start/target pairs; at most {args.max_steps} steps.",
        "",
        "| rotations within (deg) | exact: steps | reached | prop2: steps | reached | prop2 final dist^2 (median) |",
        "|---|---|---|---|---|---|",
    ]
    for deg in RANGES:
        e = next(r for r in conv_rows if r["max_deg"] == deg and r["rgrad"] == "exact")
        p = next(r for r in conv_rows if r["max_deg"] == deg and r["rgrad"] == "prop2")
        lines.append(
            f"| {deg} | {e['median_steps']:g} | {e['reached']}/{e['trials']} | {p['median_steps']:g} | "
            f"{p['reached']}/{p['trials']} | {p['median_final_loss']:.3g} |"
        )
    solver_rows, references = ([], {}) if args.skip_solvers else solver_table(args)
    if solver_rows:
        lines += solver_lines(solver_rows, args)
    table = "\n".join(lines)
    print(table)

    fig, ax = plt.subplots(figsize=(7, 4))
    for (deg, rgrad), curve in curves.items():
        ax.semilogy(curve, label=f"{rgrad}, within {deg} deg", linestyle="-" if rgrad == "exact" else "--")
    ax.axhline(args.tol, color="grey", linewidth=0.8)
    ax.set_xscale("symlog", linthresh=10)
    ax.set_xlim(left=0)
    ax.set_xlabel("RiemannianSGD step")
    ax.set_ylabel("squared distance to target")
    ax.set_title("Prop. 2 vs exact Riemannian gradient (first trial)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, args.out_dir / "prop2_vs_exact.png", dpi=120)
    payload = {
        "cosine": cos_rows,
        "convergence": conv_rows,
        "solvers": solver_rows,
        "karcher_references": references,
        "settings": _provenance.portable(vars(args)),
        "run": _provenance.run_record(),
    }
    write_atomic(args.out_dir / "prop2_vs_exact.json", json.dumps(json_safe(payload), allow_nan=False, indent=2, default=str) + "\n")
    print(f"\nwrote {args.out_dir}/prop2_vs_exact.{{json,png}}")
    return payload


# ---------------------------------------------------------------------------------------------
# Its tables in the docs (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def prop2_cosine_table(results: Path) -> str:
    """Cosine between the Prop. 2 direction and the exact Riemannian gradient per rotation angle (``prop2_vs_exact.json``)."""
    data = json.loads((results / "prop2_vs_exact.json").read_text())
    rows = ["| rotation angle (deg) | cos(prop2, exact) min | mean | literal formula at w<0: min |", "|---|---|---|---|"]
    for r in data["cosine"]:
        rows.append(f"| {r['bin']} | {r['min']:.3f} | {r['mean']:.3f} | {r['literal_w<0_min']:.3f} |")
    return "\n".join(rows)


def prop2_convergence_table(results: Path) -> str:
    """RiemannianSGD steps to the target with each gradient variant (``prop2_vs_exact.json``)."""
    data = json.loads((results / "prop2_vs_exact.json").read_text())
    s = data["settings"]
    by = {(r["max_deg"], r["rgrad"]): r for r in data["convergence"]}

    def cell(r):
        out = f"{r['median_steps']} ({r['reached']}/{r['trials']} reached"
        if r["reached"] < r["trials"]:
            out += f" in {s['max_steps']}; median final dist² {r['median_final_loss']:.2g}"
        return out + ")"

    rows = [f"| rotations within (deg) | RiemannianSGD steps to dist² < {s['tol']:g}, exact | prop2 |", "|---|---|---|"]
    for deg in sorted({d for d, _ in by}):
        rows.append(f"| {deg} | {cell(by[(deg, 'exact')])} | {cell(by[(deg, 'prop2')])} |")
    return "\n".join(rows)


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
def prop2_solvers_table(results: Path) -> str:
    """Every geoopt and pymanopt solver with the exact gradient and with Prop. 2, per cost and start spread (``prop2_vs_exact.json``)."""
    data = json.loads((results / "prop2_vs_exact.json").read_text())
    s = data["settings"]
    by = {(r["cost"], r["max_deg"], r["solver"], r["variant"]): r for r in data["solvers"]}

    def cell(r: Dict[str, Any]) -> str:
        out = f"{r['median_steps']} ({r['reached']}/{r['trials']}"
        if r["reached"] < r["trials"]:
            out += f"; largest final dist {r['max_final_dist']:.2g}"
        return out + ")"

    rows = [
        f"| cost | rotations within (deg) | solver | exact gradient: median steps (reached dist < {s['solver_tol']:g}) | Prop. 2 |",
        "|---|---|---|---|---|",
    ]
    for cost, deg, solver, variant in by:
        if variant == "exact" and (cost, deg, solver, "prop2") in by:
            rows.append(
                f"| {cost} | {deg} | {solver} | {cell(by[(cost, deg, solver, 'exact')])} | {cell(by[(cost, deg, solver, 'prop2')])} |"
            )
    rows += [
        "",
        f"K = {s['joints']} joints, {s['solver_trials']} random problems per row, at most {s['max_steps']} steps; "
        f"dist2: the squared distance to a random target; karcher: the Karcher cost of {s['karcher_poses']} poses.",
    ]
    return "\n".join(rows)


SECTIONS: Dict[str, Callable[[Path], str]] = {
    "prop2-cosine": prop2_cosine_table,
    "prop2-convergence": prop2_convergence_table,
    "prop2-solvers": prop2_solvers_table,
}


if __name__ == "__main__":
    main()
