"""The benchmark scripts run end to end (tiny settings) and report what they claim to."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import pytest
import torch

pytestmark = pytest.mark.slow  # benchmark scripts end to end: run in CI (-m slow)


BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


def _load(name: str):
    """The benchmark module ``benchmarks.NAME``'s namespace (what ``python -m benchmarks.NAME`` runs)."""
    return vars(importlib.import_module(f"benchmarks.{name}"))


def test_manifold_ops_prints_a_ratio_per_operation(tmp_path, capsys):
    ratios = _load("manifold_ops")["main"](["--batch", "64", "--joints", "5", "--repeats", "2", "--out-dir", str(tmp_path)])
    assert {"expmap", "logmap", "dist", "retr", "egrad2rgrad[exact]"} <= set(ratios)
    assert all(r > 0 for r in ratios.values())
    assert "| expmap |" in capsys.readouterr().out
    saved = json.loads((tmp_path / "manifold_ops.json").read_text())
    assert {r["operation"]: r["ratio"] for r in saved["results"]["operations"]} == ratios and "commit" in saved["run"]


def test_step_rules_compares_every_rule_on_each_set(tmp_path, capsys):
    out = _load("step_rules")["main"](["--poses", "24", "--repeats", "1", "--out-dir", str(tmp_path)])
    rows = {(r["set"], r["rule"]): r for r in out["rows"] if not r["other_zero_tol"]}
    assert {s for s, _ in rows} == {"body-val", "body-test", "hand-val", "random"} and {r for _, r in rows} == {
        "rdfgrad",
        "polyak",
        "polyak-secant",
    }
    assert [r["rule"] for r in out["rows"] if r["default"]] == ["polyak-secant"] * 4
    for (name, rule), r in rows.items():
        assert r["evaluations"] >= 24 and 0 <= r["steps_median"] <= r["steps_p99"] <= r["steps_max"] <= 100
        if name != "random":  # projected poses are nearer their sources than the noisy ones
            assert r["source_error_cm"] < r["noisy_error_cm"], (name, rule)
    assert rows[("random", "polyak")]["source_error_cm"] is None
    assert all(r["zero_tol"] == 1e-2 for r in rows.values())
    # the default rule with each lower zero-set threshold: never fewer steps than the default's
    for r in (r for r in out["rows"] if r["other_zero_tol"]):
        assert r["rule"] == "polyak-secant" and not r["default"] and r["zero_tol"] in (1e-5, 1e-3)
        assert r["steps_max"] >= rows[(r["set"], "polyak-secant")]["steps_max"]
        assert r["evaluations"] >= rows[(r["set"], "polyak-secant")]["evaluations"]
    assert len(out["rows"]) == 4 * 5
    saved = json.loads((tmp_path / "step_rules.json").read_text())
    assert saved["rows"] == json.loads(json.dumps(out["rows"])) and "commit" in saved["run"]
    printed = capsys.readouterr().out
    assert "**polyak-secant** (default)" in printed and "polyak-secant, stop below 1e-05 rad" in printed


def test_prop2_vs_exact_reproduces_the_design_findings(tmp_path):
    out = _load("prop2_vs_exact")["main"](
        ["--samples", "4000", "--trials", "1", "--joints", "6", "--max-steps", "150", "--karcher-poses", "4", "--out-dir", str(tmp_path)]
    )
    # table 3: the default-built manifold is the exact variant, and prop2 stalls from 180-degree starts
    solvers = {(r["cost"], r["max_deg"], r["solver"], r["variant"]): r for r in out["solvers"]}
    for (cost, deg, solver, variant), r in solvers.items():
        if variant == "default":
            assert r["steps_over_exact"] == 1.0
            if cost == "dist2" and "Adam" not in solver:  # Adam needs ~200 steps, above this run's 150
                assert r["reached"] == r["trials"], (cost, deg, solver)
    reached = {v: sum(r["reached"] for (c, d, _, var), r in solvers.items() if d == 180 and var == v) for v in ("default", "prop2")}
    assert reached["prop2"] < reached["default"], reached
    cos = {r["bin"]: r for r in out["cosine"]}
    assert cos["0-30"]["min"] > 0.95 and cos["60-90"]["min"] > 0.69
    assert cos["0-30"]["literal_w<0_min"] < -0.9  # the literal formula ascends at w < 0
    conv = {(r["max_deg"], r["rgrad"]): r for r in out["convergence"]}
    assert conv[(90, "exact")]["reached"] == 1
    assert conv[(179, "exact")]["median_steps"] < conv[(179, "prop2")]["median_steps"]
    for suffix in ("json", "png"):
        assert (tmp_path / f"prop2_vs_exact.{suffix}").stat().st_size > 0
    json.loads((tmp_path / "prop2_vs_exact.json").read_text())


