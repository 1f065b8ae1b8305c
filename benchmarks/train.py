"""Training benchmark and ablation models (paper Table 1, bottom), in one table.

Trains a prior's recipe (``--prior body``, the default, or ``hand``: its pose sets, sample counts
and second-stage mix from ``tools/build_priors.py``'s ``RECIPES``) and one ablation per
changed factor, each the same way except for that factor:

* ``default``: Alg. 1 samples (half-normal, sigma pi/4), L2 labels (the shipped prior's recipe);
* ``posendf-sampler``: Pose-NDF's ambient noise instead of Alg. 1;
* ``fm-sampler``: the FM-Dis interpolation samples (labels still by nearest-neighbour search);
* ``wo-dq``: labels by the Euclidean quaternion (chord) distance instead of the geodesic one;
* ``l1-labels`` / ``mean-labels``: the paper's L1 sum / the official code's mean;
* ``finetuned``: the default recipe plus the paper's second stage (a third more epochs on
  ``--finetune-samples`` normalised N(0, I) poses, the recipe's share of Alg. 1 samples mixed in:
  a quarter for the body, none for the hand): the priors' recipe before the field's gradient was
  measured.

Options tried to make the field's gradient a distance field's (the aim: RDFGrad converging in a
few steps), each on top of ``finetuned``:

* ``gradient``: the gradient (Sobolev) term, weight 1 on samples at least 0.1 rad from the data;
* ``eikonal``: the eikonal term on the gradient's norm alone, weight 0.1;
* ``segments``: half as many extra samples on the geodesics to the nearest data poses, labelled
  exactly;
* ``sharp``: the output Softplus sharpened to beta = 1000 (a flat zero set, a linear rise);
* ``sharp-gradient-0.03`` / ``sharp-gradient-0.1``: both, the gradient term at weight 0.03 /
  0.1 on samples at least 0.3 rad from the data (nearer, the term lifts the clean poses off zero).
* ``sharp-gradient-0.3-all``: a heavier term (0.3) on every noisy sample of the batch at least
  0.3 rad from the data, not a quarter of them.
* ``sharp-gradient-0.03-noisy-stats``: the body recipe with the features standardised on the noisy
  training samples instead of the data poses (on which many features barely vary, so their
  scale is clamped at 0.01 and the network sees them magnified up to 100 times);
* ``sharp-gradient-0.03-wide``: the body recipe's term in a wider network (per-joint encoders
  64 hidden / 32 out, decoder 1024-512-256: about 4x the parameters).

Besides the validation error, each model is measured where RDFGrad needs it: the agreement of its
gradient with the exact distance field's on the validation samples (share with |grad f| in
[0.8, 1.25] and median cosine to the exact direction, at true distance >= 0.1 rad, and the cosine
per distance bin; ``nrdf_manifolds.model.diagnostics``), and ``project(model, x)`` with the
library's defaults on 256 of the validation samples (at most 100 steps): mean steps and the share
that stopped.

All are validated on the same set: Alg. 1 noise around the val poses (body-val, hand-val),
labelled by the nearest pose of the train and val sets together (the distance to the data manifold as all the data
samples it, on which held-out poses lie at 0), each model against labels in its own norm; the
same samples labelled against the train set alone give one more column. The table gives samples
per second, the epoch (and seconds) at which each model first reached the shipped prior's
validation error (when the shipped prior was validated on the same samples; else the default
row's), and the validation error by distance bin (the L2 distance of the same samples, so rows
are comparable). Every set and model is cached in ``--work`` and resumed.

    python -m benchmarks.train [--prior body|hand] [--samples N] [--epochs 12] [--work FOLDER] [--only NAME ...]

Every model is cached in ``--work``: a run with ``--only`` trains those rows, and a later run of
all rows trains only what is missing (two ``--only`` halves can run side by side once the first
has built the shared sets).

With the defaults this is the shipped body prior's recipe at the scale of its ablations (63
minutes of one core for the sixteen models and their training sets, measured; the
``sharp-gradient-0.03`` row is the shipped body recipe).
``--samples 500000`` is the larger run that motivated it: more samples fit the training poses
better and generalise worse to motions they do not contain (``build_priors.RECIPES``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Callable, Dict, List

import torch

from benchmarks import _provenance
from nrdf_manifolds.files import atomic_path
from nrdf_manifolds.labels.training_set import BuildSettings, TrainingSet, build_training_set
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.checkpoint import read_config
from nrdf_manifolds.model.recipes import BEFORE_RECIPE
from nrdf_manifolds.model.training import DISTANCE_BINS, TrainSettings, train

#: Where results go unless --out says otherwise: a working folder, not the committed
#: benchmarks/results/ (pass --out benchmarks/results/... to update those tables).
RESULTS = Path("benchmark-results")

#: name: (sampler of the training set, label norm)
RUNS: Dict[str, Dict[str, str]] = {
    "default": {"sampler": "alg1", "label": "l2"},
    "posendf-sampler": {"sampler": "posendf", "label": "l2"},
    "fm-sampler": {"sampler": "flow-matching", "label": "l2"},
    "wo-dq": {"sampler": "alg1", "label": "chord"},
    "l1-labels": {"sampler": "alg1", "label": "l1"},
    "mean-labels": {"sampler": "alg1", "label": "mean"},
    # the default recipe plus the paper's second stage: fine-tuning on normalised N(0, I) poses
    "finetuned": {"sampler": "alg1", "label": "l2", "finetune": "gaussian"},
}
_FINETUNED = RUNS["finetuned"]
#: The options tried on the field's gradient (module docstring); extra TrainSettings per row.
RUNS.update(
    {
        "gradient": {**_FINETUNED, "train": {"gradient_weight": 1.0, "gradient_fraction": 0.25, "gradient_min_distance": 0.1}},
        "eikonal": {**_FINETUNED, "train": {"eikonal_weight": 0.1}},
        "segments": {**_FINETUNED, "train": {"segment_fraction": 0.5}},
        "sharp": {**_FINETUNED, "train": {"output_beta": 1000.0}},
        "sharp-gradient-0.03": {
            **_FINETUNED,
            "train": {"output_beta": 1000.0, "gradient_weight": 0.03, "gradient_fraction": 0.25, "gradient_min_distance": 0.3},
        },
        "sharp-gradient-0.1": {
            **_FINETUNED,
            "train": {"output_beta": 1000.0, "gradient_weight": 0.1, "gradient_fraction": 0.25, "gradient_min_distance": 0.3},
        },
        "sharp-gradient-0.3-all": {
            **_FINETUNED,
            "train": {"output_beta": 1000.0, "gradient_weight": 0.3, "gradient_fraction": 1.0, "gradient_min_distance": 0.3},
        },
        "sharp-gradient-0.03-noisy-stats": {
            **_FINETUNED,
            "train": {
                "output_beta": 1000.0,
                "gradient_weight": 0.03,
                "gradient_fraction": 0.25,
                "gradient_min_distance": 0.3,
                "feature_stats": "noisy",
            },
        },
        "sharp-gradient-0.03-wide": {
            **_FINETUNED,
            "train": {
                "output_beta": 1000.0,
                "gradient_weight": 0.03,
                "gradient_fraction": 0.25,
                "gradient_min_distance": 0.3,
                "encoder_hidden": 64,
                "encoder_out": 32,
                "decoder": (1024, 512, 256),
            },
        },
    }
)


def _relative_errors(model: NRDF, vs: TrainingSet, label: str) -> torch.Tensor:
    """``(n,)`` relative error of the prediction against ``vs``'s labels in the model's own norm."""
    x = vs.to_local(vs.noisy)
    with torch.no_grad():
        pred = torch.cat([model(x[i : i + 8192]) for i in range(0, x.shape[0], 8192)])
    own = vs.labels(label)
    return (pred - own).abs() / own.clamp_min(1e-6)


def _binned(model: NRDF, vs: TrainingSet, label: str) -> List[Dict[str, Any]]:
    """Median relative error (own label norm) in bins of the samples' L2 label."""
    rel = _relative_errors(model, vs, label)
    l2 = vs.labels("l2")
    rows = []
    for lo, hi in zip(DISTANCE_BINS[:-1], DISTANCE_BINS[1:]):
        m = (l2 >= lo) & (l2 < hi)
        rows.append({"lo": lo, "hi": hi, "count": int(m.sum()), "median_rel": float(rel[m].median()) if m.any() else float("nan")})
    return rows


