"""Where a shipped prior's gradient departs from the distance field's: held-out poses or the fit.

The gradient targets of ``benchmarks/train.py`` compare a field trained on the training poses
with the exact distance field of *all* the data (train and held-out poses together), on noise
around held-out poses. Near such a pose the exact gradient points at it, a pose the network never
saw. This script separates the two reasons a field can miss there, on the same noisy poses:

* **the fit**: the prior against the exact field of the poses it was trained on, in distribution
  (fresh Alg. 1 noise around the training poses) and on the held-out noise (labels against the
  training poses alone);
* **generalisation**: the exact distance field of the training poses alone (a perfect memoriser:
  unit-norm gradient everywhere, towards the nearest *training* pose) scored against all the
  data's, as the prior is. No field that knows only the training poses has the held-out ones'
  directions for free: this row is what exact knowledge of the training set gives.

Rows per prior and set: share of samples at true distance >= 0.1 rad with |grad f| in
[0.8, 1.25] and median cosine to the reference field's gradient (``nrdf_manifolds.model.diagnostics``),
the median cosine per distance bin, and the median relative error of the values.

    python benchmarks/field_gradient.py [--samples 5000] [--work /tmp/nrdf-field-gradient] [--out benchmarks/results/field_gradient.md]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Sequence

import torch

from nrdf_manifolds.files import atomic_path
from nrdf_manifolds.labels.training_set import BuildSettings, TrainingSet, build_training_set
from nrdf_manifolds.math import pose_distance_gradient
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.diagnostics import GradientAgreement, compare_gradients, gradient_agreement

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/_provenance.py
import _provenance  # noqa: E402

RESULTS = Path("benchmark-results")
BINS = (0.0, 0.1, 0.3, 0.6, 1.0, float("inf"))

#: prior: its training poses and the held-out sets it is measured on (each labelled against the
#: training poses, the val poses and itself together, as the priors' cards and train.py do).
SETS: Dict[str, Dict[str, Any]] = {
    "body": {"train": "body-train", "held_out": {"body-val": ["body-val"], "body-test": ["body-val", "body-test"]}},
    "hand": {"train": "hand-train", "held_out": {"hand-val": ["hand-val"]}},
}


def _set(work: Path, name: str, around: str, against: Sequence[str], samples: int, seed: int, candidates: int) -> TrainingSet:
    path = work / f"{name}.npz"
    if not path.exists():
        build_training_set(around, path, BuildSettings(samples=samples, seed=seed, candidates=candidates), label_set=list(against), progress=False)
    return TrainingSet.load(path)


def _nearest(ts: TrainingSet) -> torch.Tensor:
    return ts.to_local(ts.clean[ts.nearest.long()])


def _row(a: GradientAgreement, values: torch.Tensor, labels: torch.Tensor, bins_by: torch.Tensor) -> Dict[str, Any]:
    """The summary at true distance >= 0.1 (``bins_by``: the all-data distance, so rows share bins)."""
    a = GradientAgreement(a.grad_norm, a.cosine, bins_by)
    s = a.summary(min_distance=0.1, bins=BINS)
    s["median_rel"] = float(((values - labels).abs() / labels.clamp_min(1e-6)).median())
    return s


def measure(prior: str, work: Path, samples: int, candidates: int) -> Dict[str, Any]:
    spec = SETS[prior]
    model = NRDF.from_pretrained(prior)
    out: Dict[str, Any] = {}
    train_name = spec["train"]

    def field_values(x: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return torch.cat([model(x[i : i + 8192]) for i in range(0, x.shape[0], 8192)])

    own = _set(work, f"{prior}-in-distribution", train_name, [train_name], samples, 2, candidates)
    x = own.to_local(own.noisy)
    d = own.labels("l2")
    out["in distribution"] = {"prior vs training poses' field": _row(gradient_agreement(model, x, _nearest(own)), field_values(x), d, d)}
    for held, others in spec["held_out"].items():
        union = _set(work, f"{held}-all", held, [train_name, *others], samples, 1, candidates)
        strict = _set(work, f"{held}-train", held, [train_name], samples, 1, candidates)
        if not torch.equal(union.noisy, strict.noisy):
            raise SystemExit(f"{held}: the two labellings drew different noisy poses (same seed expected)")
        x = union.to_local(union.noisy)
        d_all, d_train = union.labels("l2"), strict.labels("l2")
        near_all, near_train = _nearest(union), _nearest(strict)
        f = field_values(x)
        rows = {
            "prior vs all data's field": _row(gradient_agreement(model, x, near_all), f, d_all, d_all),
            "prior vs training poses' field": _row(gradient_agreement(model, x, near_train), f, d_train, d_all),
            "training poses' exact field vs all data's": _row(
                compare_gradients(pose_distance_gradient(x, near_train), pose_distance_gradient(x, near_all), d_all), d_train, d_all, d_all),
        }
        out[held] = rows
    return out


def table(results: Dict[str, Any]) -> List[str]:
    head = "| prior | noisy poses around | field | reference field | |grad f| in [0.8, 1.25] | median cosine | " \
        + " | ".join(f"cos {lo:g}-{hi:g}" for lo, hi in zip(BINS[:-1], BINS[1:])) + " | median rel. error |"
    lines = [head, "|" + "---|" * (7 + len(BINS) - 1)]
    for prior, sets in results.items():
        for where, rows in sets.items():
            for name, r in rows.items():
                field, ref = name.split(" vs ")
                by = {(b["lo"], b["hi"]): b["median_cosine"] for b in r["bins"]}
                cells = " | ".join(f"{by[(lo, hi)]:.2f}" if (lo, hi) in by else "-" for lo, hi in zip(BINS[:-1], BINS[1:]))
                lines.append(f"| {prior} | {where} | {field} | {ref} | {r['unit_share']:.0%} | {r['median_cosine']:.2f} | {cells} | {r['median_rel']:.3f} |")
    return lines


def main(argv=None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--prior", nargs="+", choices=tuple(SETS), default=list(SETS))
    parser.add_argument("--samples", type=int, default=5000, help="noisy poses per set")
    parser.add_argument("--candidates", type=int, default=1000)
    parser.add_argument("--work", type=Path, default=Path("/tmp/nrdf-field-gradient"))
    parser.add_argument("--out", type=Path, default=RESULTS / "field_gradient.md")
    args = parser.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    results = {prior: measure(prior, args.work, args.samples, args.candidates) for prior in args.prior}
    lines = [
        f"{args.samples:,} Alg. 1 noisy poses per set. 'all data's field': the exact L2 distance to the nearest pose of the training and "
        "held-out sets together (the gradient targets of benchmarks/train.py); 'training poses' field': to the nearest training pose alone; "
        "'training poses' exact field': that field itself, a memoriser of the training set. Bins and the >= 0.1 rad share by the all-data "
        "distance (in distribution: the training poses' distance).",
        "",
        *table(results),
    ]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out) as tmp:
        tmp.write_text(text + "\n")
    with atomic_path(args.out.with_suffix(".json")) as tmp:
        tmp.write_text(json.dumps({"run": _provenance.run_record(), "settings": _provenance.portable(vars(args)), "results": results}, indent=1))
    return results


if __name__ == "__main__":
    started = time.perf_counter()
    main()
    print(f"total {time.perf_counter() - started:.0f} s")