def test_benchmarks_write_to_a_working_folder_unless_told(tmp_path, monkeypatch):
    """A run without --out leaves the committed benchmarks/results/ alone; it writes JSON and PNG, never a second
    rendering of its tables (python -m benchmarks.report renders them, into docs/results)."""
    committed = {p.name: p.stat().st_mtime_ns for p in (BENCH / "results").iterdir()}
    monkeypatch.chdir(tmp_path)
    _load("prop2_vs_exact")["main"](["--samples", "200", "--trials", "1", "--joints", "3", "--max-steps", "5"])
    assert sorted(p.name for p in (tmp_path / "benchmark-results").iterdir()) == ["prop2_vs_exact.json", "prop2_vs_exact.png"]
    assert {p.name: p.stat().st_mtime_ns for p in (BENCH / "results").iterdir()} == committed
    # the other scripts' defaults name the same working folder
    for script in (
        "field_gradient",
        "generate",
        "heldout_contents",
        "ik",
        "knn",
        "labelling",
        "sampler_histograms",
        "scale",
        "stream",
        "throughput",
    ):
        text = (BENCH / f"{script}.py").read_text()
        assert 'Path("benchmark-results")' in text and 'parent / "results"' not in text and '"benchmarks" / "results"' not in text, script
    for path in BENCH.glob("*.py"):  # a package: no module puts itself or another on sys.path
        text = path.read_text()
        assert "sys.path" not in text, path.name
        if path.stem not in ("report", "pages"):  # the renderers, which write the docs pages
            assert '.md")' not in text and '.md",' not in text, path.name


def test_train_benchmark_runs_the_ablations_and_writes_a_table(tmp_path, capsys):
    out = tmp_path / "train.json"
    results = _load("train")["main"](
        [
            "--samples",
            "1200",
            "--epochs",
            "1",
            "--batch-size",
            "256",
            "--val-samples",
            "300",
            "--candidates",
            "50",
            "--only",
            "default",
            "wo-dq",
            "--work",
            str(tmp_path / "work"),
            "--out",
            str(out),
        ]
    )
    assert set(results) == {"default", "wo-dq"}
    assert json.loads(out.read_text())["results"].keys() == results.keys()
    text = capsys.readouterr().out
    assert "| default | alg1 | l2 |" in text and "| wo-dq | alg1 | chord |" in text
    assert all(len(r["history"]) == 1 for r in results.values())
    # the validation labels reach the held-out poses too, so they are never above the train-only ones
    from nrdf_manifolds.labels.training_set import TrainingSet

    union, strict = TrainingSet.load(tmp_path / "work" / "val-union.npz"), TrainingSet.load(tmp_path / "work" / "val-train.npz")
    assert bool((union.labels() <= strict.labels() + 1e-6).all()) and float(union.labels().median()) < float(strict.labels().median())
    assert all(r["train_only"] > 0 for r in results.values())


