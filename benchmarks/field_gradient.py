"""Where a shipped prior's gradient departs from the distance field's: held-out poses or the fit.

The gradient targets of ``benchmarks/train.py`` compare a field trained on the training poses
with the exact distance field of *all* the data (train and held-out poses together), on noise
around held-out poses. Near such a pose the exact gradient points at it, a pose the network never
saw. This script separates the two reasons a field can miss there, on the same noisy poses:

* **the fit**: the prior against the exact field of the poses it was trained on, in distribution
  (fresh Alg. 1 noise around the training poses) and on the held-out noise (labels against the
  training poses alone);
* **generalisation**: the exact distance field of the training poses alone (a perfect memoriser:
  unit-norm gradient everywhere, towards the nearest *training* pose) scored against all the
  data's, as the prior is. No field that knows only the training poses has the held-out ones'
  directions for free: this row is what exact knowledge of the training set gives;
* **how rough the exact field is**: in distribution, its gradient 0.1 rad away (nearest pose
  searched again there) against its gradient at the pose (near 1: the field turns slowly at that
  scale, so a smooth network can follow it, and a miss is the fit's).

Rows per prior and set: share of samples at true distance >= 0.1 rad with |grad f| in
[0.8, 1.25] and median cosine to the reference field's gradient (``nrdf_manifolds.model.diagnostics``),
the median cosine per distance bin, and the median relative error of the values; and what a user
sees of it: ``project(prior, noisy)`` with the library's defaults on the held-out noise (steps, and
the joint error to the held-out pose the noise was added to).

    python -m benchmarks.field_gradient [--prior body hand] [--model NAME=CHECKPOINT ...] [--levers] [--samples 5000] [--work /tmp/nrdf-field-gradient] [--out benchmarks/results/field_gradient.json]

``--levers`` also measures the trade-off table's body models (:data:`LEVERS`), each made once and
kept: the recipe before the gradient term is the body prior this repository shipped at commit
``e47fb70`` (read from git; its config gains the digest later versions check); the others are
models of ``benchmarks/train.py``'s recipes, trained by it where ``--train-work`` (that script's
``--work``) has none (3x the samples and 3x the epochs in folders of their own under ``--work``).
About 40 minutes of one core for the two trainings that are not in ``--train-work``, 10 for the
measurements.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Sequence

from benchmarks import _provenance
from benchmarks.common import BINS, SETS
from benchmarks.field_measure import measure
from nrdf_manifolds import PoseSet
from nrdf_manifolds.files import atomic_path
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.checkpoint import read_config

RESULTS = Path("benchmark-results")
ROOT = Path(__file__).resolve().parent.parent


#: The trade-off table's body models: name -> ``benchmarks.train`` row and its extra arguments (the
#: row's folder under ``--train-work`` when there are none, else under ``--work``), or the commit
#: whose shipped body prior it is.
LEVERS: Dict[str, Dict[str, Any]] = {
    "before-gradient-term": {"commit": "e47fb70"},
    "3x-samples": {"row": "sharp-gradient-0.03", "args": ["--samples", "300000"]},
    "3x-epochs": {"row": "sharp-gradient-0.03", "args": ["--epochs", "36"]},
    "gradient-0.3-every-sample": {"row": "sharp-gradient-0.3-all"},
    "4x-parameters": {"row": "sharp-gradient-0.03-wide"},
    "noisy-feature-stats": {"row": "sharp-gradient-0.03-noisy-stats"},
}


def save_older_checkpoint(folder: Path, weights: bytes, config: Dict[str, Any]) -> Path:
    """An NRDF checkpoint this repository wrote before checkpoints carried ``config_sha256``
    (``weights``: its ``model.safetensors``, ``config``: its ``config.json``), saved in ``folder``
    with the digest today's reader checks; the config last, so a half-written folder is redone."""
    from nrdf_manifolds.model.checkpoint import config_digest

    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / "model.safetensors") as tmp:
        tmp.write_bytes(weights)
    with atomic_path(folder / "config.json") as tmp:
        tmp.write_text(json.dumps({**config, "config_sha256": config_digest(config)}, indent=1))
    return folder


def _shipped_body_prior(commit: str, folder: Path) -> Path:
    """The body prior shipped at ``commit``, read from git into ``folder``."""

    def show(name: str) -> bytes:
        done = subprocess.run(["git", "show", f"{commit}:nrdf_manifolds/assets/priors/body/{name}"], cwd=ROOT, capture_output=True)
        if done.returncode:
            raise SystemExit(f"--levers reads the body prior of commit {commit} from git, which this clone lacks (git fetch --unshallow)")
        return done.stdout

    return save_older_checkpoint(folder, show("model.safetensors"), json.loads(show("config.json")))


