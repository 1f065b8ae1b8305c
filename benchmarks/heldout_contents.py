"""Generalisation to unseen motions: why the shipped body prior trains on 100k samples, not 500k.

Whole motion contents (``--held-out``, by default three drawn at random with seed 0: punch,
respond, slash) are taken out of body-train; each recipe is trained on the rest and validated,
every epoch, on Alg. 1 noise around the held-out contents labelled against all of body-train
(the distance to the data manifold as all the data samples it). The table and plot give the
median relative error and the held-out clean poses' median f per epoch, one column per number
of training samples: a recipe that memorises its training poses gets worse on the held-out
motions as it trains on, while its error on the training distribution keeps falling.

    python -m benchmarks.heldout_contents [--samples 100000 500000] [--epochs 12] [--work /tmp/nrdf-heldout]

Writes ``heldout_contents.json`` and ``.png`` to ``benchmark-results/`` (``--out``; the committed ones are in ``benchmarks/results/``). About 15 minutes of one core
with the defaults (building the 500k set is most of it); everything is cached in ``--work``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Dict, List

import numpy as np

from benchmarks import _provenance
from benchmarks.common import content, split_by_content
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.files import atomic_path, json_safe
from nrdf_manifolds.labels.training_set import BuildSettings, build_training_set
from nrdf_manifolds.model.checkpoint import read_config
from nrdf_manifolds.model.recipes import BEFORE_RECIPE
from nrdf_manifolds.model.training import TrainSettings, train

#: Where results go unless --out says otherwise: a working folder, not the committed
#: benchmarks/results/ (pass --out benchmarks/results/... to update those tables).
RESULTS = Path("benchmark-results")


def main(argv=None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, nargs="+", default=[100_000, 500_000])
    parser.add_argument("--epochs", type=int, default=12)
    parser.add_argument("--batch-size", type=int, default=512)
    parser.add_argument("--val-samples", type=int, default=10_000)
    parser.add_argument("--candidates", type=int, default=1000)
    parser.add_argument("--held-out", nargs="+", default=None, help="contents to hold out (default: 3 at random, seed 0)")
    parser.add_argument("--work", type=Path, default=Path("/tmp/nrdf-heldout"))
    parser.add_argument("--out", type=Path, default=RESULTS / "heldout_contents.json", help="the JSON (the .png beside it)")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)

    poses = PoseSet.from_asset("body-train")
    contents = sorted({content(c) for c in poses.clips})
    held_out = args.held_out or sorted(np.random.default_rng(0).choice(contents, 3, replace=False).tolist())
    rest, held = split_by_content(poses, held_out)
    val = args.work / "cv-val.npz"
    if not val.exists():
        build_training_set(
            held,
            val,
            BuildSettings(samples=args.val_samples, seed=1, candidates=args.candidates),
            label_set=[rest, held],
            progress=not args.quiet,
        )
    curves: Dict[int, List[Dict[str, float]]] = {}
    for n in args.samples:
        sets = args.work / f"cv-train-{n}.npz"
        if not sets.exists():
            build_training_set(rest, sets, BuildSettings(samples=n, candidates=args.candidates), progress=not args.quiet)
        folder = args.work / f"model-{n}-{args.epochs}"
        if not (folder / "config.json").exists() or len(read_config(folder)["metrics"]["history"]) < args.epochs:
            train(
                sets,
                folder,
                TrainSettings(**{**BEFORE_RECIPE, "epochs": args.epochs, "batch_size": args.batch_size, "norm": "l2"}),
                val_set=val,
                progress=not args.quiet,
            )
        curves[n] = [
            {
                "epoch": h["epoch"],
                "median_rel": h["val"]["median_rel"],
                "clean_median": h["val"]["clean_median"],
                "train_loss": h["train_loss"],
            }
            for h in read_config(folder)["metrics"]["history"]
        ]

    lines = [
        f"Held-out motion contents: {', '.join(held_out)} ({len(held):,} poses) out of body-train; trained on the other "
        f"{len(contents) - len(held_out)} contents ({len(rest):,} poses), {args.epochs} epochs, batch {args.batch_size}, L2 labels, "
        f"no second stage. Validation: {args.val_samples:,} Alg. 1 samples around the held-out poses, labelled against all of body-train. "
        "Per epoch: median relative error on them / median f of the held-out clean poses / training loss.",
        "",
        "| epoch | " + " | ".join(f"{n:,} samples" for n in args.samples) + " |",
        "|---|" + "---|" * len(args.samples),
    ]
    for e in range(args.epochs):
        lines.append(
            f"| {e + 1} | "
            + " | ".join(
                f"{curves[n][e]['median_rel']:.3f} / {curves[n][e]['clean_median']:.4f} / {curves[n][e]['train_loss']:.4f}"
                for n in args.samples
            )
            + " |"
        )
    best = {n: min(c, key=lambda r: r["median_rel"]) for n, c in curves.items()}
    lines += [
        "",
        "Best and last epoch: "
        + "; ".join(
            f"{n:,} samples: {best[n]['median_rel']:.3f} (epoch {best[n]['epoch']}), last {curves[n][-1]['median_rel']:.3f}"
            for n in args.samples
        )
        + ".",
        "",
        f"![curves]({args.out.with_suffix('.png').name})",
        "",
    ]
    table = "\n".join(lines)
    print(table)
    with atomic_path(args.out) as tmp:
        tmp.write_text(
            json.dumps(
                json_safe(
                    {
                        "run": _provenance.run_record(),
                        "settings": _provenance.portable(vars(args)),
                        "held_out": held_out,
                        "curves": {str(k): v for k, v in curves.items()},
                    }
                ),
                allow_nan=False,
                indent=1,
            )
        )
    _plot(curves, args.out.with_suffix(".png"))
    return {"held_out": held_out, "curves": curves}


def _plot(curves: Dict[int, List[Dict[str, float]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for n, c in curves.items():
        epochs = [r["epoch"] for r in c]
        a.plot(epochs, [r["median_rel"] for r in c], "o-", label=f"{n:,} samples")
        b.semilogy(epochs, [r["train_loss"] for r in c], "o-", label=f"{n:,} samples")
    a.set(xlabel="epoch", ylabel="median relative error, held-out motions", title="unseen motions")
    b.set(xlabel="epoch", ylabel="training loss", title="training distribution")
    a.legend(), b.legend()
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
