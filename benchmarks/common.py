"""What more than one benchmark uses, in one module (a benchmark imports this and ``_provenance``, never another benchmark).

* pose databases and content splits: :func:`databases` (``scale``, ``labelling``), :func:`split_by_content`
  (``heldout_contents`` and the held-out-contents protocol below);
* exact fields: :func:`labelled_set`, :func:`agreement_row` (``field_gradient``, ``mirror``);
* training and scoring variants of the shipped body recipe (``mirror``, ``recipe_variants``): every set and
  model is built with the ``nrdf`` command line into a work folder and reused from there (a training set that
  exists, or a model folder with a ``config.json``, is not rebuilt), and their shared table rows
  (:func:`body_models_lines`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np
import torch

from nrdf_manifolds.cli import main as nrdf
from nrdf_manifolds.data.poseset import PoseSet, read_splits
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.labels.training_set import BuildSettings, TrainingSet, build_training_set
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.checkpoint import read_config
from nrdf_manifolds.model.diagnostics import GradientAgreement
from tools.build_priors import RECIPES  # the shipped recipes, defined once where the shipped priors are built

#: Distance bins (rad) of the gradient-agreement summaries.
BINS = (0.0, 0.1, 0.3, 0.6, 1.0, float("inf"))
#: prior: its training poses and the held-out sets it is measured on (each labelled against the
#: training poses, the val poses and itself together, as the priors' cards and train.py do).
SETS: Dict[str, Dict[str, Any]] = {
    "body": {"train": "body-train", "held_out": {"body-val": ["body-val"], "body-test": ["body-val", "body-test"]}},
    "hand": {"train": "hand-train", "held_out": {"hand-val": ["hand-val"]}},
}


def databases(base: torch.Tensor, scales: Sequence[int], sigma: float, gen: torch.Generator) -> torch.Tensor:
    """``base`` followed by ``max(scales) - 1`` perturbed copies of it, one copy per draw (so each
    smaller database is a prefix of the larger ones), (max(scales) N, K, 4) float32."""
    copies = max(scales) - 1
    out = torch.empty((copies + 1) * len(base), *base.shape[1:], dtype=base.dtype)
    out[: len(base)] = base
    sources = torch.arange(len(base))
    for c in range(copies):
        out[(c + 1) * len(base) : (c + 2) * len(base)] = sample(base, len(base), sigma=sigma, sources=sources, generator=gen).poses
    return out


def split_files(folder: Path, split: str) -> List[Path]:
    """The clip files of ``split`` in a data folder, in its ``splits.tsv``'s order."""
    return [folder / name for name, which in read_splits(folder / "splits.tsv").items() if which.strip() == split]


def content(clip: str) -> str:
    """A Bandai clip's motion content: ``dataset-1_<content>_<style>_<take>``."""
    return clip.split("_")[1]


def split_by_content(poses: PoseSet, held_out: List[str]):
    """``(rest, held)``: the poses of the other contents and of ``held_out``."""
    held = np.array([content(poses.clips[c]) in held_out for c in poses.clip_ids])
    if not held.any() or held.all():
        raise SystemExit(f"--held-out {held_out} leaves no poses on one side (contents: {sorted({content(c) for c in poses.clips})})")
    return poses.subset(np.nonzero(~held)[0]), poses.subset(np.nonzero(held)[0])


def labelled_set(work: Path, name: str, around: str, against: Sequence[str], samples: int, seed: int, candidates: int) -> TrainingSet:
    """``work/NAME.npz``: Alg. 1 noise around the pose set ``around`` labelled against ``against``, built once."""
    path = work / f"{name}.npz"
    if not path.exists():
        build_training_set(
            around, path, BuildSettings(samples=samples, seed=seed, candidates=candidates), label_set=list(against), progress=False
        )
    return TrainingSet.load(path)