def _shipped_target(vs: TrainingSet, prior: str = "body"):
    """The shipped prior's final validation error, when it was validated on these very samples
    and labels (the full-scale run); otherwise ``(None, None)``."""
    from nrdf_manifolds.model.checkpoint import pretrained_folder

    facts = read_config(pretrained_folder(prior))
    val_facts = facts["provenance"]["training"].get("val_set")
    same = (
        isinstance(val_facts, dict)
        and val_facts.get("samples") == len(vs)
        and val_facts.get("labels_against") == vs.meta["poseset"]["fingerprint"]
        and val_facts.get("around") == (vs.meta["poseset"].get("around") or {}).get("fingerprint")
    )
    return (facts["metrics"]["final"]["val"]["median_rel"], f"the shipped {prior} prior's") if same else (None, None)


def _projection(model: NRDF, vs: TrainingSet, n: int = 256) -> Dict[str, float]:
    """``project()`` with the library's defaults on ``n`` validation samples: mean steps, share
    stopped, median f."""
    from nrdf_manifolds.optim.projection import project

    x = vs.to_local(vs.noisy[:n])
    res = project(model, x, max_steps=100)
    return {
        "steps": float(res.steps.double().mean()),
        "stopped": float((res.steps < 100).double().mean()),
        "median_f": float(res.distances.median()),
    }


