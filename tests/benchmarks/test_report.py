"""The README's and the docs' result tables and generated pages are the stored results, generated, never typed."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from benchmarks import _provenance, pages, paper, report

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


def test_the_readme_tables_are_the_stored_results():
    """Fails when a number in a generated README or docs section, docs/cli.md or a docs/results page differs from
    benchmarks/results, the shipped priors' checkpoints or the argparse parsers, or when a result's run record does not
    certify it and benchmarks/PENDING.json does not list it: rerun ``python -m benchmarks.report`` after a benchmark or a
    change to a command's options."""
    assert report.main(["--check"]) == 0


def test_render_replaces_only_the_generated_sections(tmp_path):
    sections = "".join(f"<!-- generated:{name} -->\n<!-- /generated:{name} -->\nmiddle\n" for name in report.SECTIONS)
    text = "intro\n<!-- generated:denoise -->\nstale 1.0\n<!-- /generated:denoise -->\n" + sections.split("\n", 2)[2] + "end\n"
    out = report.render(text)
    assert out.startswith("intro\n") and "\nmiddle\n" in out and out.endswith("end\n") and "stale" not in out
    assert "| body |" in out and "| hand |" in out and "(body)" in out and "| sharp |" in out
    with pytest.raises(SystemExit, match="no generated:ik section"):
        report.render(out.replace("<!-- generated:ik -->", ""))
    assert report.render(out) == out  # idempotent


def test_the_docs_pages_are_generated_from_every_results_json():
    """docs/results/<name>.md for every benchmarks/results/<name>.json, each with its run record, and docs/cli.md
    with every command's help: all written by report.py, checked by ``--check``."""
    files = report.generated_files()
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
    assert report.main(args) == 0
    page = docs / "results" / "denoise.md"
    page.write_text(page.read_text().replace("| commit |", "| commit (edited) |"))
    assert report.main(args) == 1
    assert report.main(args[1:]) == 0 and report.main(args) == 0  # rewriting restores it
    (docs / "results" / "gone.md").write_text("# a page whose JSON is gone\n")
    assert report.main(args) == 1
    deviations = docs / "deviations.md"
    typed = deviations.read_text().replace("| 0-30 |", "| 0-30 (typed) |")
    assert "(typed)" in typed
    deviations.write_text(typed)
    assert report.main(args) == 1
    assert report.main(args[1:]) == 0 and not (docs / "results" / "gone.md").exists()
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
    run = _provenance.run_record()
    assert set(run["versions"]) >= {"python", "torch", "geoopt", "pymanopt", "numpy", "faiss"}
    assert run["versions"]["torch"] and "OMP_NUM_THREADS" in run["threads"]
    assert run["commit"] is None or re.fullmatch(r"[0-9a-f]{40}", run["commit"])
    assert run["command"] is None  # called from a test, not as python -m benchmarks.NAME
    assert _provenance.portable({"out": Path("/some/where/x.md"), "data": "/abs/dir", "n": 3, "rel": "a/b", "l": [Path("/p/q")]}) == {
        "out": "x.md",
        "data": "dir",
        "n": 3,
        "rel": "a/b",
        "l": ["q"],
    }


def test_paper_comparison_ranks_and_counts_the_pairs_in_the_same_order():
    ranks, concordance = paper._ranks, paper._concordance
    assert ranks({"a": 3.0, "b": 1.0, "c": None, "d": 2.0}) == {"b": 1, "d": 2, "a": 3}
    assert ranks({"a": 3.0, "b": 1.0}, higher_better=True) == {"a": 1, "b": 2}
    assert concordance({"a": 1, "b": 2, "c": 3}, {"a": 1, "b": 3, "c": 2}) == "2 of 3 pairs in the same order"
    tables = json.loads((BENCH / "reference" / "paper_tables.json").read_text())
    # every paper row we compare with has a counterpart named, or is marked as having none
    assert set(paper.TABLE1_ROWS) == set(tables["table1"]["rows"]) and set(paper.TABLE2_ROWS) == set(tables["table2"]["rows"])
    table = paper.paper_table2(pages.RESULTS)
    assert "| GAN-S | GAN-S |" in table and "| FM-Dis | n/a |" in table and "pairs in the same order" in table


