"""The pages ``python -m benchmarks.report`` writes whole: ``docs/results/<name>.md`` (every table of
``benchmarks/results/<name>.json``, with the command and the run record that produced it), their index, and
``docs/cli.md`` (the ``nrdf`` command's ``--help`` and every subcommand's, from the argparse parsers)."""

from __future__ import annotations

import io
import json
import os
from contextlib import redirect_stdout
from pathlib import Path
from typing import Any, Dict, List, Optional

#: The committed results.
RESULTS = Path(__file__).resolve().parent / "results"


#: The command that wrote each committed results JSON (its settings are in the JSON itself).
COMMANDS = {
    "denoise": "python benchmarks/train_baselines.py && python benchmarks/denoise.py --ablations MODELS --out benchmarks/results/denoise.md",
    "generate": "python benchmarks/train_baselines.py && python benchmarks/generate.py --repeats 10 --jobs 2 --out-dir benchmarks/results",
    "train_baselines": "python benchmarks/train_baselines.py --out-dir benchmarks/results",
    "fm_grad_loss": "python benchmarks/train_baselines.py --only fmgrad-body && python benchmarks/fm_grad_loss.py --out-dir benchmarks/results",
    "heldout_contents": "python benchmarks/heldout_contents.py --out benchmarks/results/heldout_contents.md",
    "ik": "python benchmarks/ik.py --out benchmarks/results/ik.md",
    "fit_sweep": "python benchmarks/fit.py --sweep --segments 6 --frames 60 --repeats 1 --out benchmarks/results/fit_sweep.md",
    "fit": "python benchmarks/train_baselines.py && python benchmarks/train.py --only posendf-sampler fm-sampler && python benchmarks/fit.py --out benchmarks/results/fit.md",
    "mirror": "python benchmarks/mirror.py --out benchmarks/results/mirror.md",
    "recipe_variants": "python benchmarks/recipe_variants.py --out benchmarks/results/recipe_variants.md",
    "knn": "python benchmarks/knn.py --data-dir DATA/bandai-1 --out-dir benchmarks/results",
    "labelling": "python benchmarks/labelling.py --out-dir benchmarks/results",
    "prop2_vs_exact": "python benchmarks/prop2_vs_exact.py --out-dir benchmarks/results",
    "scale": "python benchmarks/scale.py --out-dir benchmarks/results",
    "stream": "python benchmarks/stream.py --out-dir benchmarks/results",
    "throughput": "python benchmarks/throughput.py --out benchmarks/results/throughput.md",
    "train": "python benchmarks/train.py --out benchmarks/results/train.md",
    "train-500k": "python benchmarks/train.py --samples 500000 --only default posendf-sampler fm-sampler wo-dq l1-labels mean-labels finetuned --out benchmarks/results/train-500k.md",
    "train-hand": "python benchmarks/train.py --prior hand --out benchmarks/results/train-hand.md",
}


_MAX_LIST = 12  # lists of scalars up to this length are shown in one cell; longer ones (curves, raw runs) are left out


def _num(x: float) -> str:
    if x != x or x in (float("inf"), float("-inf")):
        return str(x)
    if x == 0:
        return "0"
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    if abs(x) >= 1e-3:
        return f"{x:.4g}"
    return f"{x:.2e}"


def _scalar(v: Any) -> Optional[str]:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v:,}" if abs(v) >= 10000 else str(v)
    if isinstance(v, float):
        return _num(v)
    if isinstance(v, str):
        return v
    return None


def _cell(v: Any) -> Optional[str]:
    """One table cell, or None where the value is too big for one (it is then a table of its own, or left out)."""
    s = _scalar(v)
    if s is None and isinstance(v, list) and len(v) <= _MAX_LIST and all(_scalar(x) is not None for x in v):
        s = ", ".join(_scalar(x) for x in v)
    if s is None and isinstance(v, dict) and len(v) <= _MAX_LIST and all(_scalar(x) is not None for x in v.values()):
        s = ", ".join(f"{k}={_scalar(x)}" for k, x in v.items())
    if s is None:
        return None
    return s.replace("|", "\\|").replace("\n", " ")


def _table(rows: List[Dict[str, Any]], key: Optional[str] = None, keys: Optional[List[str]] = None) -> List[str]:
    columns: List[str] = []
    for r in rows:
        for k, v in r.items():
            if k not in columns and _cell(v) is not None:
                columns.append(k)
    head = ([key] if key else []) + columns
    out = ["| " + " | ".join(h.replace("|", "\\|") for h in head) + " |", "|" + "---|" * len(head)]
    for i, r in enumerate(rows):
        cells = [keys[i]] if key else []
        cells += [("-" if k not in r else (_cell(r[k]) or "-")) for k in columns]
        out.append("| " + " | ".join(cells) + " |")
    return out


def _records(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(r, dict) for r in v)


def _keyed_records(v: Any) -> bool:
    """A dict of dicts that mostly fit in cells: one table, a row per key."""
    if not (isinstance(v, dict) and v and all(isinstance(r, dict) and r for r in v.values())):
        return False
    return all(sum(_cell(x) is not None for x in r.values()) * 2 >= len(r) for r in v.values())


