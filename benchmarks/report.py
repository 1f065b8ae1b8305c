"""Every generated number in the README and the docs, from the stored benchmark results: no number is typed twice.

One command writes all of it:

* the README's and the docs pages' tables, each between ``<!-- generated:NAME -->`` and
  ``<!-- /generated:NAME -->`` (:data:`SECTIONS`), rebuilt from ``benchmarks/results/*.json`` and the
  shipped priors' ``config.json``. Each benchmark module owns the layout of its tables (its own
  ``SECTIONS``: ``denoise``, ``train`` and ``priors``, ``field_gradient``, ``mirror``, ``recipe_variants``, ``own_prior``,
  ``generate``, ``ik``, ``prop2_vs_exact``, ``scale``, ``stream``, ``throughput``, ``labelling``, ``fit``, ``step_rules``;
  the paper's Tables 1, 2 and 4 next to ours: ``benchmarks/paper.py``); this driver collects them;
* ``docs/results/<name>.md``: every table of every ``benchmarks/results/<name>.json``, with the
  command and the run record (commit, library versions, threads) that produced it (``benchmarks/pages.py``);
* ``docs/cli.md``: the ``nrdf`` command's ``--help`` and every subcommand's, from the argparse parsers.

A result whose run record does not certify it (recorded on a dirty tree, or backfilled after the run) must be
listed in ``benchmarks/PENDING.json`` with why and what its rerun takes; its tables then say so. ``--check``
fails on any other such record, and on a listed one that is clean now.

    python -m benchmarks.report            # rewrite the README and docs/ in place
    python -m benchmarks.report --check    # exit 1 if any of them is not what the results and parsers give
"""

from __future__ import annotations

import argparse
import re
import sys
from functools import partial
from pathlib import Path
from typing import Callable, Dict, List, Tuple

from benchmarks import (
    denoise,
    field_gradient,
    fit,
    generate,
    ik,
    knn,
    labelling,
    manifold_ops,
    mirror,
    own_prior,
    paper,
    prop2_vs_exact,
    recipe_variants,
    scale,
    step_rules,
    stream,
    throughput,
    train,
)
from benchmarks.pages import RESULTS, benchmarks_index, cli_page, pending, pending_note, record_problems, results_names, results_page
from nrdf_manifolds.files import atomic_path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

#: Every generated section: its name -> the table, from the committed results (each benchmark's own ``SECTIONS``).
SECTIONS: Dict[str, Callable[[], str]] = {
    name: partial(make, RESULTS)
    for module in (
        denoise,
        train,
        field_gradient,
        mirror,
        recipe_variants,
        own_prior,
        generate,
        ik,
        prop2_vs_exact,
        scale,
        stream,
        throughput,
        labelling,
        paper,
        fit,
        knn,
        manifold_ops,
        step_rules,
    )
    for name, make in module.SECTIONS.items()
}
#: The results JSONs each section is made from (its tables say so when one of them is pending a rerun).
SOURCES: Dict[str, Tuple[str, ...]] = {
    "denoise": ("denoise",),
    "priors": (),
    "train": ("train",),
    "field-gradient": ("field_gradient",),
    "field-tradeoff": ("field_gradient",),
    "mirror": ("mirror",),
    "recipe-variants": ("recipe_variants",),
    "own-prior": ("own_prior",),
    "generate": ("generate",),
    "ik": ("ik",),
    "prop2-cosine": ("prop2_vs_exact",),
    "prop2-convergence": ("prop2_vs_exact",),
    "scale": ("scale",),
    "stream": ("stream",),
    "throughput": ("throughput",),
    "labelling": ("labelling",),
    "paper-table1": ("denoise",),
    "paper-table2": ("generate",),
    "fit": ("fit",),
    "fit-sweep": ("fit_sweep",),
    "paper-table4": ("fit",),
    "paper-literal": ("denoise", "throughput"),
    "recentring": ("denoise",),
    "label-norm": ("denoise",),
    "recentring-angles": (),
    "prop2-solvers": ("prop2_vs_exact",),
    "field-gradient-findings": ("field_gradient",),
    "field-tradeoff-findings": ("field_gradient",),
    "knn-keys": ("knn",),
    "manifold-ops": ("manifold_ops",),
    "step-rules": ("step_rules",),
}
#: The sections the README must have (the docs pages may hold any of :data:`SECTIONS`).
README_SECTIONS = ("denoise",)


def section(name: str) -> str:
    """The generated section ``name``: its table, and a line for each of its results pending a rerun."""
    if name not in SOURCES:
        raise SystemExit(f"benchmarks/report.py: section {name} has no SOURCES entry (the results JSONs it is made from)")
    return "\n\n".join([SECTIONS[name](), *(pending_note(r) for r in SOURCES[name] if r in pending())])


def render(text: str, required=tuple(SECTIONS), where: str = "README") -> str:
    """``text`` with every generated section it has rebuilt; a ``required`` one that is missing is an error."""
    for name in SECTIONS:
        pattern = re.compile(rf"(<!-- generated:{re.escape(name)} -->\n)(?:.*?\n)?(<!-- /generated:{re.escape(name)} -->)", re.S)
        if not pattern.search(text):
            if name in required:
                raise SystemExit(f"{where} has no generated:{name} section")
            continue
        text = pattern.sub(lambda m: m.group(1) + section(name) + "\n" + m.group(2), text)
    return text


def generated_files(docs: Path = DOCS, results: Path = RESULTS) -> Dict[Path, Callable[[], str]]:
    """Every file this script writes whole, with what it writes."""
    files: Dict[Path, Callable[[], str]] = {docs / "cli.md": cli_page, docs / "results" / "index.md": lambda: benchmarks_index(results)}
    for name in results_names(results):
        files[docs / "results" / f"{name}.md"] = lambda name=name: results_page(name, results)
    return files


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md")
    parser.add_argument("--docs", type=Path, default=DOCS, help="the docs folder (its *.md pages' sections, and the pages written whole)")
    parser.add_argument("--check", action="store_true", help="only check that the README and docs are up to date")
    args = parser.parse_args(argv)
    targets: Dict[Path, str] = {}
    targets[args.readme] = render(args.readme.read_text(), README_SECTIONS, str(args.readme.name))
    whole = generated_files(args.docs)
    for page in sorted(args.docs.rglob("*.md")):
        if page not in whole:
            text = page.read_text()
            if "<!-- generated:" in text:
                targets[page] = render(text, (), str(page))
    for path, make in whole.items():
        targets[path] = make()
    stale = sorted(p for p in args.docs.glob("results/*.md") if p not in whole)
    problems: List[str] = record_problems()
    for problem in problems:
        print(problem, file=sys.stderr)
    if args.check:
        bad = [p for p, new in targets.items() if not p.is_file() or p.read_text() != new] + stale
        for p in bad:
            print(f"{p} differs from the stored results or parsers; run python -m benchmarks.report", file=sys.stderr)
        return 1 if bad or problems else 0
    for path, new in targets.items():
        if not path.is_file() or path.read_text() != new:
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                tmp.write_text(new)
    for p in stale:
        p.unlink()
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
