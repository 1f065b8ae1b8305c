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

    python -m benchmarks.mirror [--seeds 0 1 2] [--work /tmp/nrdf-mirror] [--out benchmark-results/mirror.json]

About 70 minutes of one core with the defaults (eight trainings).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Callable, Dict, List

from benchmarks import _provenance
from benchmarks.common import (
    BODY_MODELS_CAPTION,
    HELD_OUT,
    SETS,
    agreement_row,
    body_models_lines,
    full_recipe_sets,
    heldout_contents_sets,
    labelled_set,
    recipe,
    summary_row,
    trained,
    training_set,
    validation_curve,
    without_options,
)
from benchmarks.field_measure import measure_body_model
from nrdf_manifolds.data.mirror import with_mirrored
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.labels.knn import PoseIndex
from nrdf_manifolds.math import pose_distance, pose_distance_gradient
from nrdf_manifolds.model.diagnostics import compare_gradients

RESULTS = Path("benchmark-results")


def heldout_contents(work: Path) -> Dict[str, Any]:
    """Per variant: the validation curve (median relative error per epoch) on the held-out contents."""
    rest_path, val, poses = heldout_contents_sets(work)
    out: Dict[str, Any] = {"held_out": HELD_OUT, "poses": poses}
    for variant, flag in (("plain", []), ("mirrored", ["--mirror"])):
        train_set = training_set(work / f"cv-train-{variant}.npz", [str(rest_path), "--samples", str(recipe()["samples"]), *flag])
        out[variant] = validation_curve(
            trained(work / f"cv-model-{variant}", [str(train_set), "--val", str(val), *without_options(recipe()["train_args"])])
        )
    return out


def full_recipe(work: Path, seeds: List[int], samples: int) -> Dict[str, Any]:
    """Per variant and seed: ``field_gradient.measure`` of the body prior on body-val and body-test."""
    out: Dict[str, Any] = {}
    for variant, flag in (("plain", []), ("mirrored", ["--mirror"])):
        train_set, gauss, val = full_recipe_sets(work, variant, flag)
        for seed in seeds:
            model = trained(
                work / f"model-{variant}-s{seed}",
                [str(train_set), "--val", str(val), "--finetune", str(gauss), *recipe()["train_args"], "--seed", str(seed)],
            )
            out[f"{variant} s{seed}"] = measure_body_model(model, work, samples)
    return out


def memoriser(work: Path, samples: int) -> Dict[str, Any]:
    """The exact distance field of the training poses alone, and of the training poses and their
    mirror images, scored against all the data's field on each held-out set (what exact knowledge
    of each training set gives, ``field_gradient.py``'s memoriser row)."""
    train = PoseSet.from_asset("body-train")
    data = {"plain": train.quaternions, "mirrored": with_mirrored(train).quaternions}
    out: Dict[str, Any] = {}
    for held, others in SETS["body"]["held_out"].items():
        union = labelled_set(work / "field", f"{held}-all", held, ["body-train", *others], samples, 1, 1000)
        x, d_all = union.noisy, union.labels("l2")
        toward_all = pose_distance_gradient(x, union.clean[union.nearest.long()])
        for variant, poses in data.items():
            _, index = PoseIndex(poses, norm="l2").query(x, k=1, candidates=1000)
            near = poses[index[:, 0]]
            a = compare_gradients(pose_distance_gradient(x, near), toward_all, d_all)
            row = agreement_row(a, pose_distance(x, near), d_all, d_all)
            out.setdefault(variant, {})[held] = {"median_cosine": row["median_cosine"], "median_rel": row["median_rel"]}
    return out


def main(argv=None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--samples", type=int, default=5000, help="noisy poses per held-out set for the field measurements")
    parser.add_argument("--work", type=Path, default=Path("/tmp/nrdf-mirror"))
    parser.add_argument("--out", type=Path, default=RESULTS / "mirror.json", help="the JSON")
    args = parser.parse_args(argv)
    (args.work / "field").mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    results: Dict[str, Any] = {"heldout_contents": heldout_contents(args.work)}
    full = full_recipe(args.work, args.seeds, args.samples)
    results["summary"] = [summary_row(name, m) for name, m in full.items()]
    results["memoriser"] = memoriser(args.work, args.samples)
    results["full_recipe"] = full
    results["minutes"] = (time.perf_counter() - started) / 60
    text = "\n".join(mirror_lines(results))
    print(text)
    _provenance.write(args.out, vars(args), results)
    return results


# ---------------------------------------------------------------------------------------------
# Its tables (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def mirror_lines(results: Dict[str, Any]) -> List[str]:
    """The tables of ``benchmarks/mirror.py`` from its ``results`` (held-out contents; the full recipe per seed)."""
    h = results["heldout_contents"]
    lines = [
        f"Held-out contents ({', '.join(h['held_out'])}: {h['poses']['held_out']:,} poses out of body-train, trained on the other "
        f"{h['poses']['train']:,}, no second stage): median relative error on noise around them, labelled against all of body-train.",
        "",
        "| training poses | last epoch | best epoch |",
        "|---|---|---|",
        *(f"| {v} | {h[v]['last']:.3f} | {h[v]['best']:.3f} |" for v in ("plain", "mirrored")),
        "",
        "The full body recipe (unmirrored: the shipped recipe), per seed: " + BODY_MODELS_CAPTION,
        "",
        *body_models_lines(results["summary"]),
    ]
    m = results.get("memoriser")
    if m:
        lines += [
            "",
            "The exact distance field of each set of training poses (a memoriser) against all the data's, on the same noise: "
            "median cosine (true distance >= 0.1 rad) / median relative error.",
            "",
            "| training poses | body-val | body-test |",
            "|---|---|---|",
            *(
                f"| {v} | "
                + " | ".join(f"{m[v][w]['median_cosine']:.2f} / {m[v][w]['median_rel']:.3f}" for w in ("body-val", "body-test"))
                + " |"
                for v in ("plain", "mirrored")
            ),
        ]
    return lines


def mirror_table(results: Path) -> str:
    """Mirroring the body training poses (``mirror.json``)."""
    return "\n".join(mirror_lines(json.loads((results / "mirror.json").read_text())["results"]))


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"mirror": mirror_table}


if __name__ == "__main__":
    main()