def _flat(r: Dict[str, Any], prefix: str = "", left: Optional[List[str]] = None) -> Dict[str, Any]:
    """A record's cells, nested dicts that do not fit in one cell spread into ``outer.inner`` columns."""
    out: Dict[str, Any] = {}
    for k, v in r.items():
        if _cell(v) is not None:
            out[prefix + k] = v
        elif isinstance(v, dict) and v:
            out.update(_flat(v, f"{prefix}{k}.", left))
        elif left is not None and prefix + k not in left:
            left.append(prefix + k)
    return out


def _walk(obj: Any, title: str, level: int, out: List[str], omitted: List[str]) -> None:
    heading = "#" * min(level, 6) + " " + title
    if _records(obj):
        left: List[str] = []
        out += [heading, ""] + _table([_flat(r, left=left) for r in obj]) + [""]
        omitted += [f"{title}: {k}" for k in left]
        return
    if _keyed_records(obj):
        keys = list(obj)
        out += [heading, ""] + _table([obj[k] for k in keys], key="", keys=keys) + [""]
        for k in keys:
            for kk, v in obj[k].items():
                if _cell(v) is None:
                    _walk(v, f"{title}: {k}, {kk}" if level > 2 else f"{k}, {kk}", level + 1, out, omitted)
        return
    if isinstance(obj, dict):
        flat = {k: v for k, v in obj.items() if _cell(v) is not None}
        if flat:
            out += [heading, "", "| | |", "|---|---|"] + [f"| {k} | {_cell(v)} |" for k, v in flat.items()] + [""]
        elif title:
            out += [heading, ""]
        for k, v in obj.items():
            if k not in flat:
                _walk(v, f"{title}: {k}" if level > 2 else str(k), level + 1, out, omitted)
        return
    if _cell(obj) is None:
        omitted.append(title)


def results_page(name: str, results: Path = RESULTS) -> str:
    """``docs/results/<name>.md``: every table of ``benchmarks/results/<name>.json``."""
    data = json.loads((results / f"{name}.json").read_text())
    run = data.pop("run", None)
    lines = [
        f"# {name}",
        "",
        f"<!-- written by benchmarks/report.py from benchmarks/results/{name}.json: do not edit -->",
        "",
        f"Every table of `benchmarks/results/{name}.json`, written by `python benchmarks/report.py`. "
        "The JSON was produced by",
        "",
        "```bash",
        COMMANDS.get(name, f"python benchmarks/{name}.py"),
        "```",
        "",
        f"and `benchmarks/results/{name}.md` is that script's own report (with its plots, where it draws any).",
        "",
    ]
    if run:
        lines += ["## Run", ""]
        if run.get("backfilled"):
            lines += ["Backfilled after the run: commit from `git log` (the one that last wrote the file), "
                      "library versions from that commit's `requirements-ci.txt`.", ""]
        versions = run.get("versions") or {}
        rows = {k: v for k, v in run.items() if k not in ("versions", "backfilled", "note")}
        rows.update({f"version: {k}": v for k, v in versions.items()})
        lines += ["| | |", "|---|---|"] + [f"| {k} | {_cell(v) if _cell(v) is not None else '-'} |" for k, v in rows.items()] + [""]
    omitted: List[str] = []
    body = data.get("rows") if set(data) <= {"rows", "settings"} and "rows" in data else None
    if body is not None:
        if "settings" in data:
            _walk(data["settings"], "settings", 2, lines, omitted)
        _walk(body, "results", 2, lines, omitted)
    else:
        for k, v in data.items():
            _walk(v, k, 2, lines, omitted)
    if omitted:
        lines += ["## Left out", "", "Long series (per-step curves, per-run lists) that are in the JSON but not tabulated:", ""]
        lines += [f"- {o}" for o in omitted] + [""]
    return "\n".join(lines).rstrip("\n") + "\n"


def results_names(results: Path = RESULTS) -> List[str]:
    return sorted(p.stem for p in results.glob("*.json"))


def benchmarks_index(results: Path = RESULTS) -> str:
    lines = ["# Stored results", "", "<!-- written by benchmarks/report.py: do not edit -->", "",
             "One page per `benchmarks/results/*.json`, each with every table of the file, the command that wrote it and "
             "the run record (commit, library versions, threads). The discussion of the results is on "
             "[Benchmarks](../benchmarks.md).", ""]
    lines += [f"- [{n}]({n}.md): `{COMMANDS.get(n, f'python benchmarks/{n}.py')}`" for n in results_names(results)]
    return "\n".join(lines) + "\n"


def _help(parser) -> str:
    buf = io.StringIO()
    with redirect_stdout(buf):
        parser.print_help()
    return buf.getvalue().rstrip("\n")


def cli_page() -> str:
    """``docs/cli.md``: ``nrdf --help`` and every subcommand's ``--help``, 100 columns wide."""
    import argparse as _argparse

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"
    try:
        from nrdf_manifolds.cli import build_parser

        parser = build_parser()
        sub = next(a for a in parser._actions if isinstance(a, _argparse._SubParsersAction))
        lines = ["# Command line", "", "<!-- written by benchmarks/report.py from the argparse parsers: do not edit -->", "",
                 "`nrdf` is installed with the package (`pip install -e .`; also `python -m nrdf_manifolds.cli`). "
                 "The text below is each command's `--help`, written by `python benchmarks/report.py`.", "",
                 "## nrdf", "", "```text", _help(parser), "```", ""]
        for name, p in sub.choices.items():
            lines += [f"## nrdf {name}", "", "```text", _help(p), "```", ""]
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(lines).rstrip("\n") + "\n"
