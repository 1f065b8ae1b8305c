"""Projection throughput against its bound: pose-steps per second of each torch solver of
:func:`nrdf_manifolds.project` over one bare forward+backward pass of the prior (issue target:
RDFGrad at >= 0.5 of the bound).

Every pose of the batch stays active (``tol = 0``), so each step costs one forward and backward
pass of the whole batch plus the solver's own work; the ratio says how much of a step is that
work. Poses: Alg. 1 noise around ``body-val``; the shipped body prior; one torch thread by
default (``--threads``).

    python benchmarks/throughput.py [--batch 256 1024 4096] [--steps 30]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np
import torch

from nrdf_manifolds import NRDF, PoseSet
from nrdf_manifolds.files import atomic_path, json_safe
from nrdf_manifolds.optim.projection import project
from nrdf_manifolds.labels.sampling import sample
sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/_provenance.py
import _provenance  # noqa: E402

#: Where results go unless --out says otherwise: a working folder, not the committed
#: benchmarks/results/ (pass --out benchmarks/results/... to update those tables).
RESULTS = Path("benchmark-results")
METHODS = {
    "RDFGrad, the defaults": ("rdfgrad", {}),
    "RDFGrad Eq. 8, prop2": ("rdfgrad", dict(step="rdfgrad", rgrad="prop2")),
    "Euclidean SGD + renorm": ("sgd-renorm", {}),
    "geoopt RSGD": ("rsgd", dict(lr=0.02)),
    "geoopt RAdam": ("radam", dict(lr=0.01)),
}


def _median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main(argv: Optional[List[str]] = None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, nargs="+", default=[256, 1024, 4096])
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=RESULTS / "throughput.md", help="the table (.md; .json beside it)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    prior = NRDF.from_pretrained("body")
    val = PoseSet.from_asset("body-val")
    rows = []
    for B in args.batch:
        x = val.to_local(sample(val.quaternions, B, generator=torch.Generator().manual_seed(B)).poses)
        for p in prior.parameters():
            p.requires_grad_(False)

        def bare():
            xx = x.clone().requires_grad_(True)
            prior(xx).sum().backward()

        bound = B / _median_time(bare, 5 * args.repeats)
        for p in prior.parameters():
            p.requires_grad_(True)
        for name, (method, options) in METHODS.items():
            wall = _median_time(lambda: project(prior, x, method=method, max_steps=args.steps, tol=0.0, **options), args.repeats)
            rate = B * args.steps / wall
            rows.append({"batch": B, "method": name, "pose_steps_per_s": rate, "bound_poses_per_s": bound, "ratio": rate / bound})
    lines = [
        f"Projection throughput, shipped body prior, {args.steps} steps with every pose active, {args.threads} torch thread(s);",
        "bound: poses per second of one bare forward+backward pass of the prior on the same batch.",
        "",
        "| batch | method | pose-steps/s | bound (poses/s) | ratio |",
        "|---|---|---|---|---|",
    ] + [f"| {r['batch']} | {r['method']} | {r['pose_steps_per_s']:,.0f} | {r['bound_poses_per_s']:,.0f} | {r['ratio']:.2f} |" for r in rows]
    with atomic_path(args.out) as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n")
    with atomic_path(args.out.with_suffix(".json")) as tmp:
        Path(tmp).write_text(json.dumps(json_safe({"run": _provenance.run_record(), "settings": _provenance.portable(vars(args)), "rows": rows}), allow_nan=False, indent=1))
    print("\n".join(lines))
    return {"rows": rows}


if __name__ == "__main__":
    main()
