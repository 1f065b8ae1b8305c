"""The pages ``python -m benchmarks.report`` writes whole: ``docs/results/<name>.md`` (every table of
``benchmarks/results/<name>.json``, with the command and the run record that produced it), their index, and
``docs/cli.md`` (the ``nrdf`` command's ``--help`` and every subcommand's, from the argparse parsers)."""

from __future__ import annotations

import io
import json
import os
import subprocess
from contextlib import redirect_stdout
from pathlib import Path
from typing import Any, Dict, List, Optional

from benchmarks._provenance import ROOT as REPO

#: The committed results.
RESULTS = Path(__file__).resolve().parent / "results"


#: The command that writes each committed results JSON, from the repository root (its settings are in the JSON itself;
#: a run record written since this table also says the command that produced it).
COMMANDS = {
    "denoise": "python -m benchmarks.train_baselines && python -m benchmarks.denoise --ablations MODELS --out benchmarks/results/denoise.json",
    "generate": "python -m benchmarks.train_baselines && python -m benchmarks.generate --repeats 10 --jobs 2 --out-dir benchmarks/results",
    "train_baselines": "python -m benchmarks.train_baselines --out-dir benchmarks/results",
    "field_gradient": "python -m benchmarks.train && python -m benchmarks.field_gradient --levers --out benchmarks/results/field_gradient.json",
    "fm_grad_loss": "python -m benchmarks.train_baselines --only fmgrad-body && python -m benchmarks.fm_grad_loss --out-dir benchmarks/results",
    "heldout_contents": "python -m benchmarks.heldout_contents --out benchmarks/results/heldout_contents.json",
    "ik": "python -m benchmarks.ik --out benchmarks/results/ik.json",
    "fit_sweep": "python -m benchmarks.fit --sweep --segments 6 --frames 60 --repeats 1 --out benchmarks/results/fit_sweep.json",
    "fit": "python -m benchmarks.train_baselines && python -m benchmarks.train --only posendf-sampler fm-sampler && python -m benchmarks.train --prior hand --only fm-sampler && python -m benchmarks.fit --out benchmarks/results/fit.json",
    "manifold_ops": "python -m benchmarks.manifold_ops --out-dir benchmarks/results",
    "mirror": "python -m benchmarks.mirror --out benchmarks/results/mirror.json",
    "recipe_variants": "python -m benchmarks.recipe_variants --out benchmarks/results/recipe_variants.json",
    "own_prior": "python -m benchmarks.own_prior --out benchmarks/results/own_prior.json",
    "knn": "python -m benchmarks.knn --data-dir DATA/bandai-1 --threads 1 --out-dir benchmarks/results",
    "labelling": "python -m benchmarks.labelling --long 1000000 --out-dir benchmarks/results",
    "prop2_vs_exact": "python -m benchmarks.prop2_vs_exact --out-dir benchmarks/results",
    "sampler_histograms": "python -m benchmarks.sampler_histograms --data-dir DATA/bandai-1 --threads 1 --out-dir benchmarks/results",
    "scale": "python -m benchmarks.scale --out-dir benchmarks/results",
    "stream": "python -m benchmarks.stream --out-dir benchmarks/results",
    "throughput": "python -m benchmarks.throughput --out benchmarks/results/throughput.json",
    "train": "python -m benchmarks.train --out benchmarks/results/train.json",
    "train-500k": "python -m benchmarks.train --samples 500000 --only default posendf-sampler fm-sampler wo-dq l1-labels mean-labels finetuned --out benchmarks/results/train-500k.json",
    "train-hand": "python -m benchmarks.train --prior hand --out benchmarks/results/train-hand.json",
}
#: Results recorded on a dirty tree or with a backfilled run record, each with why and what a rerun takes
#: (``python -m benchmarks.report --check`` fails on any other such record, and on an entry whose record is clean).
PENDING = Path(__file__).resolve().parent / "PENDING.json"


def command(name: str) -> str:
    """The command that writes ``benchmarks/results/<name>.json``."""
    return COMMANDS.get(name, f"python -m benchmarks.{name} --out-dir benchmarks/results")


def pending(path: Optional[Path] = None) -> Dict[str, Dict[str, str]]:
    """:data:`PENDING` (or ``path``): result name -> ``reason``, ``command`` and ``estimate`` of its rerun."""
    path = PENDING if path is None else path
    return json.loads(path.read_text()) if path.is_file() else {}


def unclean(run: Optional[Dict[str, Any]]) -> Optional[str]:
    """Why a run record does not certify its numbers (None when it does: a clean tree, recorded at the run)."""
    if not run or run.get("backfilled"):
        return "backfilled"
    if run.get("dirty") is not False:
        return "recorded on a dirty tree"
    return None


