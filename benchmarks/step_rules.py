"""RDFGrad's step rules side by side: the projection's steps (median, tail), network evaluations and source error.

``project(prior, x, step_rule=RULE)`` with every other setting the library's default, on

* Alg. 1 noisy poses (sigma pi/4) around ``body-val`` (the set ``polyak-secant``'s constants were
  chosen on), ``body-test`` and ``hand-val`` (held out from that choice): the denoising case;
* uniformly random poses (``random``, the body prior): the generation case, far from the zero set.

Besides, the default rule with other zero-set thresholds (``zero_tol``, ``--zero-tols``): a pose
stops once its distance is below the threshold. The default (``ZERO_TOL``, 1e-2 rad) ends the slow
last steps of the poses that converge linearly; 1e-5 (``tol``) is the rule before it.

Per rule and set: steps per pose (median, p90, p99, max), network evaluations (pose-steps, the
projection's cost; what the stopping evaluation adds included), the mean joint error to the source
pose the noise was drawn around (cm; the random starts have none), and the 99th percentile of the final
distance (rad). Everything but the wall time is deterministic; the wall time is the median of
``--repeats`` runs, one thread, measured in turn with the other rules.

    python -m benchmarks.step_rules [--poses 1000] [--repeats 3] [--zero-tols 1e-3 1e-2] [--out-dir benchmarks/results]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

import torch

from benchmarks import _provenance
from nrdf_manifolds import NRDF, PoseSet, project
from nrdf_manifolds.files import atomic_path, json_safe
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.optim.settings import STEP_RULES, default_settings
from nrdf_manifolds.tasks.metrics import mpjpe, positions_cm

RESULTS = Path(__file__).resolve().parent / "results"
#: (set, prior): the noisy sets; ``random`` is the generation case on the body prior.
CASES = (("body-val", "body"), ("body-test", "body"), ("hand-val", "hand"), ("random", "body"))


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--poses", type=int, default=1000, help="poses per set")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per rule and set (the median is kept)")
    parser.add_argument("--rules", nargs="+", choices=STEP_RULES, default=list(STEP_RULES))
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument(
        "--zero-tols", type=float, nargs="*", default=[1e-5, 1e-3], help="other zero-set thresholds (rad) measured with the default rule"
    )
    parser.add_argument("--out-dir", type=Path, default=RESULTS)
    return parser.parse_args(argv)


def _starts(name: str, prior: NRDF, n: int, seed: int):
    """``(poses, source or None, skeleton or None)`` in the prior's joint order."""
    g = torch.Generator().manual_seed(seed)
    if name == "random":
        q = torch.randn(n, prior.num_joints, 4, generator=g)
        return q / q.norm(dim=-1, keepdim=True), None, None
    ps = PoseSet.from_asset(name)
    drawn = sample(ps.quaternions, n, method="alg1", sigma=math.pi / 4, generator=g)
    return ps.to_local(drawn.poses), ps.to_local(ps.quaternions[drawn.source]), ps.skeleton


