"""A user's own body prior: the three commands with only paths and sizes, on clips the shipped prior never trained on.

What a new user runs on their own clips (README, docs/training.md)::

    nrdf prepare CLIPS --recenter --out set.npz
    nrdf make-training-set set.npz --samples 100000 --out train.npz
    nrdf train train.npz --out prior

here on two sets of Bandai Namco clips that are not the shipped prior's training set: body-val's 22
clips (about 4,000 poses, one actor set's styles) and three body-train clips (a few hundred poses).
Each is trained three ways (:data:`VARIANTS`): with ``nrdf train``'s defaults (the recipe
:func:`nrdf_manifolds.model.recipes.choose_recipe` takes for the set, its main stage sized to the
data), and with each of the two recipes it can choose spelled out at their fixed settings
(``body``: gradient weight 0.03, a quarter of Alg. 1 samples in the second stage, 12 epochs;
``hand``: 0.1, none, 12 epochs); two seeds each (``--seeds``). The shipped body prior is
measured beside them.

Measured on poses of other recordings (body-test) and on body-train (which neither own set
contains): ``project()`` with the library's defaults from Alg. 1 noise around the poses (500 per
set, seed 3): mean steps and the source joint error (cm, root at the origin) to the pose each
noisy one was drawn around; and the clean poses projected (500, seed 4): median distance moved
(rad, L2 over the joints). Each trained prior's own quality report (``nrdf train``'s) gives its
warnings. The targets: the own prior's source joint error within 5% of the shipped prior's at <= 6 mean
steps on body-test.

    python -m benchmarks.own_prior [--work /tmp/nrdf-own-prior] [--samples 100000] [--out benchmarks/results/own_prior.json]

About an hour of one core (twelve trainings of 1-3 minutes, their sets, the measurements).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Callable, Dict, List

import torch

from benchmarks import _provenance
from benchmarks.common import content, labelled_set, run, split_files
from benchmarks.field_measure import denoising
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.math import pose_distance
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.checkpoint import read_config
from nrdf_manifolds.model.recipes import choose_recipe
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


def _first_of_each_content(files: List[Path], contents: int) -> List[Path]:
    """The first clip of each of the first ``contents`` motion contents in ``files``."""
    seen: Dict[str, Path] = {}
    for f in files:
        seen.setdefault(content(f.name), f)
    return list(seen.values())[:contents]


#: The ``nrdf train`` options of each row: none (what a user gets, ``default``), or a recipe spelled
#: out with its fixed settings (``body``: the shipped body prior's, 12 epochs whatever the data;
#: ``hand``: the shipped hand prior's), so each is measured whatever the defaults choose.
VARIANTS: Dict[str, Callable[[], List[str]]] = {
    "default": lambda: [],
    "body": lambda: spelled_out("body"),
    "hand": lambda: spelled_out("hand"),
}

#: name: (what it is, its clips).
OWN_SETS: Dict[str, tuple] = {
    "body-val clips": ("body-val's 22 clips (set 1, 10 contents in 2 styles)", lambda: split_files(DATA / "bandai-1", "val")),
    "3 body-train clips": (
        "the first clip of three contents of body-train",
        lambda: _first_of_each_content(split_files(DATA / "bandai-1", "train"), 3),
    ),
}


def _own_prior(work: Path, name: str, variant: str, samples: int, seed: int) -> Dict[str, Any]:
    """The three commands for set ``name``, ``nrdf train`` with the options of ``variant``
    (:data:`VARIANTS`) and ``--seed seed``; the folder, the set's size, the recipe ``nrdf train``
    chooses for it and the settings it trained with."""
    slug = name.replace(" ", "-")
    poses = work / f"{slug}.npz"
    if not poses.exists():
        run(["prepare", *map(str, OWN_SETS[name][1]()), "--recenter", "--out", str(poses), "--quiet"])
    train_set = work / f"{slug}-train.npz"
    if not train_set.exists():
        run(["make-training-set", str(poses), "--samples", str(samples), "--out", str(train_set), "--quiet"])
    folder = work / (f"{slug}-{variant}" if seed == 0 else f"{slug}-{variant}-s{seed}")
    if not (folder / "config.json").exists():
        run(["train", str(train_set), "--out", str(folder), *VARIANTS[variant](), "--seed", str(seed), "--quiet"])
    data, quality = PoseSet.load(poses), json.loads((folder / QUALITY_FILE).read_text())
    chosen = choose_recipe(quality["data_poses"], data.num_joints, data.skeleton.kind, samples)
    config = read_config(folder)
    trained = config["provenance"]["training"]["settings"]
    return {
        "folder": folder,
        "poses": quality["data_poses"],  # the training poses: the set less make-training-set's held-out clip frames
        "held_out_poses": quality["held_out_poses"],
        "clips": len(OWN_SETS[name][1]()),
        "chooses": chosen.name,
        "chosen": chosen.overrides,
        "settings": {k: trained[k] for k in ("epochs", "finetune_epochs", "gradient_weight", "finetune_mix")},
        "train_minutes": sum(h["seconds"] for h in config["metrics"]["history"]) / 60,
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
    parser.add_argument("--variants", nargs="+", choices=tuple(VARIANTS), default=list(VARIANTS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="nrdf train --seed of each own prior")
    parser.add_argument("--work", type=Path, default=Path("/tmp/nrdf-own-prior"))
    parser.add_argument("--out", type=Path, default=RESULTS / "own_prior.json", help="the JSON")
    args = parser.parse_args(argv)
    (args.work / "measure").mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    rows = [
        {
            "set": "shipped body prior",
            "recipe": "body, 12 epochs",
            "poses": len(PoseSet.from_asset("body-train")),
            **_measure(NRDF.from_pretrained("body"), args.work),
        }
    ]
    for name in args.sets:
        for variant in args.variants:
            for seed in args.seeds:
                own = _own_prior(args.work, name, variant, args.samples, seed)
                folder = own.pop("folder")
                row = {"set": name, "about": OWN_SETS[name][0], "recipe": variant, "seed": seed, **own}
                rows.append({**row, **_measure(NRDF.load(folder), args.work)})
                print(json.dumps(rows[-1]), flush=True)
    results = {"rows": rows, "minutes": (time.perf_counter() - started) / 60}
    print("\n".join(own_prior_lines(results)))
    _provenance.write(args.out, vars(args), results)
    return results


# ---------------------------------------------------------------------------------------------
# Its tables (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def _label(r: Dict[str, Any]) -> str:
    if "settings" not in r:
        return r["recipe"]
    epochs = r["settings"]["epochs"]
    if r["recipe"] == "default":
        return f"the default: {r['chooses']}, {epochs} epochs"
    return f"{r['recipe']}, spelled out ({epochs} epochs)"


def own_prior_lines(results: Dict[str, Any]) -> List[str]:
    """The tables of ``benchmarks/own_prior.py``: per set, variant and seed, project() on body-test and
    body-train; then per set and variant the mean over seeds against the targets."""
    shipped = results["rows"][0]
    lines = [
        "| training poses | nrdf train | body-test: steps / source cm (vs shipped) | body-test: clean moved (rad) "
        "| body-train: steps / source cm | body-train: clean moved (rad) | quality warnings | training (min) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results["rows"]:
        test, train = r["body-test"], r["body-train"]
        ratio = test["source_cm"] / shipped["body-test"]["source_cm"] - 1
        own = "settings" in r
        seed = f", seed {r['seed']}" if own else ""
        name = f"{r['set']} ({r['poses']:,} poses{seed})"
        minutes = f"{r['train_minutes']:.1f}" if own else "-"
        lines.append(
            f"| {name} | {_label(r)} | {test['steps']:.2f} / {test['source_cm']:.2f}{f' ({ratio:+.1%})' if own else ''} "
            f"| {test['clean_moved_median']:.3f} | {train['steps']:.2f} / {train['source_cm']:.2f}{'' if own else ' (trained on)'} "
            f"| {train['clean_moved_median']:.3f} | {len(r['warnings']) if own else '-'} | {minutes} |"
        )
    groups: Dict[tuple, List[Dict[str, Any]]] = {}
    for r in results["rows"][1:]:
        groups.setdefault((r["set"], r["poses"], _label(r)), []).append(r["body-test"])
    lines += [
        "",
        "Mean over the seeds, on body-test: the source joint error against the shipped prior's (the target: within 5%) "
        "and `project()` steps (the target: at most 6).",
        "",
        "| training poses | nrdf train | seeds | source cm (vs shipped) | steps |",
        "|---|---|---|---|---|",
    ]
    for (name, poses, label), ms in groups.items():
        cm, steps = sum(m["source_cm"] for m in ms) / len(ms), sum(m["steps"] for m in ms) / len(ms)
        lines.append(
            f"| {name} ({poses:,} poses) | {label} | {len(ms)} | {cm:.2f} ({cm / shipped['body-test']['source_cm'] - 1:+.1%}) | {steps:.2f} |"
        )
    return lines


def own_prior_table(results: Path) -> str:
    """A user's own body prior (``own_prior.json``)."""
    return "\n".join(own_prior_lines(json.loads((results / "own_prior.json").read_text())["results"]))


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"own-prior": own_prior_table}


if __name__ == "__main__":
    main()