def test_field_gradient_benchmark_separates_the_fit_from_the_held_out_poses(tmp_path, capsys):
    out = tmp_path / "fg.json"
    results = _load("field_gradient")["main"](
        [
            "--prior",
            "hand",
            "--samples",
            "400",
            "--candidates",
            "100",
            "--denoise",
            "64",
            "--work",
            str(tmp_path / "work"),
            "--out",
            str(out),
        ]
    )
    rows = results["hand"]["agreement"]
    denoised = results["hand"]["denoising"]["hand-val"]
    assert denoised["steps"] >= 1 and 0 <= denoised["stopped"] <= 1
    assert denoised["source_cm"] < denoised["noisy_source_cm"]  # projection gives the held-out poses back, closer
    assert set(rows) == {"in distribution", "hand-val"}
    assert len(rows["in distribution"]) == 2  # the prior, and the second-nearest pose's direction
    memoriser = rows["hand-val"]["training poses' exact field vs all data's"]
    assert memoriser["unit_share"] == 1.0  # an exact distance field: unit norm everywhere
    for where in rows.values():
        for r in where.values():
            assert -1.0 <= r["median_cosine"] <= 1.0 and r["median_rel"] >= 0 and r["count"] > 0
    # the training poses alone are never nearer than all the data: the memoriser overestimates
    assert memoriser["median_rel"] > 0
    text = capsys.readouterr().out
    assert "| hand | hand-val | training poses' exact field | all data's | 100% |" in text
    assert json.loads(out.read_text())["results"]["hand"]["agreement"].keys() == rows.keys()
    assert "| hand | hand-val |" in text.split("project(prior, noisy)")[1]


SUMMARY_KEYS = {"default_steps", "sgd_steps", "ratio", "default_source_cm", "sgd_source_cm", "noisy_source_cm", "targets_met"}


def test_denoise_benchmark_writes_table_json_and_plot(tmp_path, capsys):
    from nrdf_manifolds.optim.settings import PRESETS, default_settings

    out = tmp_path / "denoise.json"
    payload = _load("denoise")["main"](["--n", "4", "--max-steps", "5", "--quick", "--quiet", "--out", str(out)])
    # both priors by default, every number per held-out set; the raw BVH frame for the body only
    assert {s: set(t) for s, t in payload["tables"].items()} == {
        "body-val": {"recentred", "raw"},
        "body-test": {"recentred", "raw"},
        "hand-val": {"recentred"},
    }
    assert {s: v["prior"] for s, v in payload["sets"].items()} == {"body-val": "body", "body-test": "body", "hand-val": "hand"}
    assert payload["sets"]["hand-val"]["unit_cm"] == 10.0 and payload["sets"]["body-test"]["unit_cm"] == 1.0
    for set_name, per_frame in payload["tables"].items():
        for rows in per_frame.values():
            by = {r["name"]: r for r in rows}
            assert [r["name"] for r in rows[:3]] == [
                "project() defaults",
                "project() defaults (paper's stopping rule)",
                "paper (Eq. 8, a=1, prop2)",
            ]
            # the first row is project(field, x) with no options: the library's defaults, --max-steps not applied
            assert by["project() defaults"]["settings"] == default_settings().to_dict()
            assert by["project() defaults (paper's stopping rule)"]["settings"] == default_settings().replace(stop_on_zero=False).to_dict()
            assert by["paper (Eq. 8, a=1, prop2)"]["settings"] == PRESETS["paper"].to_dict()
            assert "RDFGrad lr=1 exact Polyak" in by and "Euclidean SGD + renorm lr=1 (Pose-NDF) (paper's stopping rule)" in by
            sgd = by["Euclidean SGD + renorm lr=1 (Pose-NDF)"]
            assert sgd["method"] == "sgd-renorm" and sgd["settings"]["lr"] == 1.0 and sgd["settings"]["max_steps"] == 5
            capped = [r for r in rows if not r["name"].startswith(("project()", "paper"))]
            assert all(r["settings"]["max_steps"] == 5 and 0 <= r["steps_mean"] <= 5 for r in capped)
            assert all(r["position_cm"] >= 0 and r["source_position_cm"] > 0 for r in rows)
    assert set(payload["summary"]) == {"body-val", "body-test", "hand-val"}
    for set_name, summary in payload["summary"].items():
        assert SUMMARY_KEYS <= set(summary), set_name
        assert set(summary["targets_met"]) == {"steps_le_5", "ratio_ge_6", "source_le_sgd"}
        assert summary["default_settings"] == default_settings().to_dict()
        rows = {r["name"]: r for r in payload["tables"][set_name]["recentred"]}
        assert summary["default_steps"] == rows["project() defaults"]["steps_mean"]
        assert summary["sgd_steps"] == rows["Euclidean SGD + renorm lr=1 (Pose-NDF)"]["steps_mean"]
        assert summary["noisy_source_cm"] > 0
    assert payload["summary"]["body-val"]["role"] == "reported" and payload["summary"]["hand-val"]["role"] == "target"
    text = capsys.readouterr().out
    assert "| project() defaults |" in text and "| RDFGrad lr=1 exact Polyak |" in text
    assert "### hand-val, re-centred rotations" in text and "### body-test, raw BVH rotations" in text and "hand-val, raw" not in text
    assert "- **body-test** (body prior, 4 poses; a target set)" in text and "Development run" in text
    saved = json.loads(out.read_text())
    assert out.with_suffix(".png").stat().st_size > 0 and saved["tables"] and set(saved["summary"]) == set(payload["summary"])


