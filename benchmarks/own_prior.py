"""A user's own body prior: the three commands with only paths and sizes, on clips the shipped prior never trained on.

What a new user runs on their own clips (README, docs/training.md)::

    nrdf prepare CLIPS --recenter --out set.npz
    nrdf make-training-set set.npz --samples 100000 --out train.npz
    nrdf train train.npz --out prior

here on two sets of Bandai Namco clips that are not the shipped prior's training set: body-val's 22
clips (about 4,000 poses, one actor set's styles) and three body-train clips (a few hundred poses).
Each is trained with each recipe :func:`nrdf_manifolds.model.recipes.choose_recipe` can
choose (``body``: gradient weight 0.03, a quarter of Alg. 1 samples in the second stage; ``hand``:
0.1, none), spelled out so both are measured whatever the rule picks, and the run records which one
``nrdf train`` takes for that set; two seeds each (``--seeds``). The shipped body prior is measured beside them.

Measured on poses of other recordings (body-test) and on body-train (which neither own set
contains): ``project()`` with the library's defaults from Alg. 1 noise around the poses (500 per
set, seed 3): mean steps and the source joint error (cm, root at the origin) to the pose each
noisy one was drawn around; and the clean poses projected (500, seed 4): median distance moved
(rad, L2 over the joints). Each trained prior's own quality report (``nrdf train``'s) gives its
warnings. The issue's targets: the own prior's source joint error within 5% of the shipped prior's
at <= 6 mean steps on body-test.

    python -m benchmarks.own_prior [--work /tmp/nrdf-own-prior] [--samples 100000] [--out benchmarks/results/own_prior.json]

About 45 minutes of one core (eight trainings of about 3 minutes, their sets, the measurements).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Callable, Dict, List

import torch

from benchmarks import _provenance
from benchmarks.common import labelled_set, run
from benchmarks.field_measure import denoising
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.math import pose_distance
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.checkpoint import read_config
from nrdf_manifolds.model.recipes import RECIPES, choose_recipe
from nrdf_manifolds.optim.projection import project
from nrdf_manifolds.tasks.quality import QUALITY_FILE
from tools.build_priors import spelled_out

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
RESULTS = ROOT / "benchmarks" / "results"
#: Where each measurement's poses come from: a shipped set that neither own set trains on.
MEASURED_ON = ("body-test", "body-train")
#: Poses per measurement, and the seeds of the noisy and the clean draws.
POSES, NOISY_SEED, CLEAN_SEED = 500, 3, 4


def _clips(split: str, per_content: bool = False, limit: int = 0) -> List[Path]:
    """Bandai Namco set 1's clips of ``split`` (its ``splits.tsv``), or the first clip of each of the
    first ``limit`` contents."""
    folder = DATA / "bandai-1"
    rows = [line.split("\t") for line in (folder / "splits.tsv").read_text().splitlines()[1:] if line.strip()]
    files, contents = [], []
    for row in rows:
        if row[4] != split or (per_content and row[1] in contents):
            continue
        contents.append(row[1])
        files.append(folder / row[0])
        if limit and len(files) == limit:
            break
    return files


#: name: (what it is, its clips).
OWN_SETS: Dict[str, tuple] = {
    "body-val clips": ("body-val's 22 clips (set 1, 10 contents in 2 styles)", lambda: _clips("val")),
    "3 body-train clips": ("the first clip of three contents of body-train", lambda: _clips("train", per_content=True, limit=3)),
}


def _own_prior(work: Path, name: str, recipe: str, samples: int, seed: int) -> Dict[str, Any]:
    """The three commands for set ``name`` with ``recipe`` spelled out (``nrdf train --seed``
    ``seed``); the folder, the set's size and the recipe ``nrdf train`` chooses for it."""
    slug = name.replace(" ", "-")
    poses = work / f"{slug}.npz"
    if not poses.exists():
        run(["prepare", *map(str, OWN_SETS[name][1]()), "--recenter", "--out", str(poses), "--quiet"])
    train_set = work / f"{slug}-train.npz"
    if not train_set.exists():
        run(["make-training-set", str(poses), "--samples", str(samples), "--out", str(train_set), "--quiet"])
    folder = work / (f"{slug}-{recipe}" if seed == 0 else f"{slug}-{recipe}-s{seed}")
    if not (folder / "config.json").exists():
        run(["train", str(train_set), "--out", str(folder), *spelled_out(recipe), "--seed", str(seed), "--quiet"])
    data, quality = PoseSet.load(poses), json.loads((folder / QUALITY_FILE).read_text())
    return {
        "folder": folder,
        "poses": quality["data_poses"],  # the training poses: the set less make-training-set's held-out clip frames
        "held_out_poses": quality["held_out_poses"],
        "clips": len(OWN_SETS[name][1]()),
        "chooses": choose_recipe(quality["data_poses"], data.num_joints, data.skeleton.kind).name,
        "train_minutes": sum(h["seconds"] for h in read_config(folder)["metrics"]["history"]) / 60,
        "warnings": quality["warnings"],
    }


