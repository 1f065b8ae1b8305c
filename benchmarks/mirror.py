"""Left-right mirroring of the body training poses (``make-training-set --mirror``): measured, per seed.

Two protocols, each training the body prior with and without the mirror images of its training
poses (:func:`nrdf_manifolds.data.mirror.with_mirrored`), everything else the shipped recipe
(``tools/build_priors.py``'s ``RECIPES["body"]``):

* **held-out contents** (a validation protocol, as ``benchmarks/heldout_contents.py``): whole
  motion contents (punch, respond, slash) taken out of body-train, the prior trained on the rest
  (no second stage) and validated every epoch on Alg. 1 noise around the held-out contents,
  labelled against all of body-train. Mirroring can only help here by the poses it adds: the
  held-out contents' own mirror images are not in the training poses.
* **the full recipe** on body-val and body-test, seeds ``--seeds``: ``benchmarks/field_gradient.py``'s
  measurements (gradient agreement with the all-data field, median relative error, ``project()``
  steps and source joint error) and the clean held-out poses' predictions.

The unmirrored full recipe is the shipped recipe (retrained here, not read from the package).
Each full-recipe model is also scored on the clean held-out poses themselves: their median
prediction and the share above 0.05 rad. Beside them, the memoriser of each set
of training poses (its exact distance field) scored as the priors are. Everything is cached in ``--work``: a model folder with a ``config.json`` is not
retrained.

    python benchmarks/mirror.py [--seeds 0 1 2] [--work /tmp/nrdf-mirror] [--out benchmark-results/mirror.md]

About 70 minutes of one core with the defaults (eight trainings).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Dict, List

import torch

from nrdf_manifolds.cli import main as nrdf
from nrdf_manifolds.data.mirror import with_mirrored
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.files import atomic_path, json_safe
from nrdf_manifolds.labels.knn import PoseIndex
from nrdf_manifolds.math import pose_distance, pose_distance_gradient
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.checkpoint import read_config
from nrdf_manifolds.model.diagnostics import compare_gradients

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/_provenance.py and the other benchmarks
sys.path.insert(0, str(ROOT))  # tools/build_priors.py: the shipped recipe
import _provenance  # noqa: E402
import field_gradient  # noqa: E402
from heldout_contents import split_by_content  # noqa: E402
from report import mirror_lines  # noqa: E402
from tools.build_priors import RECIPES  # noqa: E402

RESULTS = Path("benchmark-results")
HELD_OUT = ["punch", "respond", "slash"]
#: ``nrdf train`` options of the second stage, left out in the held-out-contents protocol.
_FINETUNE_OPTIONS = ("--finetune-epochs", "--finetune-mix")


def _run(args: List[str]) -> None:
    if nrdf(args) != 0:
        raise SystemExit(f"nrdf {' '.join(args)} failed")


def _set(out: Path, args: List[str]) -> Path:
    if not out.exists():
        _run(["make-training-set", *args, "--out", str(out), "--quiet"])
    return out


def _trained(folder: Path, args: List[str]) -> Path:
    if not (folder / "config.json").exists():
        _run(["train", *args, "--out", str(folder), "--quiet"])
    return folder


def _without_finetuning(args: List[str]) -> List[str]:
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
        elif a in _FINETUNE_OPTIONS:
            skip = True
        else:
            out.append(a)
    return out


def heldout_contents(work: Path) -> Dict[str, Any]:
    """Per variant: the validation curve (median relative error per epoch) on the held-out contents."""
    recipe = RECIPES["body"]
    rest, held = split_by_content(PoseSet.from_asset("body-train"), HELD_OUT)
    rest_path, held_path = work / "cv-rest.npz", work / "cv-held.npz"
    if not rest_path.exists():
        rest.save(rest_path)
        held.save(held_path)
    val = _set(work / "cv-val.npz", [str(held_path), "--label-set", str(rest_path), "--label-set", str(held_path),
                                     "--samples", "10000", "--seed", "1"])
    out: Dict[str, Any] = {"held_out": HELD_OUT, "poses": {"train": len(rest), "held_out": len(held)}}
    for variant, flag in (("plain", []), ("mirrored", ["--mirror"])):
        train_set = _set(work / f"cv-train-{variant}.npz", [str(rest_path), "--samples", str(recipe["samples"]), *flag])
        model = _trained(work / f"cv-model-{variant}", [str(train_set), "--val", str(val), *_without_finetuning(recipe["train_args"])])
        history = read_config(model)["metrics"]["history"]
        curve = [{"epoch": h["epoch"], "median_rel": h["val"]["median_rel"], "clean_median": h["val"]["clean_median"]} for h in history]
        out[variant] = {"curve": curve, "last": curve[-1]["median_rel"], "best": min(c["median_rel"] for c in curve)}
    return out


def full_recipe(work: Path, seeds: List[int], samples: int) -> Dict[str, Any]:
    """Per variant and seed: ``field_gradient.measure`` of the body prior on body-val and body-test."""
    recipe = RECIPES["body"]
    val = _set(work / "body-val.npz", ["body-val", "--label-set", "body-train", "--label-set", "body-val",
                                       "--samples", str(recipe["val_samples"]), "--seed", "1"])
    out: Dict[str, Any] = {}
    for variant, flag in (("plain", []), ("mirrored", ["--mirror"])):
        train_set = _set(work / f"body-train-{variant}.npz", ["body-train", "--samples", str(recipe["samples"]), *flag])
        gauss = _set(work / f"body-gauss-{variant}.npz", ["body-train", "--samples", str(recipe["finetune_samples"]),
                                                          "--sampler", "gaussian", *flag])
        for seed in seeds:
            model = _trained(work / f"model-{variant}-s{seed}", [str(train_set), "--val", str(val), "--finetune", str(gauss),
                                                                 *recipe["train_args"], "--seed", str(seed)])
            measured = field_gradient.measure("body", work / "field", samples, 1000, model)
            measured["clean"] = clean_poses(model)
            out[f"{variant} s{seed}"] = measured
    return out


#: A clean held-out pose counts as lifted off the zero set above this predicted distance (rad).
LIFTED = 0.05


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


def memoriser(work: Path, samples: int) -> Dict[str, Any]:
    """The exact distance field of the training poses alone, and of the training poses and their
    mirror images, scored against all the data's field on each held-out set (what exact knowledge
    of each training set gives, ``field_gradient.py``'s memoriser row)."""
    train = PoseSet.from_asset("body-train")
    data = {"plain": train.quaternions, "mirrored": with_mirrored(train).quaternions}
    out: Dict[str, Any] = {}
    for held, others in field_gradient.SETS["body"]["held_out"].items():
        union = field_gradient._set(work / "field", f"{held}-all", held, ["body-train", *others], samples, 1, 1000)
        x, d_all = union.noisy, union.labels("l2")
        toward_all = pose_distance_gradient(x, union.clean[union.nearest.long()])
        for variant, poses in data.items():
            _, index = PoseIndex(poses, metric="l2").query(x, k=1, candidates=1000)
            near = poses[index[:, 0]]
            a = compare_gradients(pose_distance_gradient(x, near), toward_all, d_all)
            row = field_gradient._row(a, pose_distance(x, near), d_all, d_all)
            out.setdefault(variant, {})[held] = {"median_cosine": row["median_cosine"], "median_rel": row["median_rel"]}
    return out


