"""Write the README's result tables from the stored benchmark results, so no number is typed twice.

Each table sits in the README between ``<!-- generated:NAME -->`` and ``<!-- /generated:NAME -->``
and is rebuilt from ``benchmarks/results/*.json`` and the shipped priors' ``config.json``:

* ``denoise``: ``project()`` with the library's defaults against Euclidean SGD + renormalisation
  on every held-out set (``benchmarks/denoise.py``'s summary);
* ``priors``: the shipped priors' validation (``nrdf_manifolds/assets/priors/*/config.json``);
* ``train``: the training options and ablations (``benchmarks/train.py``);
* ``generate``: diverse pose generation, body (``benchmarks/generate.py``);
* ``ik``: IK from partial joints, NRDF against the baselines (``benchmarks/ik.py``).

    python benchmarks/report.py            # rewrite the README in place
    python benchmarks/report.py --check    # exit 1 if the README is not what the results give
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Callable, Dict

from nrdf_manifolds.files import atomic_path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PRIORS = ROOT / "nrdf_manifolds" / "assets" / "priors"


def _ok(flag: bool) -> str:
    return "yes" if flag else "**no**"


def denoise_table(results: Path = RESULTS) -> str:
    """The headline denoising table from ``denoise.json``'s per-set summary."""
    data = json.loads((results / "denoise.json").read_text())
    rows = [
        "| held-out set (prior) | `project()` steps | SGD + renorm steps | fewer steps | source joint error: `project()` | SGD + renorm | noisy input | steps, paper's stopping rule alone (`project()` / SGD) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s in data["summary"].items():
        ratio = "-" if s["ratio"] is None else f"{s['ratio']:.1f}x"
        rows.append(
            f"| {name} ({s['prior']}) | {s['default_steps']:.1f} | {s['sgd_steps']:.1f} | {ratio} | {s['default_source_cm']:.2f} cm | "
            f"{s['sgd_source_cm']:.2f} cm | {s['noisy_source_cm']:.2f} cm | {s['default_steps_paper_rule']:.1f} / {s['sgd_steps_paper_rule']:.1f} |"
        )
    n = next(iter(data["summary"].values()))["n"]
    rows += ["", f"{n} Alg. 1-noisy poses per set; source error: mean joint position error against the held-out pose the noise was added to."]
    return "\n".join(rows)


def priors_table(priors: Path = PRIORS) -> str:
    """The shipped priors' final validation, from their checkpoints' recorded metrics."""
    rows = [
        "| prior | val median relative error | clean held-out median f | grad norm in [0.8, 1.25] (true distance >= 0.1) | median cosine to the exact gradient |",
        "|---|---|---|---|---|",
    ]
    for folder in sorted(p for p in priors.iterdir() if (p / "config.json").is_file()):
        val = json.loads((folder / "config.json").read_text())["metrics"]["final"]["val"]
        grad = val.get("gradient") or {}
        unit = f"{grad['unit_share']:.0%}" if grad else "-"
        cos = f"{grad['median_cosine']:.2f}" if grad else "-"
        rows.append(f"| {folder.name} | {val['median_rel']:.3f} | {val['clean_median']:.4f} | {unit} | {cos} |")
    return "\n".join(rows)


def train_table(results: Path = RESULTS) -> str:
    """Validation, gradient agreement and projection steps per training recipe (``train.json``)."""
    data = json.loads((results / "train.json").read_text())
    rows = [
        "| recipe | val median rel. error | clean val median f | grad norm in [0.8, 1.25] | median cosine | `project()` steps |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in data["results"].items():
        val, g = r["history"][-1]["val"], r.get("gradient") or {}
        unit = f"{g['unit_share']:.0%}" if g else "-"
        cos = f"{g['median_cosine']:.2f}" if g else "-"
        rows.append(f"| {name} | {val['median_rel']:.3f} | {val['clean_median']:.4f} | {unit} | {cos} | {r['projection']['steps']:.1f} |")
    return "\n".join(rows)


def generate_table(results: Path = RESULTS, body: str = "body") -> str:
    """FID, APD and dNN per method with 95% intervals (``generate.json``)."""
    data = json.loads((results / "generate.json").read_text())["results"][body]["summary"]

    def cell(m, fmt):
        return "-" if m is None else f"{m['mean']:{fmt}} ± {m['ci95']:{fmt}}"

    rows = [f"| {body} | FID | APD (cm) | dNN (rad) | steps |", "|---|---|---|---|---|"]
    for name, r in data.items():
        steps = "-" if r.get("steps") is None else f"{r['steps']:.1f}"
        rows.append(f"| {name} | {cell(r['fid'], '.3f')} | {cell(r['apd'], '.2f')} | {cell(r['dnn'], '.3f')} | {steps} |")
    return "\n".join(rows)


def ik_table(results: Path = RESULTS) -> str:
    """Per case, NRDF's stop rate, dNN and APD beside the other priors' (``ik.json``)."""
    data = json.loads((results / "ik.json").read_text())
    cases = data["cases"]
    names = list(cases[0]["rows"])
    rows = ["| case | " + " | ".join(f"{n}: dNN / stop" for n in names) + " |", "|---|" + "---|" * len(names)]
    for c in cases:
        cells = []
        for n in names:
            r = c["rows"].get(n)
            cells.append("-" if r is None else f"{r['dnn_rad']:.3f} / {100 * r['reached_stop']:.0f}%")
        rows.append(f"| {c['set']}, {c['setting']} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


SECTIONS: Dict[str, Callable[[], str]] = {
    "denoise": denoise_table, "priors": priors_table, "train": train_table, "generate": generate_table, "ik": ik_table,
}


def render(text: str) -> str:
    """``text`` with every generated section rebuilt."""
    for name, make in SECTIONS.items():
        pattern = re.compile(rf"(<!-- generated:{name} -->\n)(?:.*?\n)?(<!-- /generated:{name} -->)", re.S)
        if not pattern.search(text):
            raise SystemExit(f"README has no generated:{name} section")
        text = pattern.sub(lambda m: m.group(1) + make() + "\n" + m.group(2), text)
    return text


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md")
    parser.add_argument("--check", action="store_true", help="only check that the README is up to date")
    args = parser.parse_args(argv)
    text = args.readme.read_text()
    new = render(text)
    if args.check:
        if new != text:
            print(f"{args.readme} differs from the stored results; run python benchmarks/report.py", file=sys.stderr)
            return 1
        return 0
    if new != text:
        with atomic_path(args.readme) as tmp:
            tmp.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