def test_denoise_benchmark_full_rows_with_an_ablation_model(tmp_path, capsys):
    import shutil

    from nrdf_manifolds.model.checkpoint import pretrained_folder

    # the shipped prior is the default-scale `finetuned` ablation model (same recipe, same weights)
    shutil.copytree(pretrained_folder("body"), tmp_path / "models" / "finetuned")
    out = tmp_path / "denoise.json"
    payload = _load("denoise")["main"](
        [
            "--priors",
            "body",
            "--n",
            "2",
            "--max-steps",
            "3",
            "--only-recentred",
            "--quiet",
            "--out",
            str(out),
            "--ablations",
            str(tmp_path / "models"),
        ]
    )
    assert set(payload["tables"]) == {"body-val", "body-test"} and set(payload["summary"]) == {"body-val", "body-test"}
    rows = payload["tables"]["body-test"]["recentred"]
    names = [r["name"] for r in rows]
    assert "ablation finetuned, project() defaults" in names and "pymanopt CG" in names and "exact field l1, RDFGrad Polyak" in names
    text = capsys.readouterr().out
    assert "100,000 training samples, 12 epochs" in text and "not found" in text and "wo-dq" in text
    assert "source joint err (cm)" in text and "(source err) against the held-out pose" in text
    assert all(r["source_position_cm"] > 0 for r in rows)
    assert payload["ablations"]["found"] == ["finetuned"]


COMPARATORS = ("gradpred-hand", "fmgrad-hand", "gfposeq-hand", "gfposea-hand", "gans-hand")


@pytest.fixture(scope="module")
def baselines(tmp_path_factory):
    """Every baseline of the hand, the network comparators at toy size (``--smoke``)."""
    work = tmp_path_factory.mktemp("baselines")
    summary = _load("train_baselines")["main"](
        [
            "--work",
            str(work),
            "--only",
            "gmm-hand",
            "vae-hand",
            "posendf-hand",
            *COMPARATORS,
            "--vae-epochs",
            "1",
            "--posendf-samples",
            "400",
            "--posendf-epochs",
            "1",
            "--posendf-candidates",
            "20",
            "--smoke",
            "--quiet",
            "--out-dir",
            str(work / "report"),
        ]
    )
    assert all(summary[name]["trained"] and summary[name]["seconds"] >= 0 for name in COMPARATORS)
    rows = {r["prior"]: r for r in json.loads((work / "report" / "train_baselines.json").read_text())["rows"]}
    assert all(rows[name]["seconds"] >= 0 and rows[name]["poses"] == 5844 for name in COMPARATORS)
    return work


def test_generate_benchmark_trains_baselines_and_reports(tmp_path, baselines, capsys):
    _load("generate")["main"](
        ["--repeats", "2", "--n", "16", "--bodies", "hand", "--work", str(baselines), "--max-steps", "10", "--out-dir", str(tmp_path)]
    )
    text = capsys.readouterr().out
    for row in (
        "| NRDF (init data) |",
        "| GMM |",
        "| VAE |",
        "| training data |",
        "| GAN-S |",
        "| GFPose-Q |",
        "| GFPose-A |",
        "| gradient prediction |",
        "| FM-Grad |",
    ):
        assert row in text
    saved = json.loads((tmp_path / "generate.json").read_text())["results"]["hand"]["summary"]
    assert saved["GFPose-A"]["fid"]["mean"] > 0 and saved["GAN-S"]["dnn"]["mean"] > 0
    assert (tmp_path / "generate-hand.png").stat().st_size > 0