def stale(run: Optional[Dict[str, Any]], entry: Dict[str, Any]) -> Optional[str]:
    """Why a clean run record no longer certifies its numbers: its :data:`PENDING` entry's ``stale_since``
    names the commit that changed what it measures (a default, a shipped prior), and the run was recorded
    before it. None when the run is that commit or later, or when git cannot tell (no repository)."""
    since = entry.get("stale_since")
    commit = (run or {}).get("commit")
    if not since or not commit:
        return None

    def git(*args: str) -> Optional[int]:
        try:
            return subprocess.run(["git", *args], cwd=REPO, capture_output=True, timeout=30).returncode
        except (OSError, subprocess.SubprocessError):
            return None

    if git("cat-file", "-e", f"{since}^{{commit}}") != 0:
        return None
    if git("merge-base", "--is-ancestor", since, commit) == 0:  # recorded at or after the change
        return None
    return f"recorded at {commit[:10]}, before {since[:10]} changed what it measures"


def pending_note(name: str, results: Path = RESULTS, full: bool = False) -> str:
    """One line for a pending result's tables: what is wrong with its run record and that a rerun is pending;
    ``full``: with the command and the time it takes (its results page)."""
    entry = pending()[name]
    run = json.loads((results / f"{name}.json").read_text()).get("run")
    status = unclean(run) or stale(run, entry) or "clean"
    if not full:
        return f"*`{name}.json` {status}: rerun pending (why, the command and its time: `docs/results/{name}.md`).*"
    return f"*{status.capitalize()}: rerun pending.* Why: {entry['reason']} Rerun: `{command(name)}` ({entry['estimate']})."


def record_problems(results: Path = RESULTS, listing: Optional[Path] = None) -> List[str]:
    """Each results JSON whose run record does not certify it and is not in :data:`PENDING` (or ``listing``), each
    entry there whose record is clean now (or whose JSON is gone), and each entry naming another command than :data:`COMMANDS`.
    A clean record may be listed while it is :func:`stale`: recorded before the entry's ``stale_since`` commit."""
    listed, problems = pending(listing), []
    for name in results_names(results):
        why = unclean(json.loads((results / f"{name}.json").read_text()).get("run"))
        if why and name not in listed:
            problems.append(
                f"benchmarks/results/{name}.json: {why}; rerun it from a clean tree ({command(name)}) or list it in benchmarks/PENDING.json"
            )
        if not why and name in listed and not stale(json.loads((results / f"{name}.json").read_text()).get("run"), listed[name]):
            problems.append(f"benchmarks/PENDING.json lists {name}, whose run record is clean now: remove the entry")
    for name, entry in listed.items():
        if not (results / f"{name}.json").is_file():
            problems.append(f"benchmarks/PENDING.json lists {name}, which has no benchmarks/results/{name}.json")
        elif entry.get("command") != command(name):
            problems.append(f"benchmarks/PENDING.json: {name}'s command is not {command(name)!r}")
    return problems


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
        f"Every table of `benchmarks/results/{name}.json`, written by `python -m benchmarks.report`. The JSON was produced by",
        "",
        "```bash",
        command(name),
        "```",
        "",
    ]
    plots = sorted(p.name for p in [*results.glob(f"{name}.png"), *results.glob(f"{name}-*.png")])
    if plots:
        lines += ["Its plots are beside it: " + ", ".join(f"`benchmarks/results/{p}`" for p in plots) + ".", ""]
    if name in pending():
        lines += [pending_note(name, results, full=True), ""]
    if run:
        lines += ["## Run", ""]
        if run.get("backfilled"):
            lines += [
                "Backfilled after the run: commit from `git log` (the one that last wrote the file), "
                "library versions from that commit's `requirements-ci.txt`.",
                "",
            ]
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
    lines = [
        "# Stored results",
        "",
        "<!-- written by benchmarks/report.py: do not edit -->",
        "",
        "One page per `benchmarks/results/*.json`, each with every table of the file, the command that wrote it and "
        "the run record (commit, library versions, threads). The discussion of the results is on "
        "[Benchmarks](../benchmarks.md).",
        "",
    ]
    lines += [f"- [{n}]({n}.md): `{command(n)}`" + (" (rerun pending)" if n in pending() else "") for n in results_names(results)]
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
        lines = [
            "# Command line",
            "",
            "<!-- written by benchmarks/report.py from the argparse parsers: do not edit -->",
            "",
            "`nrdf` is installed with the package (`pip install -e .`; also `python -m nrdf_manifolds.cli`). "
            "The text below is each command's `--help`, written by `python -m benchmarks.report`.",
            "",
            "## nrdf",
            "",
            "```text",
            _help(parser),
            "```",
            "",
        ]
        for name, p in sub.choices.items():
            lines += [f"## nrdf {name}", "", "```text", _help(p), "```", ""]
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(lines).rstrip("\n") + "\n"