def agreement_row(a: GradientAgreement, values: torch.Tensor, labels: torch.Tensor, bins_by: torch.Tensor) -> Dict[str, Any]:
    """The summary at true distance >= 0.1 (``bins_by``: the all-data distance, so rows share bins)."""
    a = GradientAgreement(a.grad_norm, a.cosine, bins_by)
    s = a.summary(min_distance=0.1, bins=BINS)
    s["median_rel"] = float(((values - labels).abs() / labels.clamp_min(1e-6)).median())
    return s


#: The motion contents taken out of body-train in the held-out-contents protocol (three drawn at
#: random with seed 0, as ``benchmarks/heldout_contents.py`` draws them).
HELD_OUT = ["punch", "respond", "slash"]
#: ``nrdf train`` options of the second stage, left out in the held-out-contents protocol.
FINETUNE_OPTIONS = ("--finetune-epochs", "--finetune-mix")
#: A clean held-out pose counts as lifted off the zero set above this predicted distance (rad).
LIFTED = 0.05


def run(args: List[str]) -> None:
    """``nrdf ARGS``, stopping the benchmark with the command line when it fails."""
    if nrdf(args) != 0:
        raise SystemExit(f"nrdf {' '.join(args)} failed")


def training_set(out: Path, args: List[str]) -> Path:
    """``nrdf make-training-set ARGS --out OUT``, unless ``out`` exists."""
    if not out.exists():
        run(
            ["make-training-set", *args, "--out", str(out), "--samples-only", "--quiet"]
        )  # the sets each benchmark names, nothing beside them
    return out


def trained(folder: Path, args: List[str]) -> Path:
    """``nrdf train ARGS --out FOLDER``, unless the folder holds a finished model."""
    if not (folder / "config.json").exists():
        run(["train", *args, "--out", str(folder), "--quiet"])
    return folder


def without_options(args: Sequence[str], options: Sequence[str] = FINETUNE_OPTIONS) -> List[str]:
    """``args`` with each option of ``options`` and its value removed."""
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
        elif a in options:
            skip = True
        else:
            out.append(a)
    return out


def option_value(args: Sequence[str], option: str) -> str:
    """The value ``args`` give ``option`` (the last one, as argparse reads it)."""
    values = [v for a, v in zip(args, args[1:]) if a == option]
    if not values:
        raise KeyError(f"the recipe does not set {option}")
    return values[-1]


def with_option(args: Sequence[str], option: str, value: str) -> List[str]:
    """``args`` with ``option`` set to ``value`` (replacing the recipe's value, if it has one)."""
    return [*without_options(args, (option,)), option, value]


def clean_poses(model: Path) -> Dict[str, Dict[str, float]]:
    """Per held-out set: the median prediction on its clean poses and the share above :data:`LIFTED`
    (real poses of unseen styles or recordings, which a prior that generalises puts near 0)."""
    net = NRDF.load(model)
    out = {}
    for name in ("body-val", "body-test"):
        x = PoseSet.from_asset(name).local_quaternions()
        with torch.no_grad():
            f = torch.cat([net(x[i : i + 4096]) for i in range(0, len(x), 4096)])
        out[name] = {"median": float(f.median()), "lifted_share": float((f > LIFTED).float().mean())}
    return out


def summary_row(name: str, measured: Dict[str, Any]) -> Dict[str, Any]:
    """One table row from ``field_gradient.measure`` plus :func:`clean_poses` (under ``"clean"``):
    per held-out set the gradient agreement and relative error against all the data's field,
    ``project()``'s steps and source joint error, and the clean poses' predictions."""
    row: Dict[str, Any] = {"model": name}
    for where in ("body-val", "body-test"):
        a, d = measured["agreement"][where]["prior vs all data's field"], measured["denoising"][where]
        row[where] = {
            "unit_share": a["unit_share"],
            "median_cosine": a["median_cosine"],
            "median_rel": a["median_rel"],
            "steps": d["steps"],
            "source_cm": d["source_cm"],
            "clean_median": measured["clean"][where]["median"],
            "clean_lifted": measured["clean"][where]["lifted_share"],
        }
    return row


