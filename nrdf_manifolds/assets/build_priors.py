"""Retrain the shipped priors from the shipped pose sets with ``nrdf make-training-set`` and
``nrdf train``, and write their model cards.

    python -m nrdf_manifolds.assets.build_priors [--only body|hand] [--work /tmp/nrdf-priors]

For each of ``body`` and ``hand``: Alg. 1 samples (half-normal, sigma = pi/4) around the train
set labelled by their nearest train pose (L2 label, FAISS with 1000 exact re-ranked candidates),
a validation set of Alg. 1 samples around the val set labelled against the train set, then
``nrdf train`` with the settings in :data:`RECIPES`. The checkpoints go to
``nrdf_manifolds/assets/priors/<name>/`` with a ``MODEL_CARD.md`` generated from their metrics.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Dict, List

from ..cli import main as nrdf

PRIORS_DIR = Path(__file__).resolve().parent / "priors"

#: name: (train set, val set, training samples, val samples, nrdf train arguments)
RECIPES: Dict[str, Dict[str, object]] = {
    "body": {"train": "body-train", "val": "body-val", "samples": 500_000, "val_samples": 20_000,
             "train_args": ["--epochs", "12", "--batch-size", "512", "--label", "l2"]},
    "hand": {"train": "hand-train", "val": "hand-val", "samples": 200_000, "val_samples": 10_000,
             "train_args": ["--epochs", "12", "--batch-size", "512", "--label", "l2"]},
}


def commands(name: str, work: Path) -> List[List[str]]:
    r = RECIPES[name]
    train_set, val_set = work / f"{name}-train.npz", work / f"{name}-val.npz"
    return [
        ["make-training-set", str(r["train"]), "--out", str(train_set), "--samples", str(r["samples"]), "--quiet", "--overwrite"],
        ["make-training-set", str(r["val"]), "--label-set", str(r["train"]), "--out", str(val_set),
         "--samples", str(r["val_samples"]), "--seed", "1", "--quiet", "--overwrite"],
        ["train", str(train_set), "--val", str(val_set), "--out", str(PRIORS_DIR / name), *r["train_args"]],  # type: ignore[list-item]
    ]


def model_card(name: str, seconds: Dict[str, float]) -> str:
    """The model card of a trained prior, from its checkpoint's recorded facts and metrics."""
    folder = PRIORS_DIR / name
    config = json.loads((folder / "config.json").read_text())
    facts = config["provenance"]["training"]
    final = config["metrics"]["final"]
    val = final.get("val", {})
    r = RECIPES[name]
    params = config["model"]
    lines = [
        f"# NRDF prior: {name}",
        "",
        f"`NRDF.from_pretrained(\"{name}\")`. Trained by `python -m nrdf_manifolds.assets.build_priors --only {name}`.",
        "",
        "## Data",
        f"- Poses: shipped set `{r['train']}` ({facts['train_set']['samples']:,} Alg. 1 samples around its poses), "
        f"validation on `{r['val']}` (poses never trained on), see `nrdf_manifolds/assets/README.md`.",
        f"- Joints ({len(params['joint_names'])}): {', '.join(params['joint_names'])}.",
        "- Sampler: Alg. 1, half-normal distances with sigma = pi/4, directions uniform in the tangent space.",
        "- Label: distance to the nearest training pose under the **L2 (Riemannian) pose norm**, FAISS over "
        "antipodally invariant keys with 1000 exactly re-ranked candidates. L2 is the norm for which the "
        "field's gradient has unit norm, so RDFGrad's step (Eq. 8) at alpha = 1 lands on the zero set "
        "(DESIGN.md section 3: with the paper's L1 labels alpha = 1 diverges).",
        f"- License: derived from {'Bandai Namco Research Motion Dataset (CC BY-NC 4.0)' if name == 'body' else 'ManipNet (CC BY-NC)'}; "
        "non-commercial use only.",
        "",
        "## Model",
        f"- Hierarchical per-joint encoders ({params['encoder_hidden']} hidden, {params['encoder_out']} out) along the "
        f"kinematic tree, decoder {params['decoder']}, Softplus output; re-centring and feature "
        "standardisation stored in the checkpoint; exactly invariant to flipping any joint's sign.",
        f"- Training: {json.dumps(facts['settings'])}.",
        f"- Time on 2 CPU cores: building the training set {seconds.get('data', float('nan')):.0f} s, "
        f"training {seconds.get('train', float('nan')):.0f} s.",
        "",
        "## Validation (held-out poses, labels against the training poses)",
        f"- Median relative error of the predicted distance on noisy poses: {val.get('median_rel', float('nan')):.3f}; "
        f"median absolute error {val.get('median_abs', float('nan')):.4f} rad; median label {val.get('median_label', float('nan')):.3f} rad.",
        f"- Median predicted distance of the clean held-out poses: {val.get('clean_median', float('nan')):.4f} rad "
        f"({val.get('clean_median', float('nan')) / max(val.get('median_label', float('nan')), 1e-9):.1%} of the median noisy label).",
        "",
        "| true distance (rad) | samples | median abs error | median rel error |",
        "|---|---|---|---|",
    ]
    for b in val.get("bins", []):
        lines.append(f"| {b['lo']:g}-{b['hi']:g} | {b['count']} | {b['median_abs']:.4f} | {b['median_rel']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", choices=sorted(RECIPES), default=None)
    parser.add_argument("--work", type=Path, default=Path("/tmp/nrdf-priors"), help="where the training sets go")
    args = parser.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    for name in [args.only] if args.only else list(RECIPES):
        seconds: Dict[str, float] = {}
        for i, cmd in enumerate(commands(name, args.work)):
            print("nrdf " + " ".join(cmd), flush=True)
            start = time.perf_counter()
            status = nrdf(cmd)
            seconds["data" if i < 2 else "train"] = seconds.get("data" if i < 2 else "train", 0.0) + time.perf_counter() - start
            if status:
                return status
        (PRIORS_DIR / name / "MODEL_CARD.md").write_text(model_card(name, seconds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