def _summary(full: Dict[str, Any]) -> List[Dict[str, Any]]:
    rows = []
    for name, m in full.items():
        row: Dict[str, Any] = {"model": name}
        for where in ("body-val", "body-test"):
            a, d = m["agreement"][where]["prior vs all data's field"], m["denoising"][where]
            row[where] = {"unit_share": a["unit_share"], "median_cosine": a["median_cosine"], "median_rel": a["median_rel"],
                          "steps": d["steps"], "source_cm": d["source_cm"], "clean_median": m["clean"][where]["median"],
                          "clean_lifted": m["clean"][where]["lifted_share"]}
        rows.append(row)
    return rows


def main(argv=None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--samples", type=int, default=5000, help="noisy poses per held-out set for the field measurements")
    parser.add_argument("--work", type=Path, default=Path("/tmp/nrdf-mirror"))
    parser.add_argument("--out", type=Path, default=RESULTS / "mirror.md")
    args = parser.parse_args(argv)
    (args.work / "field").mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    results: Dict[str, Any] = {"heldout_contents": heldout_contents(args.work)}
    full = full_recipe(args.work, args.seeds, args.samples)
    results["summary"] = _summary(full)
    results["memoriser"] = memoriser(args.work, args.samples)
    results["full_recipe"] = full
    results["minutes"] = (time.perf_counter() - started) / 60
    text = "\n".join(mirror_lines(results))
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out) as tmp:
        tmp.write_text(text + "\n")
    with atomic_path(args.out.with_suffix(".json")) as tmp:
        tmp.write_text(json.dumps(json_safe({"run": _provenance.run_record(), "settings": _provenance.portable(vars(args)), "results": results}),
                                  allow_nan=False, indent=1))
    return results


if __name__ == "__main__":
    main()
