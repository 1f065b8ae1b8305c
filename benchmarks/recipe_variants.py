"""Variants of the shipped body recipe: distances on unseen motion against the zero set and ``project()``'s steps.

The shipped body recipe (``tools/build_priors.py``'s ``RECIPES["body"]``) was chosen on body-val.
This benchmark trains it with one setting changed per variant (:data:`VARIANTS`: the gradient
term's weight, ``--gradient-weight``, from 0 to the shipped 0.03, and half the epochs), under two
protocols (``benchmarks/mirror.py``'s, in ``benchmarks/_body_recipe.py``):

* **held-out contents**, seeds ``--seeds``: punch, respond and slash taken out of body-train, the
  prior trained on the rest (no second stage) and validated every epoch on Alg. 1 noise around
  them, labelled against all of body-train: how well the distances carry over to motions the
  prior never saw, measured on the training data alone (nothing from body-val or body-test);
* **the full recipe**, seeds ``--full-seeds``, on body-val and body-test: ``field_gradient.py``'s
  measurements (gradient agreement with the all-data field, median relative error, ``project()``
  mean steps and source joint error) and the clean held-out poses' predictions.

Everything is cached in ``--work``: a set that exists, or a model folder with a ``config.json``,
is not rebuilt.

    python -m benchmarks.recipe_variants [--variants NAME ...] [--seeds 0 1 2] [--full-seeds 0 1]
        [--work /tmp/nrdf-recipe-variants] [--out benchmark-results/recipe_variants.json]

About 100 minutes of one core with the defaults (fifteen held-out-contents trainings of about 2.5
minutes, ten full recipes of about 6 minutes, and their measurements, kept in ``--work`` too).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path
from typing import Any, Callable, Dict, List

from benchmarks import _provenance
from benchmarks.common import (
    BODY_MODELS_CAPTION,
    HELD_OUT,
    body_models_lines,
    full_recipe_sets,
    heldout_contents_sets,
    option_value,
    recipe,
    summary_row,
    trained,
    training_set,
    validation_curve,
    with_option,
    without_options,
)
from benchmarks.field_measure import measure_body_model

RESULTS = Path("benchmark-results")
#: name: (what changes, the ``nrdf train`` options set on top of the shipped body recipe).
VARIANTS: Dict[str, tuple] = {
    "shipped": ("the shipped recipe", []),
    "weight-0.01": ("gradient weight 0.01", ["--gradient-weight", "0.01"]),
    "weight-0.003": ("gradient weight 0.003", ["--gradient-weight", "0.003"]),
    "weight-0": ("no gradient term (the sharp output alone)", ["--gradient-weight", "0"]),
    "epochs-6": ("6 epochs of the main stage, not 12", ["--epochs", "6"]),
}


def _variant(args: List[str], name: str, seed: int) -> List[str]:
    options = VARIANTS[name][1]
    for option, value in zip(options[::2], options[1::2]):
        args = with_option(args, option, value)
    return with_option(args, "--seed", str(seed))


def heldout_contents(work: Path, variants: List[str], seeds: List[int]) -> Dict[str, Any]:
    """Per variant: the held-out contents' validation curve of each seed, and the mean over seeds of
    the last and the best epoch's median relative error."""
    rest_path, val, poses = heldout_contents_sets(work)
    train_set = training_set(work / "cv-train.npz", [str(rest_path), "--samples", str(recipe()["samples"])])
    base = [str(train_set), "--val", str(val), *without_options(recipe()["train_args"])]
    out: Dict[str, Any] = {"held_out": HELD_OUT, "poses": poses, "variants": {}}
    for name in variants:
        runs = {str(s): validation_curve(trained(work / f"cv-model-{name}-s{s}", _variant(base, name, s))) for s in seeds}
        out["variants"][name] = {
            "seeds": runs,
            "last_mean": statistics.fmean(r["last"] for r in runs.values()),
            "best_mean": statistics.fmean(r["best"] for r in runs.values()),
        }
    return out


def full_recipe(work: Path, variants: List[str], seeds: List[int], samples: int) -> Dict[str, Any]:
    """Per variant and seed: :func:`_body_recipe.measure` of the full body recipe."""
    train_set, gauss, val = full_recipe_sets(work, "plain")
    base = [str(train_set), "--val", str(val), "--finetune", str(gauss), *recipe()["train_args"]]
    return {
        f"{name} s{s}": measure_body_model(trained(work / f"model-{name}-s{s}", _variant(base, name, s)), work, samples)
        for name in variants
        for s in seeds
    }


def main(argv=None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="seeds of the held-out-contents protocol")
    parser.add_argument("--full-seeds", type=int, nargs="+", default=[0, 1], help="seeds of the full recipe")
    parser.add_argument("--samples", type=int, default=5000, help="noisy poses per held-out set for the field measurements")
    parser.add_argument("--work", type=Path, default=Path("/tmp/nrdf-recipe-variants"))
    parser.add_argument("--out", type=Path, default=RESULTS / "recipe_variants.json", help="the JSON")
    args = parser.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    shipped = {option: option_value(recipe()["train_args"], option) for option in ("--gradient-weight", "--epochs")}
    described = {name: VARIANTS[name][0] for name in args.variants}
    if "shipped" in described:
        described["shipped"] += ": " + ", ".join(f"{o} {v}" for o, v in shipped.items())
    results: Dict[str, Any] = {
        "variants": described,
        "shipped": shipped,
        "heldout_contents": heldout_contents(args.work, args.variants, args.seeds),
    }
    full = full_recipe(args.work, args.variants, args.full_seeds, args.samples)
    results["summary"] = [summary_row(name, m) for name, m in full.items()]
    results["full_recipe"] = full
    text = "\n".join(recipe_variants_lines(results))
    print(text)
    _provenance.write(args.out, vars(args), results)
    return results


# ---------------------------------------------------------------------------------------------
# Its tables (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def recipe_variants_lines(results: Dict[str, Any]) -> List[str]:
    """The tables of ``benchmarks/recipe_variants.py`` from its ``results`` (held-out contents per variant; the full recipe)."""
    h = results["heldout_contents"]
    variants = h["variants"]
    seeds = list(next(iter(variants.values()))["seeds"])
    return [
        f"Held-out contents ({', '.join(h['held_out'])}: {h['poses']['held_out']:,} poses out of body-train, trained on the other "
        f"{h['poses']['train']:,}, no second stage): median relative error on noise around them, labelled against all of body-train, "
        f"at the last epoch per seed, and the mean over seeds of the last and the best epoch's.",
        "",
        "| variant | change | " + " | ".join(f"last epoch, seed {s}" for s in seeds) + " | mean, last epoch | mean, best epoch |",
        "|---|---|" + "---|" * (len(seeds) + 2),
        *(
            f"| {name} | {results['variants'][name]} | "
            + " | ".join(f"{v['seeds'][s]['last']:.3f}" for s in seeds)
            + f" | {v['last_mean']:.3f} | {v['best_mean']:.3f} |"
            for name, v in variants.items()
        ),
        "",
        "The full body recipe of each variant: " + BODY_MODELS_CAPTION,
        "",
        *body_models_lines(results["summary"]),
    ]


def recipe_variants_table(results: Path) -> str:
    """Variants of the body recipe (``recipe_variants.json``)."""
    return "\n".join(recipe_variants_lines(json.loads((results / "recipe_variants.json").read_text())["results"]))


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"recipe-variants": recipe_variants_table}


if __name__ == "__main__":
    main()