def lever_models(work: Path, train_work: Path) -> Dict[str, Path]:
    """The checkpoint folder of each of :data:`LEVERS`, made where missing."""
    from benchmarks import train as train_benchmark

    out: Dict[str, Path] = {}
    for name, lever in LEVERS.items():
        if "commit" in lever:
            folder = work / "models" / name
            out[name] = folder if (folder / "config.json").is_file() else _shipped_body_prior(lever["commit"], folder)
            continue
        extra = list(lever.get("args", []))
        base = work / ("train-" + "-".join(a.strip("-") for a in extra)) if extra else train_work
        folder = base / "models" / lever["row"]
        if not (folder / "config.json").is_file():
            print(f"training {name}: python -m benchmarks.train --only {lever['row']} {' '.join(extra)} --work {base}", flush=True)
            train_benchmark.main(["--only", lever["row"], *extra, "--work", str(base), "--out", str(base / "train.json")])
        out[name] = folder
    return out


def _prior_of(path: Path, priors: Sequence[str]) -> str:
    """The one of ``priors`` whose pose sets have the checkpoint's joints."""
    joints = tuple(NRDF.load(path).joint_names)
    for prior in priors:
        if tuple(PoseSet.from_asset(SETS[prior]["train"]).joint_names) == joints:
            return prior
    raise SystemExit(f"{path}: its joints ({len(joints)}: {', '.join(joints[:3])}...) are none of {', '.join(priors)}'s")


def table(results: Dict[str, Any]) -> List[str]:
    head = (
        "| prior | noisy poses around | field | reference field | |grad f| in [0.8, 1.25] | median cosine | "
        + " | ".join(f"cos {lo:g}-{hi:g}" for lo, hi in zip(BINS[:-1], BINS[1:]))
        + " | median rel. error |"
    )
    lines = [head, "|" + "---|" * (7 + len(BINS) - 1)]
    for prior, measured in results.items():
        for where, rows in measured["agreement"].items():
            for name, r in rows.items():
                field, ref = name.split(" vs ")
                by = {(b["lo"], b["hi"]): b["median_cosine"] for b in r["bins"]}
                cells = " | ".join(f"{by[(lo, hi)]:.2f}" if (lo, hi) in by else "-" for lo, hi in zip(BINS[:-1], BINS[1:]))
                lines.append(
                    f"| {prior} | {where} | {field} | {ref} | {r['unit_share']:.0%} | {r['median_cosine']:.2f} | {cells} | {r['median_rel']:.3f} |"
                )
    return lines


def denoising_table(results: Dict[str, Any]) -> List[str]:
    lines = [
        "| prior | held-out set | project() steps | stopped | source joint error (cm) | noisy input's (cm) |",
        "|---|---|---|---|---|---|",
    ]
    for prior, measured in results.items():
        for where, r in measured["denoising"].items():
            lines.append(
                f"| {prior} | {where} | {r['steps']:.2f} | {r['stopped']:.0%} | {r['source_cm']:.2f} | {r['noisy_source_cm']:.2f} |"
            )
    return lines