def _measure(model: NRDF, work: Path) -> Dict[str, Any]:
    out = {}
    for where in MEASURED_ON:
        noisy = labelled_set(work / "measure", f"{where}-noisy", where, [where], POSES, NOISY_SEED, 1000)
        clean_all = PoseSet.from_asset(where)
        clean = clean_all.local_quaternions()[torch.randperm(len(clean_all), generator=torch.Generator().manual_seed(CLEAN_SEED))[:POSES]]
        moved = pose_distance(clean, project(model, clean).poses.to(clean.dtype), "l2")
        out[where] = {**denoising(model, noisy, clean_all.skeleton, POSES), "clean_moved_median": float(moved.median())}
    return out


def main(argv=None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=100_000, help="make-training-set --samples of each own set")
    parser.add_argument("--sets", nargs="+", choices=tuple(OWN_SETS), default=list(OWN_SETS))
    parser.add_argument("--recipes", nargs="+", choices=tuple(RECIPES), default=list(RECIPES))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="nrdf train --seed of each own prior")
    parser.add_argument("--work", type=Path, default=Path("/tmp/nrdf-own-prior"))
    parser.add_argument("--out", type=Path, default=RESULTS / "own_prior.json", help="the JSON")
    args = parser.parse_args(argv)
    (args.work / "measure").mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    rows = [
        {
            "set": "shipped body prior",
            "recipe": "body",
            "poses": len(PoseSet.from_asset("body-train")),
            **_measure(NRDF.from_pretrained("body"), args.work),
        }
    ]
    for name in args.sets:
        for recipe in args.recipes:
            for seed in args.seeds:
                own = _own_prior(args.work, name, recipe, args.samples, seed)
                folder = own.pop("folder")
                row = {"set": name, "about": OWN_SETS[name][0], "recipe": recipe, "seed": seed, **own}
                rows.append({**row, **_measure(NRDF.load(folder), args.work)})
            print(json.dumps(rows[-1]), flush=True)
    results = {"rows": rows, "minutes": (time.perf_counter() - started) / 60}
    print("\n".join(own_prior_lines(results)))
    _provenance.write(args.out, vars(args), results)
    return results


# ---------------------------------------------------------------------------------------------
# Its tables (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def own_prior_lines(results: Dict[str, Any]) -> List[str]:
    """The table of ``benchmarks/own_prior.py``: per set and recipe, project() on body-test and body-train."""
    shipped = results["rows"][0]
    lines = [
        "| training poses | recipe | body-test: steps / source cm (vs shipped) | body-test: clean moved (rad) "
        "| body-train: steps / source cm | body-train: clean moved (rad) | quality warnings | training (min) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results["rows"]:
        test, train = r["body-test"], r["body-train"]
        ratio = test["source_cm"] / shipped["body-test"]["source_cm"] - 1
        own = "chooses" in r
        recipe = f"{r['recipe']}{' (the default)' if own and r['chooses'] == r['recipe'] else ''}"
        seed = f", seed {r['seed']}" if own else ""
        name = f"{r['set']} ({r['poses']:,} poses{seed})"
        minutes = f"{r['train_minutes']:.1f}" if own else "-"
        lines.append(
            f"| {name} | {recipe} | {test['steps']:.2f} / {test['source_cm']:.2f}{f' ({ratio:+.1%})' if own else ''} "
            f"| {test['clean_moved_median']:.3f} | {train['steps']:.2f} / {train['source_cm']:.2f}{'' if own else ' (trained on)'} "
            f"| {train['clean_moved_median']:.3f} | {len(r['warnings']) if own else '-'} | {minutes} |"
        )
    groups: Dict[tuple, List[Dict[str, Any]]] = {}
    for r in results["rows"][1:]:
        groups.setdefault((r["set"], r["poses"], r["recipe"], r["chooses"] == r["recipe"]), []).append(r["body-test"])
    lines += [
        "",
        "Mean over the seeds, on body-test: the source joint error against the shipped prior's (the target: within 5%) and `project()` steps (the target: at most 6).",
        "",
        "| training poses | recipe | seeds | source cm (vs shipped) | steps |",
        "|---|---|---|---|---|",
    ]
    for (name, poses, recipe, default), ms in groups.items():
        cm, steps = sum(m["source_cm"] for m in ms) / len(ms), sum(m["steps"] for m in ms) / len(ms)
        lines.append(
            f"| {name} ({poses:,} poses) | {recipe}{' (the default)' if default else ''} | {len(ms)} "
            f"| {cm:.2f} ({cm / shipped['body-test']['source_cm'] - 1:+.1%}) | {steps:.2f} |"
        )
    return lines


def own_prior_table(results: Path) -> str:
    """A user's own body prior (``own_prior.json``)."""
    return "\n".join(own_prior_lines(json.loads((results / "own_prior.json").read_text())["results"]))


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"own-prior": own_prior_table}


if __name__ == "__main__":
    main()