def test_denoise_benchmark_runs_the_table_1_comparators(tmp_path, baselines, capsys):
    out = tmp_path / "denoise.json"
    payload = _load("denoise")["main"](
        ["--priors", "hand", "--n", "3", "--max-steps", "3", "--quiet", "--out", str(out), "--baselines", str(baselines)]
    )
    rows = {r["name"]: r for r in payload["tables"]["hand-val"]["recentred"]}
    for name in ("gradient prediction w/o time", "FM-Grad (w/ time)", "GFPose-Q"):
        r = rows[name]
        assert r["method"] != "rdfgrad" and r["curve"] is None and r["position_cm"] >= 0 and r["steps_mean"] >= 1
    assert payload["comparators"]["found"] == {"hand": ["gradient prediction w/o time", "FM-Grad (w/ time)", "GFPose-Q"]}
    assert "| GFPose-Q |" in capsys.readouterr().out


def test_heldout_contents_benchmark_trains_per_size_and_writes_curves(tmp_path, capsys):
    out = tmp_path / "h.json"
    result = _load("heldout_contents")["main"](
        [
            "--samples",
            "600",
            "1200",
            "--epochs",
            "2",
            "--batch-size",
            "128",
            "--val-samples",
            "200",
            "--candidates",
            "50",
            "--held-out",
            "punch",
            "kick",
            "--work",
            str(tmp_path / "work"),
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert result["held_out"] == ["punch", "kick"] and set(result["curves"]) == {600, 1200}
    assert all(len(c) == 2 and all(r["median_rel"] > 0 for r in c) for c in result["curves"].values())
    text = capsys.readouterr().out
    assert (
        "| 2 |" in text
        and "1,200 samples" in text
        and json.loads(out.read_text())["held_out"] == ["punch", "kick"]
        and out.with_suffix(".png").stat().st_size > 0
    )
    with pytest.raises(SystemExit, match="leaves no poses"):
        _load("heldout_contents")["main"](["--held-out", "no-such-content", "--work", str(tmp_path / "w2"), "--quiet"])


def test_scale_benchmark_measures_every_index_against_the_exhaustive_search(tmp_path, capsys):
    payload = _load("scale")["main"](
        [
            "--asset",
            "body-val",
            "--scales",
            "1",
            "2",
            "--queries",
            "60",
            "--exact-queries",
            "5",
            "--nprobe",
            "32",
            "--candidates",
            "100",
            "--repeats",
            "1",
            "--out-dir",
            str(tmp_path),
        ]
    )
    assert [r["N"] for r in payload["exhaustive"]] == [payload["exhaustive"][0]["N"] * s for s in (1, 2)]
    assert all(r["reference_matches_exhaustive"] for r in payload["exhaustive"])
    assert {(r["preset"], r["N"]) for r in payload["runs"]} == {
        (p, r["N"]) for p in ("exact", "large-flat", "large-sq8", "large") for r in payload["exhaustive"]
    }
    flat = [r for r in payload["runs"] if r["preset"] == "exact"]
    assert all(r["recall"] == 1.0 and abs(r["memory_ratio"] - 1) < 0.01 for r in flat)  # 100 candidates of exact keys
    assert all(r["memory_ratio"] < 0.3 for r in payload["runs"] if r["preset"] in ("large", "large-sq8"))  # 8-bit keys
    assert all(r["pruning_gain"] > 0 for r in payload["runs"])  # the pruned re-rank was checked against the full one
    assert {f["preset"] for f in payload["fits"]} == {"exact", "large-flat", "large-sq8", "large"}
    assert all(f["exponent"] is not None for f in payload["fits"])
    for suffix in ("json", "png"):
        assert (tmp_path / f"scale.{suffix}").stat().st_size > 0
    assert "| index | nprobe | candidates | exponent |" in capsys.readouterr().out


def test_stream_benchmark_measures_both_layouts_and_extrapolates(tmp_path, capsys):
    payload = _load("stream")["main"](
        [
            "--asset",
            "body-val",
            "--base",
            "600",
            "--sizes",
            "3000",
            "6000",
            "12000",
            "--npz-max",
            "6000",
            "--shard",
            "1000",
            "--batch-size",
            "512",
            "--out-dir",
            str(tmp_path),
        ]
    )
    assert [(r["samples"], r["layout"]) for r in payload["rows"]] == [
        (3000, "sharded"),
        (3000, "npz"),
        (6000, "sharded"),
        (6000, "npz"),
        (12000, "sharded"),
    ]  # above --npz-max: sharded only
    assert payload["target"]["met_measured"] is None  # no size reached 10M
    assert all(r["peak_rss"] >= r["floor_rss"] > 0 and r["samples_per_second"] > 0 for r in payload["rows"])
    assert payload["fit"]["sharded"]["peak_rss_at_10M"] > 0 and payload["target"]["met_by_extrapolation"] in (True, False)
    assert "| layout | bytes per sample |" in capsys.readouterr().out
    json.loads((tmp_path / "stream.json").read_text())


def test_labelling_benchmark_runs_the_real_builder_on_one_and_two_processes(tmp_path, capsys):
    payload = _load("labelling")["main"](
        [
            "--asset",
            "hand-val",
            "--scales",
            "1",
            "2",
            "--samples",
            "384",
            "--chunk",
            "128",
            "--candidates",
            "50",
            "--presets",
            "exact",
            "large",
            "--work",
            str(tmp_path / "work"),
            "--out-dir",
            str(tmp_path),
        ]
    )
    rows = payload["rows"]
    assert {(r["N"] // rows[0]["N"], r["preset"], r["processes"], r["threads"]) for r in rows} == {
        (s, p, n, t) for s in (1, 2) for p in ("exact", "large") for n, t in ((1, 1), (2, 1), (1, 2))
    }
    assert all(r["samples_per_s"] > 0 and 0 < r["first_chunk_s"] <= r["wall_s"] for r in rows)
    # every run labelled the same samples: the large index gives the exact labels on these sizes
    sets = sorted((tmp_path / "work").glob("set-*.npz"))
    assert len(sets) == 12
    from nrdf_manifolds.labels.training_set import TrainingSet

    for scale in (1, 2):
        group = [TrainingSet.load(p) for p in sets if f"-x{scale}-" in p.name]
        assert all(torch.equal(g.nearest, group[0].nearest) for g in group)
    assert "| database poses | index | processes x threads |" in capsys.readouterr().out


def test_mirror_benchmark_trains_both_variants_and_scores_them(tmp_path, monkeypatch, capsys):
    from tools import build_priors

    tiny = {
        **build_priors.RECIPES["body"],
        "samples": 600,
        "val_samples": 200,
        "finetune_samples": 200,
        "train_args": [
            "--epochs",
            "1",
            "--finetune-epochs",
            "1",
            "--batch-size",
            "128",
            "--norm",
            "l2",
            "--encoder-hidden",
            "8",
            "--encoder-out",
            "4",
            "--decoder",
            "16",
        ],
    }
    monkeypatch.setitem(build_priors.RECIPES, "body", tiny)
    out = tmp_path / "m.json"
    results = _load("mirror")["main"](["--seeds", "0", "--samples", "200", "--work", str(tmp_path / "work"), "--out", str(out)])
    h = results["heldout_contents"]
    assert h["held_out"] == ["punch", "respond", "slash"] and all(h[v]["last"] > 0 for v in ("plain", "mirrored"))
    assert [r["model"] for r in results["summary"]] == ["plain s0", "mirrored s0"]
    for r in results["summary"]:
        assert r["body-test"]["steps"] > 0 and 0 < r["body-val"]["source_cm"]
    # the mirrored training set holds twice the poses, and each memoriser is scored on both held-out sets
    from nrdf_manifolds.labels.training_set import TrainingSet

    assert len(TrainingSet.load(tmp_path / "work" / "body-train-mirrored.npz").clean) == 2 * 24128
    m = results["memoriser"]
    assert all(
        -1 <= m[v][w]["median_cosine"] <= 1 and m[v][w]["median_rel"] >= 0 for v in ("plain", "mirrored") for w in ("body-val", "body-test")
    )
    text = capsys.readouterr().out
    assert "| mirrored s0 |" in text and "| mirrored |" in text
    assert json.loads(out.read_text())["results"]["summary"] == results["summary"]


def test_body_recipe_options_replace_and_remove_a_recipe_value():
    from benchmarks.common import option_value, with_option, without_options

    args = ["--epochs", "12", "--gradient-weight", "0.03", "--finetune-epochs", "4", "--norm", "l2"]
    assert with_option(args, "--gradient-weight", "0") == [
        "--epochs",
        "12",
        "--finetune-epochs",
        "4",
        "--norm",
        "l2",
        "--gradient-weight",
        "0",
    ]
    assert without_options(args) == ["--epochs", "12", "--gradient-weight", "0.03", "--norm", "l2"]
    assert with_option(["--norm", "l2"], "--seed", "2") == ["--norm", "l2", "--seed", "2"]
    assert option_value([*args, "--epochs", "6"], "--epochs") == "6"
    with pytest.raises(KeyError, match="--seed"):
        option_value(args, "--seed")


def test_recipe_variants_benchmark_trains_each_variant_and_scores_it(tmp_path, monkeypatch, capsys):
    from tools import build_priors

    tiny = {
        **build_priors.RECIPES["body"],
        "samples": 600,
        "val_samples": 200,
        "finetune_samples": 200,
        "train_args": [
            "--epochs",
            "2",
            "--finetune-epochs",
            "1",
            "--batch-size",
            "128",
            "--norm",
            "l2",
            "--gradient-weight",
            "0.03",
            "--gradient-fraction",
            "0.25",
            "--encoder-hidden",
            "8",
            "--encoder-out",
            "4",
            "--decoder",
            "16",
        ],
    }
    monkeypatch.setitem(build_priors.RECIPES, "body", tiny)
    out, work = tmp_path / "v.json", tmp_path / "work"
    results = _load("recipe_variants")["main"](
        [
            "--variants",
            "shipped",
            "weight-0",
            "--seeds",
            "0",
            "1",
            "--full-seeds",
            "0",
            "--samples",
            "200",
            "--work",
            str(work),
            "--out",
            str(out),
        ]
    )
    assert results["shipped"] == {"--gradient-weight": "0.03", "--epochs": "2"}
    variants = results["heldout_contents"]["variants"]
    assert list(variants) == ["shipped", "weight-0"]
    for v in variants.values():
        last = [r["last"] for r in v["seeds"].values()]
        assert len(last) == 2 and v["last_mean"] == pytest.approx(sum(last) / 2)
        assert all(len(r["curve"]) == 2 for r in v["seeds"].values())  # one validation point per epoch
    # each model was trained with its variant's setting and seed; the held-out-contents ones without a second stage
    from nrdf_manifolds.model.checkpoint import read_config

    trained = read_config(work / "cv-model-weight-0-s1")["provenance"]["training"]["settings"]
    assert (trained["gradient_weight"], trained["seed"], trained["finetune_epochs"]) == (0.0, 1, 0)
    shipped = read_config(work / "model-shipped-s0")["provenance"]["training"]["settings"]
    assert (shipped["gradient_weight"], shipped["finetune_epochs"]) == (0.03, 1)
    assert [r["model"] for r in results["summary"]] == ["shipped s0", "weight-0 s0"]
    assert all(r["body-test"]["steps"] > 0 and 0 <= r["body-val"]["clean_lifted"] <= 1 for r in results["summary"])
    text = capsys.readouterr().out
    assert "| shipped | the shipped recipe: --gradient-weight 0.03, --epochs 2 |" in text and "| weight-0 s0 |" in text
    assert json.loads(out.read_text())["results"]["summary"] == results["summary"]


def test_own_prior_benchmark_trains_each_variant_and_labels_the_default(tmp_path, monkeypatch, capsys):
    from nrdf_manifolds.model.checkpoint import read_config

    module = importlib.import_module("benchmarks.own_prior")
    net = ["--finetune-epochs", "1", "--batch-size", "128", "--encoder-hidden", "8", "--encoder-out", "4", "--decoder", "16"]
    tiny = {
        "default": lambda: net,
        "body": lambda: [*module.spelled_out("body"), *net, "--epochs", "1"],
        "hand": lambda: [*module.spelled_out("hand"), *net, "--epochs", "1"],
    }
    monkeypatch.setattr(module, "VARIANTS", tiny)
    work, out = tmp_path / "work", tmp_path / "own.json"
    results = module.main(["--samples", "600", "--sets", "3 body-train clips", "--seeds", "0", "1", "--work", str(work), "--out", str(out)])
    rows = results["rows"]
    assert [(r["set"], r["recipe"], r.get("seed")) for r in rows] == [
        ("shipped body prior", "body, 12 epochs", None),
        *(("3 body-train clips", variant, seed) for variant in ("default", "body", "hand") for seed in (0, 1)),
    ]
    assert all(r["chooses"] == "body" and r["clips"] == 3 and 0 < r["poses"] < 1000 for r in rows[1:])
    for r in rows:
        for where in ("body-test", "body-train"):
            assert r[where]["n"] == 500 and r[where]["source_cm"] > 0 and r[where]["clean_moved_median"] >= 0
    # each variant trained what it says: the default sized to 600 samples over a few hundred poses, the hand's heavier gradient term and no mix
    recorded = {v: read_config(work / f"3-body-train-clips-{v}")["provenance"]["training"]["settings"] for v in ("default", "body", "hand")}
    assert recorded["default"]["epochs"] == rows[1]["chosen"]["epochs"] == rows[1]["settings"]["epochs"] == 12
    assert (recorded["default"]["gradient_weight"], recorded["body"]["gradient_weight"], recorded["hand"]["gradient_weight"]) == (
        0.03,
        0.03,
        0.1,
    )
    assert (recorded["default"]["finetune_mix"], recorded["hand"]["finetune_mix"]) == (0.25, 0.0)
    assert read_config(work / "3-body-train-clips-body-s1")["provenance"]["training"]["settings"]["seed"] == 1
    text = capsys.readouterr().out
    # two seeds of the default, and their mean
    assert text.count("| the default: body, 12 epochs |") == 3 and "| shipped body prior (24,128 poses) | body, 12 epochs |" in text
    assert "| hand, spelled out (1 epochs) |" in text
    assert json.loads(out.read_text())["results"]["rows"] == json.loads(json.dumps(rows))


def test_field_gradient_saves_an_older_checkpoint_for_todays_reader(tmp_path):
    """``--levers``' recipe before the gradient term is the body prior of an older commit, whose
    config has no ``config_sha256``: saved again with it, today's reader loads the same model."""
    from nrdf_manifolds import NRDF
    from nrdf_manifolds.errors import CheckpointError
    from nrdf_manifolds.model.checkpoint import pretrained_folder

    module = importlib.import_module("benchmarks.field_gradient")
    shipped = pretrained_folder("body")
    older = json.loads((shipped / "config.json").read_text())
    del older["config_sha256"]
    (tmp_path / "as-shipped").mkdir()
    (tmp_path / "as-shipped" / "config.json").write_text(json.dumps(older))
    (tmp_path / "as-shipped" / "model.safetensors").write_bytes((shipped / "model.safetensors").read_bytes())
    with pytest.raises(CheckpointError, match="no config_sha256"):
        NRDF.load(tmp_path / "as-shipped")
    folder = module.save_older_checkpoint(tmp_path / "saved", (shipped / "model.safetensors").read_bytes(), older)
    x = torch.nn.functional.normalize(torch.randn(5, 20, 4, generator=torch.Generator().manual_seed(0)), dim=-1)
    with torch.no_grad():
        assert torch.equal(NRDF.load(folder)(x), NRDF.from_pretrained("body")(x))
