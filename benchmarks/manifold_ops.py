"""Speed of ProductQuaternion's operations against geoopt.Sphere on the same tensor.

Both manifolds get the same (B, K, 4) float32 batch (B = 4096, K = 21 by default): Sphere treats
it as B*K points on S^3, ProductQuaternion as B poses of K joints (it also reduces distances over
the joints and handles q ~ -q). Each operation is timed in one run, interleaved, as the median of
several repeats; the table prints ProductQuaternion / Sphere. Target: ratio <= 1.5 wherever Sphere
has the operation. ``egrad2rgrad[prop2]`` has no Sphere counterpart (Sphere's egrad2rgrad is the
projection) and is shown against it for scale only.

    python -m benchmarks.manifold_ops [--batch 4096] [--joints 21] [--repeats 30] [--out-dir DIR]

Writes manifold_ops.json (times, ratios and the run record) to --out-dir (default ``benchmark-results/``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Callable, Dict

import geoopt
import torch

from benchmarks import _provenance
from nrdf_manifolds import ProductQuaternion, ProductQuaternionExact

TARGET = 1.5


def interleaved(ours: Callable[[], object], theirs: Callable[[], object], repeats: int, inner: int = 5) -> Dict[str, float]:
    """Median seconds of each, and the median of the per-repeat ratios, with the two timed in turn in every
    repeat: a slow spell of the machine then slows both sides of a ratio, not one of them."""
    ours(), theirs()  # warm up allocator and dispatch
    t_ours, t_theirs = [], []
    for _ in range(repeats):
        for fn, samples in ((ours, t_ours), (theirs, t_theirs)):
            start = time.perf_counter()
            for _ in range(inner):
                fn()
            samples.append((time.perf_counter() - start) / inner)
    return {
        "ours": statistics.median(t_ours),
        "theirs": statistics.median(t_theirs),
        "ratio": statistics.median(a / b for a, b in zip(t_ours, t_theirs)),
    }


def main(argv=None) -> Dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--joints", type=int, default=21)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--out-dir", type=Path, default=Path("benchmark-results"), help="folder for manifold_ops.json")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    g = torch.Generator().manual_seed(0)
    B, K = args.batch, args.joints
    pq = ProductQuaternion(K, rgrad="exact")
    pq_prop2 = ProductQuaternion(K, rgrad="prop2")
    pq_exact_retr = ProductQuaternionExact(K)
    sphere = geoopt.Sphere()
    x = pq.random(B, K, 4, generator=g).detach()
    y = pq.random(B, K, 4, generator=g).detach()
    egrad = torch.randn(B, K, 4, generator=g)
    u = pq.proju(x, 0.3 * torch.randn(B, K, 4, generator=g))

    cases = {
        "expmap": (lambda: pq.expmap(x, u), lambda: sphere.expmap(x, u)),
        "logmap": (lambda: pq.logmap(x, y), lambda: sphere.logmap(x, y)),
        "egrad2rgrad[exact]": (lambda: pq.egrad2rgrad(x, egrad), lambda: sphere.egrad2rgrad(x, egrad)),
        "egrad2rgrad[prop2] (no Sphere op)": (lambda: pq_prop2.egrad2rgrad(x, egrad), lambda: sphere.egrad2rgrad(x, egrad)),
        "dist": (lambda: pq.dist(x, y), lambda: sphere.dist(x, y)),
        "retr": (lambda: pq.retr(x, u), lambda: sphere.retr(x, u)),
        "retr (Exact variant = expmap)": (lambda: pq_exact_retr.retr(x, u), lambda: geoopt.SphereExact().retr(x, u)),
    }
    lines = [
        f"ProductQuaternion vs geoopt.Sphere, ({B}, {K}, 4) float32, {torch.get_num_threads()} threads, medians of {args.repeats} interleaved repeats",
        "",
        "| operation | ProductQuaternion (ms) | Sphere (ms) | ratio (median of the repeats' ratios) | target <= 1.5 |",
        "|---|---|---|---|---|",
    ]
    ratios = {}
    operations = []
    with torch.no_grad():
        for name, (ours, theirs) in cases.items():
            timed = interleaved(ours, theirs, args.repeats)
            t_ours, t_theirs, ratio = timed["ours"], timed["theirs"], timed["ratio"]
            ratios[name] = ratio
            operations.append(
                {
                    "operation": name,
                    "ours_ms": 1e3 * t_ours,
                    "sphere_ms": 1e3 * t_theirs,
                    "ratio": ratio,
                    "met": None if "no Sphere" in name else ratio <= TARGET,
                }
            )
            verdict = "n/a" if "no Sphere" in name else ("yes" if ratio <= TARGET else "NO")
            lines.append(f"| {name} | {1e3 * t_ours:.3f} | {1e3 * t_theirs:.3f} | {ratio:.2f} | {verdict} |")
    # Why dist costs more: Sphere's is arccos of the clamped inner product. Measure both on pairs
    # of joints 1e-3 rad apart, and on y = -x (the same rotations).
    with torch.no_grad():
        d_true = 1e-3
        step = pq.proju(x, torch.randn(B, K, 4, generator=g))
        step = step / step.norm(dim=-1, keepdim=True) * d_true
        near = pq.expmap(x.double(), step.double()).float()
        err_ours = float((pq.dist(x, near) / K**0.5 - d_true).abs().max())
        err_sphere = float((sphere.dist(x, near) - d_true).abs().max())
        anti_ours = float(pq.dist(x, -x).max())
        anti_sphere = float(sphere.dist(x, -x).max())
    lines += [
        "",
        f"dist accuracy, float32, joints {d_true:g} rad apart: ProductQuaternion max error {err_ours:.1e} rad, "
        f"Sphere {err_sphere:.1e} rad (arccos near 1). At y = -x (same rotations): "
        f"ProductQuaternion {anti_ours:.1e}, Sphere {anti_sphere:.2f} rad per joint.",
    ]
    table = "\n".join(lines)
    print(table)
    accuracy = {
        "distance_rad": d_true,
        "max_error_ours_rad": err_ours,
        "max_error_sphere_rad": err_sphere,
        "antipode_ours_rad": anti_ours,
        "antipode_sphere_rad_per_joint": anti_sphere,
    }
    _provenance.write(
        args.out_dir / "manifold_ops.json",
        vars(args),
        {"threads": torch.get_num_threads(), "target": TARGET, "operations": operations, "dist_accuracy": accuracy},
    )
    return ratios


def manifold_ops_table(results: Path) -> str:
    """ProductQuaternion's operations against geoopt.Sphere's on the same tensor, and the distance's accuracy
    (``manifold_ops.json``)."""
    data = json.loads((results / "manifold_ops.json").read_text())
    s, res = data["settings"], data["results"]
    acc = res["dist_accuracy"]
    rows = [
        "| operation | ProductQuaternion (ms) | geoopt.Sphere (ms) | ratio | target <= 1.5 |",
        "|---|---|---|---|---|",
    ]
    for r in res["operations"]:
        verdict = "n/a" if r["met"] is None else ("yes" if r["met"] else "**no**")
        rows.append(f"| {r['operation']} | {r['ours_ms']:.2f} | {r['sphere_ms']:.2f} | {r['ratio']:.2f} | {verdict} |")
    rows += [
        "",
        f"({s['batch']}, {s['joints']}, 4) float32, {res['threads']} thread(s); each ratio is the median of {s['repeats']} "
        f"repeats' ratios, the two timed in turn. Distance accuracy in float32, joints {acc['distance_rad']:g} rad apart: "
        f"ProductQuaternion's largest error {acc['max_error_ours_rad']:.1e} rad, Sphere's {acc['max_error_sphere_rad']:.1e} rad; "
        f"at y = -x (the same rotations) ProductQuaternion gives {acc['antipode_ours_rad']:.1e} rad, Sphere "
        f"{acc['antipode_sphere_rad_per_joint']:.2f} rad per joint.",
    ]
    return "\n".join(rows)


#: The generated sections this benchmark owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"manifold-ops": manifold_ops_table}


if __name__ == "__main__":
    main()
