"""Retrain the shipped priors from the shipped pose sets with ``nrdf make-training-set`` and
``nrdf train``, and write their model cards.

    python tools/build_priors.py [--only body|hand] [--work /tmp/nrdf-priors]

For each of ``body`` and ``hand``, with the defaults of the commands (this script passes only
paths and sample counts): ``nrdf make-training-set TRAIN --samples N --val-poses VAL`` writes
Alg. 1 samples (half-normal, sigma = pi/4) around the train set labelled by their nearest train
pose (L2 label, FAISS with 1000 exact re-ranked candidates) and, beside them, the paper's
second-stage set (normalised N(0, I) poses, 100,000, labelled the same way) and a validation set
of Alg. 1 samples around the val set labelled against train and val together (the distance to
the data manifold as all the data samples it; the same samples labelled against the train set
alone are reported beside it); then ``nrdf train`` with its defaults, the recipe it chooses by
the skeleton (:mod:`nrdf_manifolds.model.recipes`; spelled out in :data:`RECIPES`): 12 epochs on the
Alg. 1 samples and 4 of fine-tuning on the N(0, I) ones (the body's with a quarter as many
Alg. 1 samples mixed in; the fine-tuning lets RDFGrad stop in a few steps). Poses of other recordings (``body-test``) are
only reported in the card, never used to choose anything. The checkpoints go to
``nrdf_manifolds/assets/priors/<name>/`` with a ``MODEL_CARD.md`` generated from their metrics.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path
from typing import Any, Dict, List, Sequence

from nrdf_manifolds.cli import main as nrdf
from nrdf_manifolds.files import atomic_path
from nrdf_manifolds.model.checkpoint import CONFIG, WEIGHTS
from nrdf_manifolds.tasks.quality import QUALITY_FILE

PRIORS_DIR = Path(__file__).resolve().parents[1] / "nrdf_manifolds" / "assets" / "priors"


def spelled_out(recipe: str) -> List[str]:
    """The ``nrdf train`` options that spell out its defaults for a set taking ``recipe``
    (:func:`nrdf_manifolds.model.recipes.choose_recipe`'s name) at the shipped sets' sizes (12
    epochs of the main stage, which :func:`~nrdf_manifolds.model.recipes.body_epochs` gives the
    body set at its 100,000 samples), for the benchmarks that vary them; this script passes none
    of them: ``nrdf train`` chooses them from the data."""
    from nrdf_manifolds.model.recipes import RECIPES as TRAIN_RECIPES
    from nrdf_manifolds.model.training import TrainSettings

    s = TrainSettings(**TRAIN_RECIPES[recipe])
    return [
        "--epochs",
        str(s.epochs),
        "--finetune-epochs",
        str(s.finetune_epochs),
        "--finetune-mix",
        f"{s.finetune_mix:g}",
        "--batch-size",
        str(s.batch_size),
        "--norm",
        s.norm,
        "--output-beta",
        f"{s.output_beta:g}",
        "--gradient-fraction",
        f"{s.gradient_fraction:g}",
        "--gradient-min-distance",
        f"{s.gradient_min_distance:g}",
        "--gradient-weight",
        f"{s.gradient_weight:g}",
    ]


#: name: train and val pose sets, sample counts (training; validation, when not ``nrdf
#: make-training-set``'s default for that many; the in-distribution check), the recipe ``nrdf
#: train`` chooses for the set and, spelled out, the options it amounts to (``train_args``, for
#: the benchmarks), and ``extra_args`` given to ``nrdf train`` (none for the shipped priors).
RECIPES: Dict[str, Dict[str, object]] = {
    # "test": poses from other recordings, reported in the card, never used for training or selection
    # Body: 100k samples, not 500k. Measured with whole motion contents held out of body-train
    # (punch, respond, slash, drawn at random): 100k samples x 12 epochs stay at a median relative
    # error of 0.105 on them, while 500k x 12 memorise the training poses and climb from 0.104 to
    # 0.209 after the second epoch. The second stage mixes in a quarter as many Alg. 1 samples
    # (body-val error 0.084 against 0.108 without; RDFGrad 8.2 steps against 6.6).
    # Both: the output Softplus sharpened to beta = 1000 and the gradient term on samples at least
    # 0.3 rad from the data (``benchmarks/train.py``, rows ``sharp`` and ``sharp-gradient-*``);
    # nearer the data, or heavier, the term lifts clean poses off zero. Weight chosen on each
    # prior's val set: body 0.03 (body-val: median relative error 0.083 against 0.090 at 0.1,
    # project() 4.3 steps against 2.7, both giving the source poses back 5.75 cm away, 5.97 for
    # the prior before), hand 0.1 (hand-val: relative error 0.047, gradient cosine 0.93).
    # Lighter body weights carry distances better to unseen motion (benchmarks/recipe_variants.py:
    # held-out contents 0.106 at 0 against 0.128 at 0.03) but leave about half of body-test's real
    # poses above 0.05 rad, where 0.03 leaves 30% (median 0).
    # These are nrdf train's defaults (nrdf_manifolds/model/recipes.py; tests/test_defaults.py
    # holds them to what the shipped checkpoints record), and make-training-set's defaults make
    # the second-stage set (as many N(0, I) samples, at most 100k) and the validation set beside
    # the training set.
    "body": {
        "train": "body-train",
        "val": "body-val",
        "test": "body-test",
        "samples": 100_000,
        "val_samples": 20_000,
        "finetune_samples": 100_000,
        "check_samples": 10_000,
        "recipe": "body",
        "train_args": spelled_out("body"),
        "extra_args": [],
    },
    "hand": {
        "train": "hand-train",
        "val": "hand-val",
        "samples": 200_000,
        "val_samples": 10_000,
        "finetune_samples": 100_000,
        "check_samples": 10_000,
        "recipe": "hand",
        "train_args": spelled_out("hand"),
        "extra_args": [],
    },
}


def commands(name: str, work: Path) -> List[List[str]]:
    from nrdf_manifolds.labels.companions import finetune_samples, val_samples

    r = RECIPES[name]
    train_set = work / f"{name}-train.npz"
    sizes = [] if r["val_samples"] == val_samples(int(r["samples"])) else ["--val-samples", str(r["val_samples"])]  # type: ignore[arg-type]
    if r["finetune_samples"] != finetune_samples(int(r["samples"])):  # type: ignore[arg-type]
        sizes += ["--finetune-samples", str(r["finetune_samples"])]
    card = ["--samples-only", "--quiet", "--overwrite"]
    return [
        # The training set, its second stage and its validation set (around r["val"], labelled against both sets).
        [
            "make-training-set",
            str(r["train"]),
            "--out",
            str(train_set),
            "--samples",
            str(r["samples"]),
            "--val-poses",
            str(r["val"]),
            *sizes,
            "--quiet",
            "--overwrite",
        ],
        # Trained in the work folder (resumable there) and copied into the package when done, so
        # a failed run never leaves a half-replaced shipped prior.
        ["train", str(train_set), "--out", str(work / f"{name}-model"), *r.get("extra_args", [])],  # type: ignore[list-item]
        # The validation samples again, labelled against the training poses alone (the card's second table).
        [
            "make-training-set",
            str(r["val"]),
            "--label-set",
            str(r["train"]),
            "--out",
            str(work / f"{name}-val-train.npz"),
            "--samples",
            str(r["val_samples"]),
            "--seed",
            "1",
            *card,
        ],
        # Noise around the test poses, labelled against all the data (the card's generalisation check).
        *(
            [
                [
                    "make-training-set",
                    str(r["test"]),
                    "--label-set",
                    str(r["train"]),
                    "--label-set",
                    str(r["val"]),
                    "--label-set",
                    str(r["test"]),
                    "--out",
                    str(work / f"{name}-test.npz"),
                    "--samples",
                    str(r["val_samples"]),
                    "--seed",
                    "3",
                    *card,
                ]
            ]
            if r.get("test")
            else []
        ),
        # Fresh noisy poses around the training poses (another seed): the in-distribution check.
        [
            "make-training-set",
            str(r["train"]),
            "--out",
            str(work / f"{name}-check.npz"),
            "--samples",
            str(r["check_samples"]),
            "--seed",
            "2",
            *card,
        ],
    ]


def _written_by(cmd: List[str]) -> List[Path]:
    """The files a make-training-set command writes: its --out and, without --samples-only, the sets beside it."""
    from nrdf_manifolds.labels.companions import companion_paths

    out = Path(cmd[cmd.index("--out") + 1])
    return [out] if "--samples-only" in cmd else [out, *companion_paths(out).values()]


def _install(trained: Path, folder: Path) -> None:
    """Copy a finished checkpoint (weights, config, loss curve) into the package, each file atomically."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in (WEIGHTS, CONFIG, "loss.png", QUALITY_FILE):
        if name == QUALITY_FILE and not (trained / name).exists():
            continue
        with atomic_path(folder / name) as tmp:
            shutil.copyfile(trained / name, tmp)


def _check_metrics(name: str, work: Path) -> Dict[str, object]:
    from nrdf_manifolds.labels.knn import PoseIndex
    from nrdf_manifolds.labels.training_set import TrainingSet
    from nrdf_manifolds.model import NRDF
    from nrdf_manifolds.model.training import evaluate

    check = TrainingSet.load(work / f"{name}-check.npz")
    model = NRDF.load(PRIORS_DIR / name)
    out = evaluate(model, check.to_local(check.noisy), check.labels("l2"), check.to_local(check.clean[:5000]))
    strict = TrainingSet.load(work / f"{name}-val-train.npz")
    out["train_only"] = evaluate(model, strict.to_local(strict.noisy), strict.labels("l2"), strict.to_local(strict.around))
    truth, _ = PoseIndex(strict.clean, norm="l2").query(strict.around, candidates=200)
    out["val_clean_truth"] = float(truth.median())
    if RECIPES[name].get("test"):
        test = TrainingSet.load(work / f"{name}-test.npz")
        out["test"] = evaluate(model, test.to_local(test.noisy), test.labels("l2"), test.to_local(test.around))
        far, _ = PoseIndex(strict.clean, norm="l2").query(test.around, candidates=200)
        out["test_clean_truth"] = float(far.median())
    return out


def _quality_section(folder: Path) -> List[str]:
    """The card's copy of the quality report ``nrdf train`` printed (its ``quality.json``)."""
    from nrdf_manifolds.tasks.quality import report_lines

    path = folder / QUALITY_FILE
    if not path.exists():
        return []
    lines = report_lines(json.loads(path.read_text()))
    return [
        "## Quality report (printed by `nrdf train`, in `quality.json`)",
        "",
        *[f"- {line.strip()}" for line in lines[1:]],
        "",
        lines[0].rstrip(":") + " of the validation set.",
        "",
    ]


def _gradient_section(gradient: Any) -> List[str]:
    """The card's comparison of the field's gradient with the exact distance field's, when the
    checkpoint's validation recorded it."""
    if not gradient:
        return []
    rows = [
        "## The field's gradient against the exact distance field's (same samples)",
        "An exact L2 distance field has a unit-norm gradient pointing away from the nearest data pose, along which "
        "one step of RDFGrad (Eq. 8, alpha = 1) lands on the data "
        "(docs/deviations.md, 'A gradient term, away from the data').",
        "",
        f"- At true distance >= {gradient['min_distance']:g} rad: |grad f| in [0.8, 1.25] for {gradient['unit_share']:.0%} of the samples, "
        f"median cosine to the exact gradient {gradient['median_cosine']:.2f} (over all samples {gradient['median_cosine_all']:.2f}).",
        "",
        "| true distance (rad) | samples | |grad f| in [0.8, 1.25] | median |grad f| | median cosine |",
        "|---|---|---|---|---|",
    ]
    rows += [
        f"| {b['lo']:g}-{b['hi']:g} | {b['count']} | {b['unit_share']:.0%} | {b['median_norm']:.2f} | {b['median_cosine']:.2f} |"
        for b in gradient["bins"]
    ]
    return rows + [""]


def _bin_table(bins: List[Dict[str, Any]]) -> List[str]:
    rows = ["| true distance (rad) | samples | median abs error | median rel error |", "|---|---|---|---|"]
    return rows + [f"| {b['lo']:g}-{b['hi']:g} | {b['count']} | {b['median_abs']:.4f} | {b['median_rel']:.3f} |" for b in bins]


def _test_section(r: Dict[str, Any], check: Dict[str, Any]) -> List[str]:
    """The card's generalisation check on another recording set, when the recipe names one."""
    if "test" not in check:
        return []
    t = check["test"]
    return [
        f"## Other recordings (`{r['test']}`, never used for training or model selection)",
        f"Alg. 1 noise around `{r['test']}`, labelled against `{r['train']}`, `{r['val']}` and `{r['test']}` together. "
        f"These poses lie a median {check['test_clean_truth']:.3f} rad (L2) from the nearest training pose.",
        "",
        f"- Median relative error {t['median_rel']:.3f}, median absolute error {t['median_abs']:.4f} rad "
        f"(median label {t['median_label']:.3f} rad).",
        f"- Median predicted distance of the clean poses: {t['clean_median']:.4f} rad "
        f"({t['clean_median'] / max(t['median_label'], 1e-9):.1%} of the median noisy label).",
        "",
        *_bin_table(t["bins"]),
        "",
    ]


def model_card(name: str, seconds: Dict[str, float], work: Path, reused: Sequence[str] = ()) -> str:
    """The model card of a trained prior, from its checkpoint's recorded facts and metrics."""
    folder = PRIORS_DIR / name
    check = _check_metrics(name, work)
    config = json.loads((folder / "config.json").read_text())
    facts = config["provenance"]["training"]
    final = config["metrics"]["final"]
    val = final.get("val", {})
    r = RECIPES[name]
    params = config["model"]
    strict = check["train_only"]
    lines = [
        f"# NRDF prior: {name}",
        "",
        f'`NRDF.from_pretrained("{name}")`. Trained by `python tools/build_priors.py --only {name}`.',
        "",
        "## Data",
        f"- Poses: shipped set `{r['train']}` ({facts['train_set']['samples']:,} Alg. 1 samples around its poses), "
        f"validation on `{r['val']}` (poses never trained on), see `nrdf_manifolds/assets/README.md`.",
        f"- Joints ({len(params['joint_names'])}): {', '.join(params['joint_names'])}.",
        "- Sampler: Alg. 1, half-normal distances with sigma = pi/4, directions uniform in the tangent space; "
        f"fine-tuning (the paper's second stage): {facts.get('finetune_set') or 'none'}, normalised N(0, I) poses labelled the same way"
        + (
            f", with {facts['settings']['finetune_mix']:g} Alg. 1 samples per N(0, I) one mixed in."
            if facts["settings"].get("finetune_mix")
            else "."
        ),
        "- Label: distance to the nearest training pose under the **L2 (Riemannian) pose norm**, FAISS over "
        "antipodally invariant keys with 1000 exactly re-ranked candidates. L2 is the norm for which the "
        "field's gradient has unit norm, so RDFGrad's step (Eq. 8) at alpha = 1 lands on the zero set "
        "(docs/deviations.md, 'The label norm decides whether RDFGrad works': with the paper's L1 labels alpha = 1 diverges).",
        f"- License: derived from {'Bandai Namco Research Motion Dataset (CC BY-NC 4.0)' if name == 'body' else 'ManipNet (CC BY-NC)'}; "
        "non-commercial use only.",
        "",
        "## Model",
        f"- Hierarchical per-joint encoders ({params['encoder_hidden']} hidden, {params['encoder_out']} out) along the "
        f"kinematic tree, decoder {params['decoder']}, Softplus output (beta {params.get('output_beta', 1.0):g}); re-centring and feature "
        "standardisation stored in the checkpoint; exactly invariant to flipping any joint's sign.",
        f"- Training: {json.dumps(facts['settings'])}.",
        "- Time on this 2-core machine (one thread per job, shared with other jobs): "
        + (f"building the training sets {seconds['data']:.0f} s, " if "data" in seconds else "")
        + f"training {seconds.get('train', float('nan')):.0f} s"
        + (
            f" ({', '.join(Path(r).name for r in reused)} reused from an earlier build with the same settings; their build time not counted)."
            if reused
            else "."
        ),
        "",
        "## Validation (held-out poses; labels: distance to the nearest pose of train and val together)",
        f"Alg. 1 noise around `{r['val']}` (poses never trained on), each sample labelled by its distance to the "
        f"nearest pose of `{r['train']}` and `{r['val']}` together: the distance to the data manifold as all the "
        "data samples it, on which held-out poses lie at 0.",
        "",
        f"- Median relative error of the predicted distance on noisy poses: {val.get('median_rel', float('nan')):.3f}; "
        f"median absolute error {val.get('median_abs', float('nan')):.4f} rad; median label {val.get('median_label', float('nan')):.3f} rad.",
        f"- Median predicted distance of the clean held-out poses: {val.get('clean_median', float('nan')):.4f} rad "
        f"({val.get('clean_median', float('nan')) / max(val.get('median_label', float('nan')), 1e-9):.1%} of the median noisy label).",
        "",
        *_bin_table(val.get("bins", [])),
        "",
        *_gradient_section(val.get("gradient")),
        *_quality_section(folder),
        "## The same samples labelled against the training poses alone",
        f"- Median relative error {strict['median_rel']:.3f}, median absolute error {strict['median_abs']:.4f} rad "
        f"(median label {strict['median_label']:.3f} rad).",
        "",
        *_bin_table(strict["bins"]),
        "",
        "The held-out poses themselves lie a median "
        f"{check['val_clean_truth']:.3f} rad (L2) from the nearest training pose, and the field "
        "predicts about 0 there: it treats unseen plausible poses as plausible instead of reproducing the "
        "distance to the finite training set, which is what most of the relative error in this table measures "
        "(labels against the training poses alone would call every held-out pose implausible).",
        "",
        *_test_section(r, check),
        "## In distribution (fresh noisy poses around the training poses, another seed)",
        f"- Median relative error {check['median_rel']:.3f}, median absolute error {check['median_abs']:.4f} rad "
        f"(median label {check['median_label']:.3f} rad); clean training poses: median prediction {check['clean_median']:.4f} rad.",
        "",
        *_bin_table(check["bins"]),
    ]
    lines += ["", "![loss curve](loss.png)"]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", choices=sorted(RECIPES), default=None)
    parser.add_argument("--work", type=Path, default=Path("/tmp/nrdf-priors"), help="where the training sets and the training run go")
    parser.add_argument(
        "--reuse-sets",
        action="store_true",
        help="keep training sets already in --work instead of rebuilding them (they are deterministic for their settings)",
    )
    args = parser.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    for name in [args.only] if args.only else list(RECIPES):
        seconds: Dict[str, float] = {}
        reused: List[str] = []
        for i, cmd in enumerate(commands(name, args.work)):
            if cmd[0] == "make-training-set" and args.reuse_sets and all(p.exists() for p in _written_by(cmd)):
                print(f"reusing {cmd[cmd.index('--out') + 1]}", flush=True)
                reused.append(cmd[cmd.index("--out") + 1])
                continue
            print("nrdf " + " ".join(cmd), flush=True)
            start = time.perf_counter()
            status = nrdf(cmd)
            key = "train" if cmd[0] == "train" else "data"
            seconds[key] = seconds.get(key, 0.0) + time.perf_counter() - start
            if status:
                return status
            if cmd[0] == "train":
                _install(args.work / f"{name}-model", PRIORS_DIR / name)
        with atomic_path(PRIORS_DIR / name / "MODEL_CARD.md") as tmp:
            tmp.write_text(model_card(name, seconds, args.work, reused))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
