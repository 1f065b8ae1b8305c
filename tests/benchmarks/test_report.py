"""The README's result tables are the stored results, generated, never typed."""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"
report = runpy.run_path(str(BENCH / "report.py"), run_name="bench_report")


def test_the_readme_tables_are_the_stored_results():
    """Fails when a number in a generated README section differs from benchmarks/results or the
    shipped priors' checkpoints: rerun ``python benchmarks/report.py`` after a benchmark."""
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