def main(argv=None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--prior", nargs="+", choices=tuple(SETS), default=list(SETS))
    parser.add_argument("--samples", type=int, default=5000, help="noisy poses per set")
    parser.add_argument("--candidates", type=int, default=1000)
    parser.add_argument("--denoise", type=int, default=256, help="noisy poses per held-out set that project() denoises")
    parser.add_argument("--work", type=Path, default=Path("/tmp/nrdf-field-gradient"))
    parser.add_argument(
        "--model",
        nargs="+",
        default=[],
        metavar="NAME=CHECKPOINT",
        help="also measure these checkpoint folders (other recipes of a --prior, told by their joints), each under its NAME",
    )
    parser.add_argument("--levers", action="store_true", help="also measure the trade-off table's body models (LEVERS), made where missing")
    parser.add_argument(
        "--train-work", type=Path, default=Path("/tmp/nrdf-ablations"), help="benchmarks.train's --work, whose models --levers reuses"
    )
    parser.add_argument("--out", type=Path, default=RESULTS / "field_gradient.json", help="the JSON")
    args = parser.parse_args(argv)
    extra: Dict[str, Path] = lever_models(args.work, args.train_work) if args.levers else {}
    for item in args.model:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            parser.error(f"--model takes NAME=CHECKPOINT, got {item!r}")
        extra[name] = Path(path)
    args.work.mkdir(parents=True, exist_ok=True)
    results = {prior: measure(prior, args.work, args.samples, args.candidates, denoise_n=args.denoise) for prior in args.prior}
    # what each extra checkpoint is: its recorded training settings and sample count (not its path)
    recipes: Dict[str, Any] = {}
    for name, path in extra.items():
        prior = _prior_of(path, args.prior)
        results[f"{prior} ({name})"] = measure(prior, args.work, args.samples, args.candidates, path, args.denoise)
        training = read_config(path)["provenance"].get("training") or {}
        recipes[name] = {"settings": training.get("settings"), "samples": (training.get("train_set") or {}).get("samples")}
    lines = [
        f"{args.samples:,} Alg. 1 noisy poses per set. 'all data's field': the exact L2 distance to the nearest pose of the training and "
        "held-out sets together (the gradient targets of benchmarks/train.py); 'training poses' field': to the nearest training pose alone; "
        "'training poses' exact field': that field itself, a memoriser of the training set. Bins and the >= 0.1 rad share by the all-data "
        "distance (in distribution: the training poses' distance).",
        "",
        *table(results),
        "",
        f"`project(prior, noisy)` with the library's defaults on the first {args.denoise:,} noisy poses of each held-out set: mean steps, "
        "share stopped before the step cap, mean joint position error to the held-out pose each was drawn around (root at the origin).",
        "",
        *denoising_table(results),
    ]
    text = "\n".join(lines)
    print(text)
    with atomic_path(args.out) as tmp:
        tmp.write_text(
            json.dumps(
                {
                    "run": _provenance.run_record(),
                    "settings": _provenance.portable({**vars(args), "model": list(extra)}),
                    "models": recipes,
                    "results": results,
                },
                indent=1,
            )
        )
    return results


# ---------------------------------------------------------------------------------------------
# Its tables in the docs (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def field_gradient_table(results: Path) -> str:
    """The shipped priors' gradient against the exact fields of their training poses and of all
    the data, and the training poses' exact field against all the data's (``field_gradient.json``)."""
    data = json.loads((results / "field_gradient.json").read_text())
    rows = [
        "| prior | noisy poses around | field | against the exact field of | grad norm in [0.8, 1.25] | median cosine | median rel. error |",
        "|---|---|---|---|---|---|---|",
    ]
    for prior, measured in data["results"].items():
        if " (" in prior:  # another recipe's checkpoint: the trade-off table's
            continue
        for where, entries in measured["agreement"].items():
            for name, r in entries.items():
                field, ref = name.split(" vs ")
                ref = {"all data's field": "all the data", "all data's": "all the data", "training poses' field": "the training poses"}.get(
                    ref, ref
                )
                rows.append(
                    f"| {prior} | {where} | {field} | {ref} | {r['unit_share']:.0%} | {r['median_cosine']:.2f} | {r['median_rel']:.3f} |"
                )
    n = data["settings"]["samples"]
    rows += ["", f"{int(n):,} Alg. 1 noisy poses per set; gradient columns at true distance >= 0.1 rad (the all-data distance)."]
    return "\n".join(rows)


def field_tradeoff_table(results: Path, prior: str = "body") -> str:
    """Per recipe of ``prior`` (the shipped one and the others measured by ``field_gradient.py
    --model``): the gradient's agreement in distribution and on each held-out set, the values'
    error there, and ``project()``'s steps and source joint error (``field_gradient.json``)."""
    data = json.loads((results / "field_gradient.json").read_text())
    models = {k: v for k, v in data["results"].items() if k == prior or k.startswith(f"{prior} (")}
    held = [w for w in models[prior]["agreement"] if w != "in distribution"]
    rows = [
        "| recipe | in distribution: median cosine | "
        + " | ".join(
            f"{w}: grad norm in [0.8, 1.25] / median cosine / median rel. error | {w}: `project()` steps / source error (cm)" for w in held
        )
        + " |",
        "|---|---|" + "---|---|" * len(held),
    ]
    for key, measured in models.items():
        name = "shipped" if key == prior else key[len(prior) + 2 : -1]
        own = measured["agreement"]["in distribution"]["prior vs training poses' field"]
        cells = []
        for w in held:
            r, t = measured["agreement"][w]["prior vs all data's field"], measured["denoising"][w]
            cells.append(
                f"{r['unit_share']:.0%} / {r['median_cosine']:.2f} / {r['median_rel']:.3f} | {t['steps']:.2f} / {t['source_cm']:.2f}"
            )
        rows.append(f"| {name} | {own['median_cosine']:.2f} | " + " | ".join(cells) + " |")
    t = models[prior]["denoising"]
    rows += [
        "",
        f"`project()` with the library's defaults on {next(iter(t.values()))['n']} noisy poses per set; their inputs' source error: "
        + ", ".join(f"{w} {t[w]['noisy_source_cm']:.2f} cm" for w in held)
        + ".",
    ]
    return "\n".join(rows)


def _span(values: List[float], fmt: str) -> str:
    """``a-b`` (or ``a`` when they round alike) of ``values`` formatted with ``fmt``."""
    lo, hi = format(min(values), fmt), format(max(values), fmt)
    return lo if lo == hi else f"{lo}-{hi}"


def field_gradient_findings(results: Path) -> str:
    """What the field-gradient table says about the body and hand priors (``field_gradient.json``)."""
    r = json.loads((results / "field_gradient.json").read_text())["results"]

    def cos(prior: str, where: str, name: str) -> float:
        return r[prior]["agreement"][where][name]["median_cosine"]

    own, away, alld, mem = (
        "prior vs training poses' field",
        "training poses' exact field 0.1 rad away vs training poses' field",
        "prior vs all data's field",
        "training poses' exact field vs all data's",
    )
    body_held = [w for w in r["body"]["agreement"] if w != "in distribution"]
    hand_held = [w for w in r["hand"]["agreement"] if w != "in distribution"]
    return "\n".join(
        [
            f"- **The exact field is smooth where it is measured.** Its gradient 0.1 rad away agrees with its gradient at the pose "
            f"to a median cosine of {cos('body', 'in distribution', away):.2f} on the body and {cos('hand', 'in distribution', away):.2f} on the hand, "
            f"so a smooth network could follow it: the body's {cos('body', body_held[0], alld):.2f} on {body_held[0]} is the fit, not a rough target.",
            f"- **The body prior fits its own training poses' field no better than the held-out one** ({cos('body', 'in distribution', own):.2f} "
            f"in distribution, {cos('body', body_held[0], alld):.2f} on {body_held[0]}), while the hand prior fits its own at "
            f"{cos('hand', 'in distribution', own):.2f}.",
            "- **Held-out poses cap what the training poses can teach.** The memoriser (the training poses' exact field) scores "
            + " and ".join(f"{cos('body', w, mem):.2f} on {w}" for w in body_held)
            + " against all the data's field (the hand's "
            + ", ".join(f"{cos('hand', w, mem):.2f}" for w in hand_held)
            + "), where the shipped "
            "body prior scores "
            + " and ".join(f"{cos('body', w, alld):.2f}" for w in body_held)
            + ": near a held-out pose the exact direction points at a pose no training sample shows.",
        ]
    )


def field_tradeoff_findings(results: Path, prior: str = "body", other: str = "body-test") -> str:
    """What the trade-off table says about the levers on the body field's fit (``field_gradient.json``)."""
    r = json.loads((results / "field_gradient.json").read_text())["results"]
    fixed = {prior, f"{prior} (before-gradient-term)", f"{prior} (noisy-feature-stats)"}
    levers = [v for k, v in r.items() if k.startswith(f"{prior} (") and k not in fixed]
    shipped, before = r[prior], r[f"{prior} (before-gradient-term)"]
    held = [w for w in shipped["agreement"] if w != "in distribution"]
    val = held[0]

    def a(m: Dict[str, Any], where: str, name: str = "prior vs all data's field") -> Dict[str, Any]:
        return m["agreement"][where][name]

    own = "prior vs training poses' field"
    return (
        f"Every lever that fits the body field's gradient better moves it towards the targets (in distribution from "
        f"{a(shipped, 'in distribution', own)['median_cosine']:.2f} to {_span([a(m, 'in distribution', own)['median_cosine'] for m in levers], '.2f')}, "
        f"on {val} up to {max(a(m, val)['unit_share'] for m in levers):.0%} of unit norm and a cosine of "
        f"{max(a(m, val)['median_cosine'] for m in levers):.2f}) and away from the poses of another recording: the median relative "
        f"error on {other} rises from {a(shipped, other)['median_rel']:.3f} to {_span([a(m, other)['median_rel'] for m in levers], '.3f')}, "
        f"where the recipe before the gradient term had {a(before, other)['median_rel']:.3f}. The best median cosine on held-out poses "
        f"is {max(a(m, w)['median_cosine'] for m in levers for w in held):.2f}, and no lever projects noisy {other} poses "
        f"much closer to their sources than the shipped prior does ({_span([m['denoising'][other]['source_cm'] for m in levers], '.2f')} cm "
        f"against {shipped['denoising'][other]['source_cm']:.2f} cm, on {shipped['denoising'][other]['n']} poses)."
    )


SECTIONS: Dict[str, Callable[[Path], str]] = {
    "field-gradient": field_gradient_table,
    "field-tradeoff": field_tradeoff_table,
    "field-gradient-findings": field_gradient_findings,
    "field-tradeoff-findings": field_tradeoff_findings,
}


if __name__ == "__main__":
    started = time.perf_counter()
    main()
    print(f"total {time.perf_counter() - started:.0f} s")