def test_check_fails_on_an_uncertified_record_unless_it_is_pending(tmp_path):
    """A result recorded on a dirty tree or backfilled must be listed in benchmarks/PENDING.json (with its command);
    a listed one whose record is clean is an error too, so the list cannot go stale."""
    results, listing = tmp_path / "results", tmp_path / "PENDING.json"
    results.mkdir()
    clean = {"commit": "0" * 40, "dirty": False}
    for name, run in {"knn": clean, "stream": {**clean, "dirty": True}, "scale": {"commit": "0" * 40, "backfilled": True}}.items():
        (results / f"{name}.json").write_text(json.dumps({"run": run}))
    assert [p.split(":")[0] for p in pages.record_problems(results, listing)] == [
        "benchmarks/results/scale.json",
        "benchmarks/results/stream.json",
    ]
    entry = {"reason": "r", "estimate": "minutes"}
    listing.write_text(json.dumps({n: {**entry, "command": pages.command(n)} for n in ("knn", "scale", "stream")}))
    assert pages.record_problems(results, listing) == ["benchmarks/PENDING.json lists knn, whose run record is clean now: remove the entry"]
    listing.write_text(
        json.dumps({"scale": {**entry, "command": "python -m benchmarks.scale"}, "stream": {**entry, "command": pages.command("stream")}})
    )
    assert pages.record_problems(results, listing) == [
        "benchmarks/PENDING.json: scale's command is not 'python -m benchmarks.scale --out-dir benchmarks/results'"
    ]
    # the committed list is exact: every uncertified record in it, nothing clean in it, and its tables say so
    assert pages.record_problems() == []


def test_a_clean_record_stays_listed_only_while_it_predates_the_change_it_waits_for(tmp_path):
    """``stale_since``: the commit that changed what a clean result measures; listed is right until a run at or
    after that commit replaces the record."""
    import subprocess

    def rev(ref: str) -> str:
        return subprocess.run(["git", "rev-parse", ref], cwd=pages.REPO, capture_output=True, text=True, check=True).stdout.strip()

    head, older = rev("HEAD"), rev("HEAD~1")
    results, listing = tmp_path / "results", tmp_path / "PENDING.json"
    results.mkdir()
    entry = {"reason": "r", "estimate": "minutes", "command": pages.command("knn"), "stale_since": head}
    listing.write_text(json.dumps({"knn": entry}))
    (results / "knn.json").write_text(json.dumps({"run": {"commit": older, "dirty": False}}))
    assert pages.record_problems(results, listing) == []
    assert "before" in pages.stale({"commit": older}, entry)
    (results / "knn.json").write_text(json.dumps({"run": {"commit": head, "dirty": False}}))  # rerun at the change
    assert pages.record_problems(results, listing) == ["benchmarks/PENDING.json lists knn, whose run record is clean now: remove the entry"]
    assert pages.stale({"commit": older}, {**entry, "stale_since": "f" * 40}) is None  # a commit git does not know: cannot tell
    for name in pages.pending():
        assert "rerun pending" in pages.results_page(name), name
    assert all("rerun pending" in report.section(s) for s, sources in report.SOURCES.items() if set(sources) & set(pages.pending()))
    assert set(report.SOURCES) == set(report.SECTIONS)


def test_a_run_record_is_dirty_for_changed_code_not_for_changed_results(tmp_path):
    """A benchmark that wrote its plot before recording its run, or ran beside another in the same checkout,
    changed only benchmarks/results: its record stays clean; a changed source file makes it dirty."""
    import subprocess

    from benchmarks import _provenance

    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    (tmp_path / "benchmarks" / "results" / "x.json").write_text("{}")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("add", "-A")
    git("-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "init")
    old = _provenance.ROOT
    try:
        _provenance.ROOT = tmp_path
        assert _provenance.run_record()["dirty"] is False
        (tmp_path / "benchmarks" / "results" / "x.json").write_text('{"a": 1}')
        assert _provenance.run_record()["dirty"] is False
        (tmp_path / "code.py").write_text("x = 2\n")
        assert _provenance.run_record()["dirty"] is True
    finally:
        _provenance.ROOT = old
