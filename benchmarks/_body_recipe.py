"""Training and scoring variants of the shipped body recipe, shared by the benchmarks that vary it
(``benchmarks/mirror.py``, ``benchmarks/recipe_variants.py``).

Every set and model is built with the ``nrdf`` command line into a work folder and reused from
there: a training set that exists, or a model folder with a ``config.json``, is not rebuilt.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple

import torch

from nrdf_manifolds.cli import main as nrdf
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.files import atomic_path, json_safe
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.checkpoint import read_config

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the other benchmarks
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tools/build_priors.py: the shipped recipe
import field_gradient  # noqa: E402
from heldout_contents import split_by_content  # noqa: E402
from tools.build_priors import RECIPES  # noqa: E402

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
        run(["make-training-set", *args, "--out", str(out), "--samples-only", "--quiet"])  # the sets each benchmark names, nothing beside them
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
        row[where] = {"unit_share": a["unit_share"], "median_cosine": a["median_cosine"], "median_rel": a["median_rel"],
                      "steps": d["steps"], "source_cm": d["source_cm"], "clean_median": measured["clean"][where]["median"],
                      "clean_lifted": measured["clean"][where]["lifted_share"]}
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
    val = training_set(work / "cv-val.npz", [str(held_path), "--label-set", str(rest_path), "--label-set", str(held_path),
                                             "--samples", "10000", "--seed", "1"])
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
    val = training_set(work / "body-val.npz", ["body-val", "--label-set", "body-train", "--label-set", "body-val",
                                               "--samples", str(recipe()["val_samples"]), "--seed", "1"])
    train_set = training_set(work / f"body-train-{name}.npz", ["body-train", "--samples", str(recipe()["samples"]), *flags])
    gauss = training_set(work / f"body-gauss-{name}.npz", ["body-train", "--samples", str(recipe()["finetune_samples"]),
                                                           "--sampler", "gaussian", *flags])
    return train_set, gauss, val


def measure(model: Path, work: Path, samples: int) -> Dict[str, Any]:
    """``field_gradient.measure`` of a body model on body-val and body-test (its sets cached in
    ``work / "field"``), with :func:`clean_poses` under ``"clean"``. Kept in
    ``work / "measured"`` under the model's weights digest and ``samples``, and read back from there."""
    cached = work / "measured" / f"{model.name}-{read_config(model)['weights_sha256'][:16]}-n{samples}.json"
    if cached.is_file():
        return json.loads(cached.read_text())
    (work / "field").mkdir(parents=True, exist_ok=True)
    measured = field_gradient.measure("body", work / "field", samples, 1000, model)
    measured["clean"] = clean_poses(model)
    measured = json.loads(json.dumps(json_safe(measured), allow_nan=False))
    cached.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(cached) as tmp:
        tmp.write_text(json.dumps(measured))
    return measured