def recipe() -> Dict[str, Any]:
    """The shipped body recipe (``tools/build_priors.py``'s ``RECIPES["body"]``: pose sets, sample
    counts, ``nrdf train`` arguments), looked up when called."""
    return RECIPES["body"]


def heldout_contents_sets(work: Path) -> Tuple[Path, Path, Dict[str, int]]:
    """The held-out-contents protocol's sets in ``work``: the body-train poses of the other contents,
    Alg. 1 noise around the held-out ones labelled against all of body-train (10,000 samples,
    seed 1), and the pose counts of both sides."""
    rest, held = split_by_content(PoseSet.from_asset("body-train"), HELD_OUT)
    rest_path, held_path = work / "cv-rest.npz", work / "cv-held.npz"
    if not rest_path.exists():
        rest.save(rest_path)
        held.save(held_path)
    val = training_set(
        work / "cv-val.npz",
        [str(held_path), "--label-set", str(rest_path), "--label-set", str(held_path), "--samples", "10000", "--seed", "1"],
    )
    return rest_path, val, {"train": len(rest), "held_out": len(held)}


def validation_curve(model: Path) -> Dict[str, Any]:
    """A trained model's validation curve (median relative error and clean median per epoch), its last and best error."""
    history = read_config(model)["metrics"]["history"]
    curve = [{"epoch": h["epoch"], "median_rel": h["val"]["median_rel"], "clean_median": h["val"]["clean_median"]} for h in history]
    return {"curve": curve, "last": curve[-1]["median_rel"], "best": min(c["median_rel"] for c in curve)}


def full_recipe_sets(work: Path, name: str, flags: Sequence[str] = ()) -> Tuple[Path, Path, Path]:
    """The full recipe's sets in ``work``: Alg. 1 training samples and the second stage's N(0, I)
    ones around body-train (built with the extra ``make-training-set`` ``flags``, cached under
    ``name``), and the validation samples around body-val."""
    val = training_set(
        work / "body-val.npz",
        ["body-val", "--label-set", "body-train", "--label-set", "body-val", "--samples", str(recipe()["val_samples"]), "--seed", "1"],
    )
    train_set = training_set(work / f"body-train-{name}.npz", ["body-train", "--samples", str(recipe()["samples"]), *flags])
    gauss = training_set(
        work / f"body-gauss-{name}.npz", ["body-train", "--samples", str(recipe()["finetune_samples"]), "--sampler", "gaussian", *flags]
    )
    return train_set, gauss, val


BODY_MODELS_CAPTION = (
    "on noise around each held-out set, labelled against all the data, "
    "|grad f| in [0.8, 1.25] / median cosine (true distance >= 0.1 rad) / median relative error; `project()` mean steps / "
    "source joint error (cm); on the set's clean poses, median f (rad) / share with f > 0.05 rad."
)


def body_models_lines(summary: List[Dict[str, Any]]) -> List[str]:
    """One row per body model of :func:`summary_row`: gradient, error, ``project()`` and clean poses on body-val and body-test."""
    lines = [
        "| model | body-val: gradient | body-val: rel. error | body-val: steps / source cm | body-val: clean poses | body-test: gradient | body-test: rel. error | body-test: steps / source cm | body-test: clean poses |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        cells = []
        for where in ("body-val", "body-test"):
            m = r[where]
            cells += [
                f"{m['unit_share']:.0%} / {m['median_cosine']:.2f}",
                f"{m['median_rel']:.3f}",
                f"{m['steps']:.2f} / {m['source_cm']:.2f}",
                f"{m['clean_median']:.3f} / {m['clean_lifted']:.0%}",
            ]
        lines.append(f"| {r['model']} | " + " | ".join(cells) + " |")
    return lines
