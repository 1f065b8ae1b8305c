"""The benchmark scripts run end to end (tiny settings) and report what they claim to."""

from __future__ import annotations

import json
import runpy
from pathlib import Path


BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


def _load(name: str):
    return runpy.run_path(str(BENCH / f"{name}.py"), run_name=f"bench_{name}")


def test_manifold_ops_prints_a_ratio_per_operation(tmp_path, capsys):
    ratios = _load("manifold_ops")["main"](["--batch", "64", "--joints", "5", "--repeats", "2", "--out", str(tmp_path / "ops.md")])
    assert {"expmap", "logmap", "dist", "retr", "egrad2rgrad[exact]"} <= set(ratios)
    assert all(r > 0 for r in ratios.values())
    assert "| expmap |" in (tmp_path / "ops.md").read_text()


def test_prop2_vs_exact_reproduces_the_design_findings(tmp_path):
    out = _load("prop2_vs_exact")["main"](
        ["--samples", "4000", "--trials", "1", "--joints", "6", "--max-steps", "150", "--out-dir", str(tmp_path)]
    )
    cos = {r["bin"]: r for r in out["cosine"]}
    assert cos["0-30"]["min"] > 0.95 and cos["60-90"]["min"] > 0.69
    assert cos["0-30"]["literal_w<0_min"] < -0.9  # the literal formula ascends at w < 0
    conv = {(r["max_deg"], r["rgrad"]): r for r in out["convergence"]}
    assert conv[(90, "exact")]["reached"] == 1
    assert conv[(179, "exact")]["median_steps"] < conv[(179, "prop2")]["median_steps"]
    for suffix in ("md", "json", "png"):
        assert (tmp_path / f"prop2_vs_exact.{suffix}").stat().st_size > 0
    json.loads((tmp_path / "prop2_vs_exact.json").read_text())


def test_train_benchmark_runs_the_ablations_and_writes_a_table(tmp_path):
    out = tmp_path / "train.md"
    results = _load("train")["main"](
        ["--samples", "1200", "--epochs", "1", "--batch-size", "256", "--val-samples", "300", "--candidates", "50",
         "--only", "default", "wo-dq", "--work", str(tmp_path / "work"), "--out", str(out)]
    )
    assert set(results) == {"default", "wo-dq"}
    text = out.read_text()
    assert "| default | alg1 | l2 |" in text and "| wo-dq | alg1 | chord |" in text
    assert all(len(r["history"]) == 1 for r in results.values())