def _gradient(model: NRDF, vs: TrainingSet, n: int = 5000) -> Dict[str, Any]:
    """Agreement of the field's gradient with the exact distance field's on ``n`` validation samples."""
    from nrdf_manifolds.model.diagnostics import gradient_agreement

    x = vs.to_local(vs.noisy[:n])
    near = vs.to_local(vs.clean[vs.nearest[:n].long()])
    return gradient_agreement(model, x, near).summary(min_distance=0.1)


def main(argv=None) -> Dict[str, Any]:
    from benchmarks.common import RECIPES

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--prior", choices=tuple(RECIPES), default="body", help="whose pose sets and recipe (its sample counts and second-stage mix)"
    )
    parser.add_argument("--samples", type=int, default=None, help="training samples (default: the shipped recipe's)")
    parser.add_argument("--finetune-samples", type=int, default=100_000)
    parser.add_argument("--val-samples", type=int, default=None, help="validation samples (default: the shipped recipe's)")
    parser.add_argument("--epochs", type=int, default=12)
    parser.add_argument("--batch-size", type=int, default=512)
    parser.add_argument("--candidates", type=int, default=1000)
    parser.add_argument("--only", nargs="+", choices=list(RUNS), default=list(RUNS))
    parser.add_argument(
        "--work", type=Path, default=None, help="sets and models (default /tmp/nrdf-ablations, /tmp/nrdf-ablations-hand for the hand)"
    )
    parser.add_argument("--out", type=Path, default=RESULTS / "train.json", help="the JSON")
    args = parser.parse_args(argv)
    # one folder per prior: the cached validation and training sets are the prior's
    args.work = args.work or Path("/tmp/nrdf-ablations" if args.prior == "body" else "/tmp/nrdf-ablations-hand")
    recipe = RECIPES[args.prior]
    args.samples = args.samples or int(recipe["samples"])
    args.val_samples = args.val_samples or int(recipe["val_samples"])
    train_args = list(recipe["train_args"])
    recipe_mix = float(train_args[train_args.index("--finetune-mix") + 1]) if "--finetune-mix" in train_args else 0.0
    train_name, val_name = str(recipe["train"]), str(recipe["val"])
    args.work.mkdir(parents=True, exist_ok=True)

    val_path, strict_path = args.work / "val-union.npz", args.work / "val-train.npz"
    for path, against in ((val_path, [train_name, val_name]), (strict_path, train_name)):
        if not path.exists():
            build_training_set(
                val_name, path, BuildSettings(samples=args.val_samples, seed=1, candidates=args.candidates), label_set=against
            )
    sets: Dict[str, Path] = {}
    for name in args.only:
        sampler = RUNS[name]["sampler"]
        path = args.work / f"train-{sampler}.npz"
        if sampler not in sets and not path.exists():
            build_training_set(train_name, path, BuildSettings(samples=args.samples, sampler=sampler, candidates=args.candidates))
        sets[sampler] = path

    results: Dict[str, Any] = {}
    vs, strict = TrainingSet.load(val_path), TrainingSet.load(strict_path)
    for name in args.only:
        run = RUNS[name]
        folder = args.work / "models" / name
        finetune, finetune_epochs = None, 0
        if run.get("finetune"):
            finetune = args.work / f"finetune-{run['finetune']}.npz"
            if not finetune.exists():
                build_training_set(
                    train_name, finetune, BuildSettings(samples=args.finetune_samples, sampler=run["finetune"], candidates=args.candidates)
                )
            finetune_epochs = max(1, args.epochs // 3)
        settings = TrainSettings(
            **{
                **BEFORE_RECIPE,
                **dict(
                    norm=run["label"],
                    epochs=args.epochs,
                    finetune_epochs=finetune_epochs,
                    batch_size=args.batch_size,
                    finetune_mix=recipe_mix if run.get("finetune") else 0.0,
                ),
                **run.get("train", {}),
            }
        )
        if not (folder / "config.json").exists() or len(read_config(folder)["metrics"]["history"]) < args.epochs + finetune_epochs:
            train(sets[run["sampler"]], folder, settings, val_set=val_path, finetune_set=finetune)
        history = read_config(folder)["metrics"]["history"]
        model = NRDF.load(folder)
        results[name] = {
            "run": run,
            "history": history,
            "bins": _binned(model, vs, run["label"]),
            "projection": _projection(model, vs),
            "train_only": float(_relative_errors(model, strict, run["label"]).median()),
            "gradient": _gradient(model, vs) if run["label"] in ("l2", "l1", "mean") else None,
        }

    target, target_name = _shipped_target(vs, args.prior)
    if target is None and "default" in results:
        target, target_name = results["default"]["history"][-1]["val"]["median_rel"], "the default row's final"
    lines = [
        f"{args.prior.capitalize()} prior recipe and ablations: {args.samples:,} training samples, {args.epochs} epochs, batch {args.batch_size}; "
        f"validation: {args.val_samples:,} Alg. 1 samples around {val_name} labelled by the nearest pose of {train_name} and {val_name} "
        "(each model against labels in its own norm; bins by the samples' L2 label); 'vs train only': the same samples "
        f"labelled against {train_name} alone. 'Epochs (s) to reach it': the first epoch whose validation error is at most "
        + (f"{target_name} validation error, {target:.3f}." if target is not None else "the default's (no default row run)."),
        "",
        "| model | sampler | label | samples/s | epochs (s) to reach it | val median rel | vs train only | clean val median f | "
        + " | ".join(f"rel {lo:g}-{hi:g}" for lo, hi in zip(DISTANCE_BINS[:-1], DISTANCE_BINS[1:]))
        + " | project() steps (stopped) |",
        "|" + "---|" * (9 + len(DISTANCE_BINS) - 1),
    ]
    grad_bins = next((r["gradient"]["bins"] for r in results.values() if r.get("gradient")), [])
    grad_lines = [
        "Gradient of each field against the exact distance field's (validation samples, labels and directions to the nearest pose of "
        f"{train_name} and {val_name}; an exact L2 field has norm 1 and cosine 1): share of samples at true distance >= 0.1 rad with "
        "|grad f| in [0.8, 1.25], median cosine of grad f to the exact gradient there, and the median cosine per true-distance bin.",
        "",
        "| model | |grad f| in [0.8, 1.25] | median cosine | "
        + " | ".join(f"cos {b['lo']:g}-{b['hi']:g}" for b in grad_bins)
        + " | project() steps |",
        "|" + "---|" * (4 + len(grad_bins)),
    ]
    for name, r in results.items():
        h = r["history"]
        sps = sum(e["samples_per_second"] for e in h) / len(h)
        reach = "-"
        if target is not None:
            for e in h:
                if e["val"]["median_rel"] <= target + 1e-9:
                    reach = f"{e['epoch']} ({sum(x['seconds'] for x in h[: e['epoch']]):.0f})"
                    break
            else:
                reach = "not reached"
        final = h[-1]["val"]
        bins = " | ".join("-" if b["count"] == 0 else f"{b['median_rel']:.3f}" for b in r["bins"])
        lines.append(
            f"| {name} | {r['run']['sampler']} | {r['run']['label']} | {sps:,.0f} | {reach} | {final['median_rel']:.3f} | {r['train_only']:.3f} | "
            f"{final['clean_median']:.4f} | {bins} | {r['projection']['steps']:.1f} ({100 * r['projection']['stopped']:.0f}%) |"
        )
    for name, r in results.items():
        g = r.get("gradient")
        if not g:
            continue
        by = {(b["lo"], b["hi"]): b["median_cosine"] for b in g["bins"]}
        cells = " | ".join("-" if (b["lo"], b["hi"]) not in by else f"{by[(b['lo'], b['hi'])]:.2f}" for b in grad_bins)
        grad_lines.append(f"| {name} | {g['unit_share']:.2f} | {g['median_cosine']:.2f} | {cells} | {r['projection']['steps']:.1f} |")
    lines += ["", *grad_lines]
    table = "\n".join(lines)
    print(table)
    with atomic_path(args.out) as tmp:
        tmp.write_text(
            json.dumps(
                {
                    "run": _provenance.run_record(),
                    "settings": {k: str(v) for k, v in _provenance.portable(vars(args)).items()},
                    "results": results,
                },
                indent=1,
            )
        )
    return results


# ---------------------------------------------------------------------------------------------
# Its tables in the docs, and the shipped priors' validation (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)

#: The shipped priors, whose checkpoints record their final validation.
PRIORS = Path(__file__).resolve().parents[1] / "nrdf_manifolds" / "assets" / "priors"


def priors_table(priors: Path = PRIORS) -> str:
    """The shipped priors' final validation, from their checkpoints' recorded metrics."""
    rows = [
        "| prior | val median relative error | clean held-out median f | grad norm in [0.8, 1.25] (true distance >= 0.1) | median cosine to the exact gradient |",
        "|---|---|---|---|---|",
    ]
    for folder in sorted(p for p in priors.iterdir() if (p / "config.json").is_file()):
        val = json.loads((folder / "config.json").read_text())["metrics"]["final"]["val"]
        grad = val.get("gradient") or {}
        unit = f"{grad['unit_share']:.0%}" if grad else "-"
        cos = f"{grad['median_cosine']:.2f}" if grad else "-"
        rows.append(f"| {folder.name} | {val['median_rel']:.3f} | {val['clean_median']:.4f} | {unit} | {cos} |")
    return "\n".join(rows)


def train_table(results: Path) -> str:
    """Validation, gradient agreement and projection steps per training recipe (``train.json``)."""
    data = json.loads((results / "train.json").read_text())
    rows = [
        "| recipe | val median rel. error | clean val median f | grad norm in [0.8, 1.25] | median cosine | `project()` steps |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in data["results"].items():
        val, g = r["history"][-1]["val"], r.get("gradient") or {}
        unit = f"{g['unit_share']:.0%}" if g else "-"
        cos = f"{g['median_cosine']:.2f}" if g else "-"
        rows.append(f"| {name} | {val['median_rel']:.3f} | {val['clean_median']:.4f} | {unit} | {cos} | {r['projection']['steps']:.1f} |")
    return "\n".join(rows)


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"priors": lambda results: priors_table(), "train": train_table}


if __name__ == "__main__":
    started = time.perf_counter()
    main()
    print(f"total {time.perf_counter() - started:.0f} s")
