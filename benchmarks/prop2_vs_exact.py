"""Prop. 2 against the exact Riemannian gradient: direction quality and convergence (DESIGN.md sec. 3).

Table 1: the cosine between the Prop. 2 direction and the exact gradient P(q) g for random q with
rotation angle in each bin and random Euclidean gradients g; for Prop. 2 as the library applies it
(on the w >= 0 representative) and as the formula reads when applied to the w < 0 representative.

Table 2: steps geoopt's RiemannianSGD (lr 0.05, momentum 0.5, exponential-map steps) needs to bring
the squared distance to a target pose below 1e-3, K = 20, float64, with every rotation of start and
target within 90, 150 and 179 degrees of the identity; at most 3000 steps. Medians over trials.

    python benchmarks/prop2_vs_exact.py [--trials 5] [--out-dir benchmark-results]

Writes prop2_vs_exact.md, prop2_vs_exact.json and prop2_vs_exact.png (loss curves) to --out-dir.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from pathlib import Path
from typing import Dict, List

import geoopt
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

from nrdf_manifolds import ProductQuaternionExact  # noqa: E402
from nrdf_manifolds.io import atomic_path, json_safe  # noqa: E402
from nrdf_manifolds.math import project_tangent, prop2_direction, qexp, qmul, transport_to_identity  # noqa: E402
from nrdf_manifolds.viz import save_figure  # noqa: E402

BINS = ((0, 30), (30, 60), (60, 90), (90, 180))
RANGES = (90, 150, 179)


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
    parser.add_argument("--out-dir", type=Path, default=Path("benchmark-results"), help="folder for the table, JSON and PNG (the committed ones: benchmarks/results)")
    args = parser.parse_args(argv)

    cos_rows = cosine_table(args.samples, torch.Generator().manual_seed(0))
    conv_rows = []
    curves = {}
    settings = [(deg, rgrad) for deg in RANGES for rgrad in ("exact", "prop2")]
    for deg, rgrad in tqdm(settings, desc="RiemannianSGD runs"):
        results = [
            steps_to_target(rgrad, deg, seed, K=args.joints, tol=args.tol, max_steps=args.max_steps)
            for seed in range(args.trials)
        ]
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
        lines.append(
            f"| {r['bin']} | {r['min']:.3f} | {r['mean']:.3f} | {r['literal_w<0_min']:.3f} | {r['literal_w<0_mean']:.3f} |"
        )
    lines += [
        "",
        f"### Convergence: geoopt RiemannianSGD (lr 0.05, momentum 0.5) to dist^2 < {args.tol:g}, "
        f"K = {args.joints}, float64",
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
    write_atomic(args.out_dir / "prop2_vs_exact.md", table + "\n")
    payload = {"cosine": cos_rows, "convergence": conv_rows, "settings": vars(args) | {"out_dir": str(args.out_dir)}}
    write_atomic(args.out_dir / "prop2_vs_exact.json", json.dumps(json_safe(payload), allow_nan=False, indent=2, default=str) + "\n")
    print(f"\nwrote {args.out_dir}/prop2_vs_exact.{{md,json,png}}")
    return payload


if __name__ == "__main__":
    main()
