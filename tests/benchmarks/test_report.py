"""The README's and the docs' result tables and generated pages are the stored results, generated, never typed."""

from __future__ import annotations

import json
import re
import runpy
import shutil
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"
report = runpy.run_path(str(BENCH / "report.py"), run_name="bench_report")


def test_the_readme_tables_are_the_stored_results():
    """Fails when a number in a generated README or docs section, docs/cli.md or a docs/results page differs from
    benchmarks/results, the shipped priors' checkpoints or the argparse parsers: rerun ``python benchmarks/report.py``
    after a benchmark or a change to a command's options."""
    assert report["main"](["--check"]) == 0


def test_render_replaces_only_the_generated_sections(tmp_path):
    sections = "".join(f"<!-- generated:{name} -->\n<!-- /generated:{name} -->\nmiddle\n" for name in report["SECTIONS"])
    text = "intro\n<!-- generated:denoise -->\nstale 1.0\n<!-- /generated:denoise -->\n" + sections.split("\n", 2)[2] + "end\n"
    out = report["render"](text)
    assert out.startswith("intro\n") and "\nmiddle\n" in out and out.endswith("end\n") and "stale" not in out
    assert "| body |" in out and "| hand |" in out and "(body)" in out and "| sharp |" in out
    with pytest.raises(SystemExit, match="no generated:ik section"):
        report["render"](out.replace("<!-- generated:ik -->", ""))
    assert report["render"](out) == out  # idempotent


def test_the_docs_pages_are_generated_from_every_results_json():
    """docs/results/<name>.md for every benchmarks/results/<name>.json, each with its run record, and docs/cli.md
    with every command's help: all written by report.py, checked by ``--check``."""
    files = report["generated_files"]()
    names = sorted(p.stem for p in (BENCH / "results").glob("*.json"))
    docs = BENCH.parent / "docs"
    assert {docs / "results" / f"{n}.md" for n in names} | {docs / "cli.md", docs / "results" / "index.md"} == set(files)
    for n in names:
        page = files[docs / "results" / f"{n}.md"]()
        run = json.loads((BENCH / "results" / f"{n}.json").read_text())["run"]
        assert run["commit"] in page and "| version: torch |" in page, n
        assert not re.search(r"/(work|tmp|home|Users)/", page), n
    cli = files[docs / "cli.md"]()
    from nrdf_manifolds.cli import COMMANDS

    for name in COMMANDS:
        assert f"## nrdf {name}\n" in cli and f"usage: nrdf {name}" in cli, name


def test_check_fails_on_a_stale_or_stray_docs_page(tmp_path):
    docs = tmp_path / "docs"
    shutil.copytree(BENCH.parent / "docs", docs)
    readme = tmp_path / "README.md"
    shutil.copy(BENCH.parent / "README.md", readme)
    args = ["--check", "--readme", str(readme), "--docs", str(docs)]
    assert report["main"](args) == 0
    page = docs / "results" / "denoise.md"
    page.write_text(page.read_text().replace("| commit |", "| commit (edited) |"))
    assert report["main"](args) == 1
    assert report["main"](args[1:]) == 0 and report["main"](args) == 0  # rewriting restores it
    (docs / "results" / "gone.md").write_text("# a page whose JSON is gone\n")
    assert report["main"](args) == 1
    deviations = docs / "deviations.md"
    typed = deviations.read_text().replace("| 0-30 |", "| 0-30 (typed) |")
    assert "(typed)" in typed
    deviations.write_text(typed)
    assert report["main"](args) == 1
    assert report["main"](args[1:]) == 0 and not (docs / "results" / "gone.md").exists()
    assert "(typed)" not in deviations.read_text()


def test_committed_results_record_their_run_and_no_machine_paths():
    """Every committed result JSON says which commit and library versions produced it (``"run"``, from
    benchmarks/_provenance.py; ``"backfilled": true`` for results written before it existed), and holds no
    absolute path."""
    for path in sorted((BENCH / "results").glob("*.json")):
        data = json.loads(path.read_text())
        run = data["run"]
        assert re.fullmatch(r"[0-9a-f]{40}", run["commit"]), path.name
        assert {"torch", "geoopt", "pymanopt", "numpy", "faiss", "python"} <= set(run["versions"]), path.name
        assert "threads" in run, path.name
        text = path.read_text()
        assert not re.search(r'"/(work|tmp|home|Users)/', text), path.name


def test_run_record_and_portable_settings():
    prov = runpy.run_path(str(BENCH / "_provenance.py"), run_name="bench_provenance")
    run = prov["run_record"]()
    assert set(run["versions"]) >= {"python", "torch", "geoopt", "pymanopt", "numpy", "faiss"}
    assert run["versions"]["torch"] and "OMP_NUM_THREADS" in run["threads"]
    assert run["commit"] is None or re.fullmatch(r"[0-9a-f]{40}", run["commit"])
    assert prov["portable"]({"out": Path("/some/where/x.md"), "data": "/abs/dir", "n": 3, "rel": "a/b", "l": [Path("/p/q")]}) == {
        "out": "x.md", "data": "dir", "n": 3, "rel": "a/b", "l": ["q"]}


def test_paper_comparison_ranks_and_counts_the_pairs_in_the_same_order():
    ranks, concordance = report["_ranks"], report["_concordance"]
    assert ranks({"a": 3.0, "b": 1.0, "c": None, "d": 2.0}) == {"b": 1, "d": 2, "a": 3}
    assert ranks({"a": 3.0, "b": 1.0}, higher_better=True) == {"a": 1, "b": 2}
    assert concordance({"a": 1, "b": 2, "c": 3}, {"a": 1, "b": 3, "c": 2}) == "2 of 3 pairs in the same order"
    paper = json.loads((BENCH / "reference" / "paper_tables.json").read_text())
    # every paper row we compare with has a counterpart named, or is marked as having none
    assert set(report["TABLE1_ROWS"]) == set(paper["table1"]["rows"]) and set(report["TABLE2_ROWS"]) == set(paper["table2"]["rows"])
    table = report["paper_table2"]()
    assert "| GAN-S | GAN-S |" in table and "| FM-Dis | n/a |" in table and "pairs in the same order" in table