def measure(args: argparse.Namespace) -> Dict[str, Any]:
    rows: List[Dict[str, Any]] = []
    priors: Dict[str, NRDF] = {}
    for set_name, prior_name in CASES:
        prior = priors.setdefault(prior_name, NRDF.from_pretrained(prior_name))
        x, source, skeleton = _starts(set_name, prior, args.poses, args.seed)
        error: Optional[Callable[[torch.Tensor], float]] = None
        if source is not None and skeleton is not None:
            target = positions_cm(skeleton, prior.joint_names, source.double())
            error = lambda a: float(mpjpe(positions_cm(skeleton, prior.joint_names, a.double()), target).mean())  # noqa: E731
        default = default_settings()
        variants = [(rule, None) for rule in args.rules] + [(default.step_rule, z) for z in args.zero_tols if z != default.zero_tol]
        results = {v: project(prior, x, step_rule=v[0], zero_tol=v[1]) for v in variants}
        walls: Dict[tuple, List[float]] = {v: [] for v in variants}
        for _ in range(args.repeats):  # in turn, so that load hits every variant alike
            for v in variants:
                t = time.perf_counter()
                project(prior, x, step_rule=v[0], zero_tol=v[1])
                walls[v].append(time.perf_counter() - t)
        for (rule, other_zero_tol), r in results.items():
            steps = r.steps.double()
            q = lambda p: float(torch.quantile(steps, p))  # noqa: E731
            rows.append(
                {
                    "set": set_name,
                    "prior": prior_name,
                    "rule": rule,
                    "zero_tol": r.settings.zero_tol,
                    "other_zero_tol": other_zero_tol is not None,
                    "default": rule == default.step_rule and other_zero_tol is None,
                    "steps_median": q(0.5),
                    "steps_p90": q(0.9),
                    "steps_p99": q(0.99),
                    "steps_max": int(steps.max()),
                    "evaluations": int(torch.isfinite(r.history).sum()),
                    "source_error_cm": None if error is None else error(r.poses),
                    "noisy_error_cm": None if error is None else error(x),
                    "final_f_p99_rad": float(torch.quantile(r.distances.double(), 0.99)),
                    "wall_s": statistics.median(walls[(rule, other_zero_tol)]),
                }
            )
            print(
                f"{set_name:9s} {rule:14s} {'' if other_zero_tol is None else f'zero below {other_zero_tol:g} rad ':22s}steps median {q(0.5):g} p99 {q(0.99):.1f} max {int(steps.max())}, "
                f"{rows[-1]['evaluations']} evaluations, {rows[-1]['wall_s']:.2f} s",
                flush=True,
            )
    return {"run": _provenance.run_record(), "settings": {k: str(v) for k, v in _provenance.portable(vars(args)).items()}, "rows": rows}


def table(payload: Dict[str, Any]) -> str:
    """The ``step-rules`` section: one row per set and rule."""
    lines = [
        "| poses | step rule | steps: median / p90 / p99 / max | network evaluations | source error (cm) | final f, p99 (rad) | wall (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in payload["rows"]:
        err = "-" if r["source_error_cm"] is None else f"{r['source_error_cm']:.3f}"
        rule = f"**{r['rule']}** (default)" if r["default"] else r["rule"]
        if r["other_zero_tol"]:
            rule += f", stop below {r['zero_tol']:g} rad"
        lines.append(
            f"| {r['set']} | {rule} | {r['steps_median']:g} / {r['steps_p90']:g} / {r['steps_p99']:.0f} / {r['steps_max']} | "
            f"{r['evaluations']:,} | {err} | {r['final_f_p99_rad']:.1e} | {r['wall_s']:.2f} |"
        )
    s = payload["settings"]
    default_zero = next(r["zero_tol"] for r in payload["rows"] if r["default"])
    lines += [
        "",
        f"{s['poses']} poses per set: Alg. 1 noise (sigma pi/4) around the named set, or uniformly random (`random`, the body "
        "prior); every other setting the library's default. `polyak-secant`'s constants were chosen on body-val; the other "
        'sets are held out. "Stop below": the default rule with another zero-set threshold (`zero_tol=`; the '
        f"default stops below {default_zero:g} rad; the rule before it stopped below `tol`, 1e-5 rad). Source error: mean joint error "
        "to the pose the noise was drawn around. "
        f"Wall: median of {s['repeats']} runs, one thread, the variants in turn.",
    ]
    return "\n".join(lines)


def step_rules_table(results: Path = RESULTS) -> str:
    return table(json.loads((results / "step_rules.json").read_text()))


SECTIONS: Dict[str, Callable[[Path], str]] = {"step-rules": step_rules_table}


def main(argv: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    args = parse_args(argv)
    payload = measure(args)
    print(table(payload))
    args.out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out_dir / "step_rules.json") as tmp:
        tmp.write_text(json.dumps(json_safe(payload), allow_nan=False, indent=1) + "\n")
    return payload


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
