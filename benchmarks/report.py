"""Every generated number in the README and the docs, from the stored benchmark results: no number is typed twice.

One script writes all of it:

* the README's and the docs pages' tables, each between ``<!-- generated:NAME -->`` and
  ``<!-- /generated:NAME -->`` (:data:`SECTIONS`), rebuilt from ``benchmarks/results/*.json`` and the
  shipped priors' ``config.json``:

  * ``denoise``: ``project()`` with the library's defaults against Euclidean SGD + renormalisation
    on every held-out set (``benchmarks/denoise.py``'s summary);
  * ``priors``: the shipped priors' validation (``nrdf_manifolds/assets/priors/*/config.json``);
  * ``train``: the training options and ablations (``benchmarks/train.py``);
  * ``field-gradient``: the shipped priors' gradients in distribution, on held-out poses, and the
    training set's exact field as a reference (``benchmarks/field_gradient.py``);
  * ``mirror``: the body prior trained with and without the mirror images of its poses (``benchmarks/mirror.py``);
  * ``recipe-variants``: the body recipe with one setting changed, on held-out contents and in full (``benchmarks/recipe_variants.py``);
  * ``generate``: diverse pose generation, body (``benchmarks/generate.py``);
  * ``ik``: IK from partial joints, NRDF against the baselines (``benchmarks/ik.py``);
  * ``prop2-cosine`` / ``prop2-convergence``: Prop. 2 against the exact gradient (``benchmarks/prop2_vs_exact.py``);
  * ``scale``: nearest neighbours for millions of poses, per FAISS index type (``benchmarks/scale.py``);
  * ``stream``: training streamed from a sharded set against the in-memory ``.npz`` (``benchmarks/stream.py``);
  * ``throughput``: start-up, the first call, the network's cost per call and the projection against their
    references in the same run (``benchmarks/throughput.py``);
  * ``paper-table1`` / ``paper-table2``: the paper's Tables 1 and 2 (``benchmarks/reference/paper_tables.json``)
    next to ours, with the ranks of the rows both have (``denoise.json``, ``generate.json``);
* ``docs/results/<name>.md``: every table of every ``benchmarks/results/<name>.json``, with the
  command and the run record (commit, library versions, threads) that produced it;
* ``docs/cli.md``: the ``nrdf`` command's ``--help`` and every subcommand's, from the argparse parsers.

    python benchmarks/report.py            # rewrite the README and docs/ in place
    python benchmarks/report.py --check    # exit 1 if any of them is not what the results and parsers give
"""

from __future__ import annotations

import argparse
import io
import json
import os
import re
import sys
from contextlib import redirect_stdout
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

from nrdf_manifolds.files import atomic_path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PRIORS = ROOT / "nrdf_manifolds" / "assets" / "priors"
DOCS = ROOT / "docs"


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


def field_gradient_table(results: Path = RESULTS) -> str:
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
                ref = {"all data's field": "all the data", "all data's": "all the data", "training poses' field": "the training poses"}.get(ref, ref)
                rows.append(f"| {prior} | {where} | {field} | {ref} | {r['unit_share']:.0%} | {r['median_cosine']:.2f} | {r['median_rel']:.3f} |")
    n = data["settings"]["samples"]
    rows += ["", f"{int(n):,} Alg. 1 noisy poses per set; gradient columns at true distance >= 0.1 rad (the all-data distance)."]
    return "\n".join(rows)


def field_tradeoff_table(results: Path = RESULTS, prior: str = "body") -> str:
    """Per recipe of ``prior`` (the shipped one and the others measured by ``field_gradient.py
    --model``): the gradient's agreement in distribution and on each held-out set, the values'
    error there, and ``project()``'s steps and source joint error (``field_gradient.json``)."""
    data = json.loads((results / "field_gradient.json").read_text())
    models = {k: v for k, v in data["results"].items() if k == prior or k.startswith(f"{prior} (")}
    held = [w for w in models[prior]["agreement"] if w != "in distribution"]
    rows = [
        "| recipe | in distribution: median cosine | "
        + " | ".join(f"{w}: grad norm in [0.8, 1.25] / median cosine / median rel. error | {w}: `project()` steps / source error (cm)" for w in held) + " |",
        "|---|---|" + "---|---|" * len(held),
    ]
    for key, measured in models.items():
        name = "shipped" if key == prior else key[len(prior) + 2 : -1]
        own = measured["agreement"]["in distribution"]["prior vs training poses' field"]
        cells = []
        for w in held:
            r, t = measured["agreement"][w]["prior vs all data's field"], measured["denoising"][w]
            cells.append(f"{r['unit_share']:.0%} / {r['median_cosine']:.2f} / {r['median_rel']:.3f} | {t['steps']:.2f} / {t['source_cm']:.2f}")
        rows.append(f"| {name} | {own['median_cosine']:.2f} | " + " | ".join(cells) + " |")
    t = models[prior]["denoising"]
    rows += ["", f"`project()` with the library's defaults on {next(iter(t.values()))['n']} noisy poses per set; their inputs' source error: "
             + ", ".join(f"{w} {t[w]['noisy_source_cm']:.2f} cm" for w in held) + "."]
    return "\n".join(rows)


_BODY_MODELS_CAPTION = ("on noise around each held-out set, labelled against all the data, "
                       "|grad f| in [0.8, 1.25] / median cosine (true distance >= 0.1 rad) / median relative error; `project()` mean steps / "
                       "source joint error (cm); on the set's clean poses, median f (rad) / share with f > 0.05 rad.")


def _body_models(summary: List[Dict[str, Any]]) -> List[str]:
    """One row per body model of ``_body_recipe.summary_row``: gradient, error, ``project()`` and clean poses on body-val and body-test."""
    lines = ["| model | body-val: gradient | body-val: rel. error | body-val: steps / source cm | body-val: clean poses | body-test: gradient | body-test: rel. error | body-test: steps / source cm | body-test: clean poses |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in summary:
        cells = []
        for where in ("body-val", "body-test"):
            m = r[where]
            cells += [f"{m['unit_share']:.0%} / {m['median_cosine']:.2f}", f"{m['median_rel']:.3f}", f"{m['steps']:.2f} / {m['source_cm']:.2f}",
                      f"{m['clean_median']:.3f} / {m['clean_lifted']:.0%}"]
        lines.append(f"| {r['model']} | " + " | ".join(cells) + " |")
    return lines


def mirror_lines(results: Dict[str, Any]) -> List[str]:
    """The tables of ``benchmarks/mirror.py`` from its ``results`` (held-out contents; the full recipe per seed)."""
    h = results["heldout_contents"]
    lines = [
        f"Held-out contents ({', '.join(h['held_out'])}: {h['poses']['held_out']:,} poses out of body-train, trained on the other "
        f"{h['poses']['train']:,}, no second stage): median relative error on noise around them, labelled against all of body-train.",
        "",
        "| training poses | last epoch | best epoch |",
        "|---|---|---|",
        *(f"| {v} | {h[v]['last']:.3f} | {h[v]['best']:.3f} |" for v in ("plain", "mirrored")),
        "",
        "The full body recipe (unmirrored: the shipped recipe), per seed: " + _BODY_MODELS_CAPTION,
        "",
        *_body_models(results["summary"]),
    ]
    m = results.get("memoriser")
    if m:
        lines += ["", "The exact distance field of each set of training poses (a memoriser) against all the data's, on the same noise: "
                  "median cosine (true distance >= 0.1 rad) / median relative error.", "",
                  "| training poses | body-val | body-test |", "|---|---|---|",
                  *(f"| {v} | " + " | ".join(f"{m[v][w]['median_cosine']:.2f} / {m[v][w]['median_rel']:.3f}" for w in ("body-val", "body-test")) + " |"
                    for v in ("plain", "mirrored"))]
    return lines


def mirror_table(results: Path = RESULTS) -> str:
    """Mirroring the body training poses (``mirror.json``)."""
    return "\n".join(mirror_lines(json.loads((results / "mirror.json").read_text())["results"]))


def recipe_variants_lines(results: Dict[str, Any]) -> List[str]:
    """The tables of ``benchmarks/recipe_variants.py`` from its ``results`` (held-out contents per variant; the full recipe)."""
    h = results["heldout_contents"]
    variants = h["variants"]
    seeds = list(next(iter(variants.values()))["seeds"])
    return [
        f"Held-out contents ({', '.join(h['held_out'])}: {h['poses']['held_out']:,} poses out of body-train, trained on the other "
        f"{h['poses']['train']:,}, no second stage): median relative error on noise around them, labelled against all of body-train, "
        f"at the last epoch per seed, and the mean over seeds of the last and the best epoch's.",
        "",
        "| variant | change | " + " | ".join(f"last epoch, seed {s}" for s in seeds) + " | mean, last epoch | mean, best epoch |",
        "|---|---|" + "---|" * (len(seeds) + 2),
        *(f"| {name} | {results['variants'][name]} | " + " | ".join(f"{v['seeds'][s]['last']:.3f}" for s in seeds)
          + f" | {v['last_mean']:.3f} | {v['best_mean']:.3f} |" for name, v in variants.items()),
        "",
        "The full body recipe of each variant: " + _BODY_MODELS_CAPTION,
        "",
        *_body_models(results["summary"]),
    ]


def recipe_variants_table(results: Path = RESULTS) -> str:
    """Variants of the body recipe (``recipe_variants.json``)."""
    return "\n".join(recipe_variants_lines(json.loads((results / "recipe_variants.json").read_text())["results"]))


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


def prop2_cosine_table(results: Path = RESULTS) -> str:
    """Cosine between the Prop. 2 direction and the exact Riemannian gradient per rotation angle (``prop2_vs_exact.json``)."""
    data = json.loads((results / "prop2_vs_exact.json").read_text())
    rows = ["| rotation angle (deg) | cos(prop2, exact) min | mean | literal formula at w<0: min |", "|---|---|---|---|"]
    for r in data["cosine"]:
        rows.append(f"| {r['bin']} | {r['min']:.3f} | {r['mean']:.3f} | {r['literal_w<0_min']:.3f} |")
    return "\n".join(rows)


def prop2_convergence_table(results: Path = RESULTS) -> str:
    """RiemannianSGD steps to the target with each gradient variant (``prop2_vs_exact.json``)."""
    data = json.loads((results / "prop2_vs_exact.json").read_text())
    s = data["settings"]
    by = {(r["max_deg"], r["rgrad"]): r for r in data["convergence"]}

    def cell(r):
        out = f"{r['median_steps']} ({r['reached']}/{r['trials']} reached"
        if r["reached"] < r["trials"]:
            out += f" in {s['max_steps']}; median final dist² {r['median_final_loss']:.2g}"
        return out + ")"

    rows = [f"| rotations within (deg) | RiemannianSGD steps to dist² < {s['tol']:g}, exact | prop2 |", "|---|---|---|"]
    for deg in sorted({d for d, _ in by}):
        rows.append(f"| {deg} | {cell(by[(deg, 'exact')])} | {cell(by[(deg, 'prop2')])} |")
    return "\n".join(rows)


def scale_table(results: Path = RESULTS, candidates: int = 1000) -> str:
    """PoseIndex per database size and preset at ``candidates`` and the presets' nprobe (``scale.json``):
    recall@1, queries/s, speed-up, memory, the cost exponent between the two largest databases; then
    recall@1 at the largest database for every nprobe measured."""
    from nrdf_manifolds.labels.knn import INDEX_PRESETS

    data = json.loads((results / "scale.json").read_text())
    exhaustive = {r["N"]: r["qps"] for r in data["exhaustive"]}
    fits = {(f["preset"], f["nprobe"]): f for f in data["fits"] if f["candidates"] == candidates}
    rows = ["| index (`settings=`) | nprobe | N | build (s) | memory / raw keys | recall@1 | q/s | speed-up over exhaustive | pruned re-rank gain | cost exponent |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for r in data["runs"]:
        preset = INDEX_PRESETS.get(r["preset"])
        if r["candidates"] != candidates or r["nprobe"] != (preset.nprobe if preset and r["nprobe"] else None):
            continue
        f = fits[r["preset"], r["nprobe"]]
        exponent = f"{f['exponent']:.2f}" if r["N"] == f["N"] and f["exponent"] is not None else ""
        rows.append(f"| {r['factory']} (`{r['preset']}`) | {r['nprobe'] or '-'} | {r['N']:,} | {r['build_s']:.1f} | {r['memory_ratio']:.2f}x "
                    f"| {r['recall']:.4f} | {r['qps']:.0f} | {r['speedup']:.0f}x | {r['pruning_gain']:.2f}x | {exponent} |")
    top = max(exhaustive)
    probes = sorted({r["nprobe"] for r in data["runs"] if r["nprobe"]})
    ivf = [p for p in dict.fromkeys(r["preset"] for r in data["runs"] if r["nprobe"])]
    rows += ["", f"| N = {top:,}, recall@1 / speed-up at nprobe | " + " | ".join(str(n) for n in probes) + " |",
             "|---|" + "---|" * len(probes)]
    by = {(r["preset"], r["nprobe"]): r for r in data["runs"] if r["N"] == top and r["candidates"] == candidates}
    for p in ivf:
        rows.append(f"| `{p}` | " + " | ".join(f"{by[p, n]['recall']:.4f} / {by[p, n]['speedup']:.0f}x" for n in probes) + " |")
    ex = ", ".join(f"{q:.3g} q/s at {n:,}" for n, q in exhaustive.items())
    rows += ["", f"{data['queries']} Alg. 1 queries, {candidates} candidates, L2, one thread; the exhaustive search: {ex}; "
             "pruned re-rank gain: queries/s against the same query with every candidate evaluated exactly (`prune=False`, the same results)."]
    return "\n".join(rows)


def stream_table(results: Path = RESULTS) -> str:
    """Streamed (sharded) against in-memory (.npz) training (``stream.json``): peak RSS and
    samples/s per set size, and the peak RSS extrapolated to 10M samples."""
    data = json.loads((results / "stream.json").read_text())
    mib = 2**20
    rows = ["| samples | layout | on disk (MiB) | peak RSS (MiB) | samples/s | reader alone (rows/s) |", "|---|---|---|---|---|---|"]
    for r in data["rows"]:
        reader = f"{r['reader_rows_per_second']:,.0f}" if "reader_rows_per_second" in r else "-"
        rows.append(f"| {r['samples']:,} | {'sharded (streamed)' if r['layout'] == 'sharded' else '.npz (in memory)'} | {r['disk_bytes'] / mib:.0f} "
                    f"| {r['peak_rss'] / mib:.0f} | {r['samples_per_second']:,.0f} | {reader} |")
    floor = min(r["floor_rss"] for r in data["rows"])
    rows += ["", "| layout | peak RSS per sample (bytes, fitted) | peak RSS at 10M samples (MiB, extrapolated) |", "|---|---|---|"]
    for layout, f in data["fit"].items():
        if f:
            rows.append(f"| {layout} | {f['bytes_per_sample']:.1f} | {f['peak_rss_at_10M'] / mib:,.0f} |")
    measured = data["target"].get("met_measured")
    if measured is not None:
        rows += ["", f"Measured at {max(r['samples'] for r in data['rows']):,} samples, streamed: peak RSS "
                 f"{max(r['peak_rss'] for r in data['rows'] if r['layout'] == 'sharded' and r['samples'] >= data['target']['samples']) / mib:,.0f} MiB, "
                 f"{'under' if measured else 'over'} the {data['target']['peak_rss_bytes'] / 2**30:.0f} GiB target."]
    s = data["settings"]
    rows += ["", f"{data['base']['samples']:,} real labelled samples repeated to each size; default network, batch {s['batch_size']}, "
             f"{s['threads']} thread(s), {s['epochs']} epoch(s); the training process's peak RSS (VmHWM), of which {floor / mib:.0f} MiB "
             "after importing torch and the library."]
    return "\n".join(rows)


#: What each target of ``benchmarks/throughput.py`` compares, for the table.
THROUGHPUT_TARGETS = {
    "help_vs_import_torch": "`nrdf --help` and every `nrdf CMD --help` (the slowest) / `import torch`",
    "import_vs_torch_geoopt": "`import nrdf_manifolds`, `from nrdf_manifolds import NRDF, project` (the slower) / `import torch, geoopt`",
    "first_vs_second_call": "first `project()` of a fresh interpreter / the second",
    "batch1_vs_batch256": "one forward+backward at batch 1 / at batch 256",
    "batch256_vs_roofline": "forward+backward at batch 256 / its FLOPs at the 1024 matmul's rate",
    "projection_wall_vs_pose_steps": "`project()` on noisy body-test poses / its pose-steps at the bare rate",
    "projection_p99_steps": "`project()`: 99th percentile of the steps (noisy body-test poses)",
}


def throughput_table(results: Path = RESULTS) -> str:
    """Start-up, first call, per-call cost, roofline and the projection against its pose-steps
    (``throughput.json``): each target of ``benchmarks/throughput.py`` with the ratio measured."""
    data = json.loads((results / "throughput.json").read_text())
    r, s = data["results"], data["settings"]
    rows = ["| ratio (one run) | measured | target | |", "|---|---|---|---|"]
    for key, c in r["checks"].items():
        sign = ">=" if key == "batch256_vs_roofline" else "<="
        rows.append(f"| {THROUGHPUT_TARGETS.get(key, key)} | {c['measured']:.3g} | {sign} {c['target']:g} | {_ok(c['met'])} |")
    calls = {row["batch"]: row for row in r["per_call"]}
    o, p, f = r["roofline"], r["projection"], r["first_call"]
    torch_s = next(row["s"] for row in r["startup"] if row["command"] == "python -c 'import torch'")
    help_s = next(row["s"] for row in r["startup"] if row["command"] == "nrdf --help")
    rows += [
        "",
        f"{s['threads']} torch thread(s), the shipped body prior; each timing the fastest of interleaved rounds (medians in the JSON). "
        f"`import torch` {torch_s:.2f} s, `nrdf --help` {help_s:.2f} s; first `project()` {f['first_s']:.2f} s, the second {f['second_s']:.2f} s. "
        "Forward+backward: " + ", ".join(f"batch {b} {row['ms_per_call']:.2f} ms" for b, row in calls.items()) + "; "
        f"batch 256 runs {o['poses_per_s']:,.0f} poses/s ({o['network_gflops']:.1f} GFLOP/s of {o['network_mflop_per_pose']:.2f} MFLOP per pose; "
        f"a 1024 matmul {o['peak_matmul_gflops']:.1f} GFLOP/s). `project()` on {p['poses']} noisy body-test poses: {p['wall_s']:.3f} s for "
        f"{p['pose_evaluations']} pose evaluations in {p['iterations']} iterations (their time at the bare rate: {p['pose_steps_at_bare_rate_s']:.3f} s); "
        f"source joint error {p['source_error_cm_noisy']:.2f} cm noisy, {p['source_error_cm_projected']:.2f} cm projected; steps on "
        f"{p['tail_poses']:,} poses: median {p['steps_median']:g}, p90 {p['steps_p90']:g}, p99 {p['steps_p99']:.1f}, max {p['steps_max']:g}.",
    ]
    bound = [row for row in r["bound"] if row["method"] == "RDFGrad, the defaults"]
    if bound:
        rows += ["", "With every pose moving (" + f"{s['steps']} steps" + "), `project()` with the defaults runs at " + ", ".join(
            f"{row['ratio']:.2f} (batch {row['batch']})" for row in bound) + " of a bare forward+backward pass of the prior on the same batch."]
    return "\n".join(rows)


def labelling_table(results: Path = RESULTS) -> str:
    """The training-set builder's labelling rate (``labelling.json``) per database size, index
    preset and process count, and the hours 10M samples would take at that rate."""
    data = json.loads((results / "labelling.json").read_text())
    s = data["settings"]
    rows = ["| database poses | index | processes x threads | samples | index built, first chunk labelled (s) | samples/s after it | 10M samples (h) |",
            "|---|---|---|---|---|---|---|"]
    for r in data["rows"]:
        rows.append(f"| {r['N']:,} | {r['preset']} | {r['processes']}x{r.get('threads', 1)} | {r.get('samples', s['samples']):,} | {r['first_chunk_s']:.0f} "
                    f"| {r['samples_per_s']:,.0f} | {r['hours_for_10M']:.1f} |")
    long = [r for r in data["rows"] if r.get("long")]
    rows += ["", f"Alg. 1 samples in chunks of {s['chunk']:,}, L2 labels, {s['candidates']} candidates re-ranked "
             "exactly (`nrdf make-training-set --index`, under torchrun for 2 processes; threads: `OMP_NUM_THREADS`)."
             + "".join(f" The {r['samples']:,}-sample run took {r['wall_s'] / 60:.1f} minutes in all." for r in long)]
    return "\n".join(rows)


PAPER = ROOT / "benchmarks" / "reference" / "paper_tables.json"
#: Our row standing for each row of the paper's Table 1 (``denoise.json``, re-centred tables).
TABLE1_ROWS = {
    "Pose-NDF": "Pose-NDF-style: posendf-sampler field, SGD + renorm lr=1",
    "GFPose-Q": "GFPose-Q",
    "Gradient prediction w/o time": "gradient prediction w/o time",
    "FM-Dis (w/o time)": "ablation fm-sampler, project() defaults",
    "FM-Grad (w/ time)": "FM-Grad (w/ time)",
    "NRDF (alpha = 1)": "paper (Eq. 8, a=1, prop2)",
}
#: Our row standing for each row of the paper's Table 2 (``generate.json``).
TABLE2_ROWS = {
    "GMM": "GMM", "VPoser": "VAE", "GAN-S": "GAN-S", "Pose-NDF": "Pose-NDF-style (init uniform)", "GFPose-A": "GFPose-A",
    "GFPose-Q": "GFPose-Q", "FM-Dis": None, "NRDF (alpha = 0.01)": "NRDF (init data)",
}


def _ranks(values: Dict[str, Optional[float]], higher_better: bool = False) -> Dict[str, int]:
    present = sorted((v, k) for k, v in values.items() if v is not None and v == v)
    if higher_better:
        present = present[::-1]
    return {k: i + 1 for i, (_, k) in enumerate(present)}


def _concordance(a: Dict[str, int], b: Dict[str, int]) -> str:
    keys = [k for k in a if k in b]
    pairs = [(i, j) for n, i in enumerate(keys) for j in keys[n + 1:]]
    same = sum((a[i] - a[j]) * (b[i] - b[j]) > 0 for i, j in pairs)
    return f"{same} of {len(pairs)} pairs in the same order"


def _side_by_side(paper: Dict[str, Dict[str, Any]], ours: Dict[str, Dict[str, Any]], metrics: List[tuple]) -> List[str]:
    """Rows ``method | ours-row | (paper, ours, ranks) per metric``, then each metric's concordance."""
    head = "| paper's row | our row |" + "".join(f" {label}: paper | ours | rank paper / ours |" for _, _, label, _ in metrics)
    out = [head, "|---|---|" + "---|---|---|" * len(metrics)]
    ranks = {}
    for key, ours_key, label, higher in metrics:
        both = [m for m in paper if paper[m].get(key) is not None and ours.get(m, {}).get(ours_key) is not None]
        ranks[label] = (_ranks({m: paper[m][key] for m in both}, higher), _ranks({m: ours[m][ours_key] for m in both}, higher))
    for m in paper:
        cells = [m, ours.get(m, {}).get("_row") or "n/a"]
        for key, ours_key, label, _ in metrics:
            pv, ov = paper[m].get(key), ours.get(m, {}).get(ours_key)
            rp, ro = ranks[label][0].get(m), ranks[label][1].get(m)
            cells += ["-" if pv is None else f"{pv:.4g}", "-" if ov is None or ov != ov else f"{ov:.4g}",
                      f"{rp} / {ro}" if rp and ro else "-"]
        out.append("| " + " | ".join(cells) + " |")
    out += [""] + [f"- {label}: {_concordance(*ranks[label])} (rows with both numbers)." for _, _, label, _ in metrics]
    return out


def paper_table1(results: Path = RESULTS, set_name: str = "body-test") -> str:
    """The paper's Table 1 next to ours (``denoise.json``, ``set_name``'s re-centred table)."""
    paper = json.loads(PAPER.read_text())["table1"]["rows"]
    data = json.loads((results / "denoise.json").read_text())
    rows = {r["name"]: r for r in data["tables"][set_name]["recentred"]}
    ours = {}
    for m, name in TABLE1_ROWS.items():
        if name in rows:
            r = rows[name]
            ours[m] = {"_row": name, "steps": r["steps_mean"], "m2m_cm": r["position_cm"], "source_cm": r["source_position_cm"]}
    out = _side_by_side(paper, ours, [("steps", "steps", "steps", False), ("m2m_cm", "m2m_cm", "m2m (cm)", False)])
    out += ["", f"Ours: {set_name}'s re-centred table; m2m = joint error against the nearest training pose of each noisy input (cm), as in the "
            "paper. The paper's Delta q + m2m column has no counterpart here; the error to the source pose is in the full table."]
    return "\n".join(out)


def paper_table2(results: Path = RESULTS, body: str = "body") -> str:
    """The paper's Table 2 next to ours (``generate.json``, ``body``)."""
    paper = json.loads(PAPER.read_text())["table2"]["rows"]
    summary = json.loads((results / "generate.json").read_text())["results"][body]["summary"]
    ours = {}
    for m, name in TABLE2_ROWS.items():
        if name and name in summary:
            s = summary[name]
            ours[m] = {"_row": name, "fid": s["fid"]["mean"] if s["fid"] else None, "apd_cm": s["apd"]["mean"], "dnn": s["dnn"]["mean"]}
    out = _side_by_side(paper, ours, [("fid", "fid", "FID", False), ("apd_cm", "apd_cm", "APD (cm)", True), ("dnn", "dnn", "dNN (rad)", False)])
    out += ["", f"Ours: `generate.json`, {body}; FID in m^2 against the held-out set (the paper's against AMASS). Ranks: FID and dNN lower is better, "
            "APD higher is more diverse (the paper reads a very high APD with a high FID as unrealistic, not as better)."]
    return "\n".join(out)


#: The paper's Table 4 rows and ours (``fit.json``'s keypoint table).
TABLE4_ROWS = {"SMPLer-X": "initial prediction", "+ No prior": "no prior", "+ VPoser": "VAE (latent)", "+ Pose-NDF": "Pose-NDF-style",
               "+ FM-Dis": "FM-Dis", "+ NRDF": "NRDF (penalty)"}


def fit_table(results: Path = RESULTS) -> str:
    """The fitting benchmark's tables (``fit.json``: 2-D keypoints and motion denoising per set)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from fit import render as render_fit  # the benchmark owns its tables' layout

    return render_fit(json.loads((results / "fit.json").read_text())["results"])


def fit_sweep_table(results: Path = RESULTS) -> str:
    """The fit's weights on body-val (``fit_sweep.json``), which chose :data:`~nrdf_manifolds.tasks.fit.DEFAULT_FIT`."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from fit import render_sweep

    return render_sweep(json.loads((results / "fit_sweep.json").read_text())["results"])


def paper_table4(results: Path = RESULTS, set_name: str = "body-test") -> str:
    """The paper's Table 4 next to ours (``fit.json``, ``set_name``'s keypoint table; PA-MPJPE in mm)."""
    paper = json.loads(PAPER.read_text())["table4"]["rows"]
    rows = {r["name"]: r["summary"] for r in json.loads((results / "fit.json").read_text())["results"]["keypoints"][set_name]}
    ours = {}
    for m, name in TABLE4_ROWS.items():
        if name in rows:
            ours[m] = {"_row": name, "pa_mpjpe_mm": 10 * rows[name]["pa_mpjpe_cm"]["mean"], "pck50": 100 * rows[name]["pck"]["mean"]}
    out = _side_by_side(paper, ours, [("pa_mpjpe_mm", "pa_mpjpe_mm", "PA-MPJPE (mm)", False), ("pck50", "pck50", "PCK@50 mm (%)", True)])
    out += ["", f"Ours: `fit.json`, {set_name}: held-out Bandai Namco motion through random cameras with synthetic detector noise and a "
            "corrupted prediction (benchmarks/fit.py); the paper's: 3DPW with SMPLer-X predictions and real detections. Only the ranks compare."]
    return "\n".join(out)


SECTIONS: Dict[str, Callable[[], str]] = {
    "denoise": denoise_table, "priors": priors_table, "train": train_table, "field-gradient": field_gradient_table, "field-tradeoff": field_tradeoff_table, "mirror": mirror_table, "recipe-variants": recipe_variants_table, "generate": generate_table, "ik": ik_table,
    "prop2-cosine": prop2_cosine_table, "prop2-convergence": prop2_convergence_table, "scale": scale_table,
    "stream": stream_table, "throughput": throughput_table, "labelling": labelling_table, "paper-table1": paper_table1, "paper-table2": paper_table2,
    "fit": fit_table, "fit-sweep": fit_sweep_table, "paper-table4": paper_table4,
}
#: The sections the README must have (the docs pages may hold any of :data:`SECTIONS`).
README_SECTIONS = ("denoise",)


def render(text: str, required=tuple(SECTIONS), where: str = "README") -> str:
    """``text`` with every generated section it has rebuilt; a ``required`` one that is missing is an error."""
    for name, make in SECTIONS.items():
        pattern = re.compile(rf"(<!-- generated:{re.escape(name)} -->\n)(?:.*?\n)?(<!-- /generated:{re.escape(name)} -->)", re.S)
        if not pattern.search(text):
            if name in required:
                raise SystemExit(f"{where} has no generated:{name} section")
            continue
        text = pattern.sub(lambda m: m.group(1) + make() + "\n" + m.group(2), text)
    return text


# ---------------------------------------------------------------------------------------------
# docs/results/<name>.md: every table of every results JSON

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


# ---------------------------------------------------------------------------------------------
# docs/cli.md: the argparse help of every command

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
    if args.check:
        bad = [p for p, new in targets.items() if not p.is_file() or p.read_text() != new] + stale
        for p in bad:
            print(f"{p} differs from the stored results or parsers; run python benchmarks/report.py", file=sys.stderr)
        return 1 if bad else 0
    for path, new in targets.items():
        if not path.is_file() or path.read_text() != new:
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                tmp.write_text(new)
    for p in stale:
        p.unlink()
    return 0


# ---------------------------------------------------------------------------------------------
# Sections of docs/deviations.md: where the library departs from the paper, measured. One block, to be folded
# into the per-benchmark layout modules; each function reads one results JSON, as the tables above do.

_DEFAULTS_ROW, _SGD_ROW, _PAPER_ROW = "project() defaults", "Euclidean SGD + renorm lr=1 (Pose-NDF)", "paper (Eq. 8, a=1, prop2)"


def _denoise_rows(data: Dict[str, Any], set_name: str, frame: str) -> Dict[str, Dict[str, Any]]:
    """``denoise.json``'s rows of one held-out set in one frame (``"recentred"`` or ``"raw"``), by name."""
    return {r["name"]: r for r in data["tables"].get(set_name, {}).get(frame, [])}


def paper_literal_table(results: Path = RESULTS) -> str:
    """The paper's Table 1 settings (Eq. 8, alpha 1, Prop. 2, its stopping rule) on the file's own rotations and
    re-centred, against Pose-NDF's projection and the noisy input (``denoise.json``); the step ratio of the
    library's defaults and the cost of one step (``throughput.json``)."""
    data = json.loads((results / "denoise.json").read_text())
    rows = [
        "| held-out set | paper's settings on the file's rotations: steps | source joint error | paper's settings, re-centred: steps | source joint error | SGD + renorm: steps | source joint error | noisy input: source joint error |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s in data["summary"].items():
        raw, centred = _denoise_rows(data, name, "raw"), _denoise_rows(data, name, "recentred")
        lit, pap, sgd = raw.get(_PAPER_ROW), centred[_PAPER_ROW], centred[_SGD_ROW]
        lit_cells = f"{lit['steps_mean']:.1f} | {lit['source_position_cm']:.2f} cm" if lit else "- | -"
        rows.append(
            f"| {name} ({s['prior']}) | {lit_cells} | {pap['steps_mean']:.1f} | {pap['source_position_cm']:.2f} cm | "
            f"{sgd['steps_mean']:.1f} | {sgd['source_position_cm']:.2f} cm | {s['noisy_source_cm']:.2f} cm |"
        )
    ratios = [s["ratio"] for s in data["summary"].values() if s["ratio"] is not None]
    n = next(iter(data["summary"].values()))["n"]
    rows += ["", f"{n} Alg. 1-noisy poses per set, at most {data['default_settings']['max_steps']} steps (-: a set measured re-centred only); SGD + renorm: Pose-NDF's "
             f"projection (Euclidean SGD at lr 1, then renormalisation), the library's stopping rule. `project()` with the "
             f"defaults takes {min(ratios):.1f}-{max(ratios):.1f}x fewer steps than SGD + renorm (the Denoising table)."]
    tp = json.loads((results / "throughput.json").read_text())["results"].get("bound") or []
    by = {(b["batch"], b["method"]): b for b in tp}
    batch = min((b for b, _ in by), default=None)
    ours, theirs = by.get((batch, "RDFGrad, the defaults")), by.get((batch, "Euclidean SGD + renorm"))
    if ours and theirs:
        rows[-1] += (f" One step costs about the same in both (`benchmarks/throughput.py`, batch {batch}: "
                     f"{ours['pose_steps_per_s']:,.0f} pose-steps/s against {theirs['pose_steps_per_s']:,.0f}), so the step ratio is the speed ratio.")
    return "\n".join(rows)


def recentring_table(results: Path = RESULTS) -> str:
    """RDFGrad with each gradient variant on re-centred rotations and on the file's own (``denoise.json``, the sets with both frames)."""
    data = json.loads((results / "denoise.json").read_text())
    methods = [("the defaults (exact gradient, Polyak step)", "RDFGrad lr=1 exact Polyak"),
               ("Prop. 2, Polyak step", "RDFGrad lr=1 prop2 Polyak"), ("Prop. 2, Eq. 8", "RDFGrad lr=1 prop2 Eq. 8")]
    rows = ["| held-out set | RDFGrad, lr 1 | re-centred: steps | source joint error | file's rotations: steps | source joint error |",
            "|---|---|---|---|---|---|"]
    for name in data["summary"]:
        centred, raw = _denoise_rows(data, name, "recentred"), _denoise_rows(data, name, "raw")
        if not raw:
            continue
        for label, key in methods:
            a, b = centred[key], raw[key]
            rows.append(f"| {name} | {label} | {a['steps_mean']:.1f} | {a['source_position_cm']:.2f} cm | {b['steps_mean']:.1f} | {b['source_position_cm']:.2f} cm |")
    return "\n".join(rows)


def label_norm_table(results: Path = RESULTS) -> str:
    """RDFGrad on the exact distance field of the training poses, per label norm and step rule (``denoise.json``)."""
    data = json.loads((results / "denoise.json").read_text())
    cap = data["default_settings"]["max_steps"]
    rows = [f"| held-out set | label norm | Eq. 8, lr 1: steps | stopped within {cap} | Polyak step: steps | stopped within {cap} |",
            "|---|---|---|---|---|---|"]
    for name in data["summary"]:
        centred = _denoise_rows(data, name, "recentred")
        for norm in ("l2", "l1", "mean"):
            eq8, pol = centred.get(f"exact field {norm}, RDFGrad Eq. 8 lr=1"), centred.get(f"exact field {norm}, RDFGrad Polyak")
            if eq8 and pol:
                rows.append(f"| {name} | {norm} | {eq8['steps_mean']:.1f} | {eq8['converged']:.0%} | {pol['steps_mean']:.1f} | {pol['converged']:.0%} |")
    return "\n".join(rows)


def prop2_solvers_table(results: Path = RESULTS) -> str:
    """Every geoopt and pymanopt solver with the exact gradient and with Prop. 2, per cost and start spread (``prop2_vs_exact.json``)."""
    data = json.loads((results / "prop2_vs_exact.json").read_text())
    s = data["settings"]
    by = {(r["cost"], r["max_deg"], r["solver"], r["variant"]): r for r in data["solvers"]}

    def cell(r: Dict[str, Any]) -> str:
        out = f"{r['median_steps']} ({r['reached']}/{r['trials']}"
        if r["reached"] < r["trials"]:
            out += f"; largest final dist {r['max_final_dist']:.2g}"
        return out + ")"

    rows = [f"| cost | rotations within (deg) | solver | exact gradient: median steps (reached dist < {s['solver_tol']:g}) | Prop. 2 |",
            "|---|---|---|---|---|"]
    for cost, deg, solver, variant in by:
        if variant == "exact" and (cost, deg, solver, "prop2") in by:
            rows.append(f"| {cost} | {deg} | {solver} | {cell(by[(cost, deg, solver, 'exact')])} | {cell(by[(cost, deg, solver, 'prop2')])} |")
    rows += ["", f"K = {s['joints']} joints, {s['solver_trials']} random problems per row, at most {s['max_steps']} steps; "
             f"dist2: the squared distance to a random target; karcher: the Karcher cost of {s['karcher_poses']} poses."]
    return "\n".join(rows)


def _span(values: List[float], fmt: str) -> str:
    """``a-b`` (or ``a`` when they round alike) of ``values`` formatted with ``fmt``."""
    lo, hi = format(min(values), fmt), format(max(values), fmt)
    return lo if lo == hi else f"{lo}-{hi}"


def field_gradient_findings(results: Path = RESULTS) -> str:
    """What the field-gradient table says about the body and hand priors (``field_gradient.json``)."""
    r = json.loads((results / "field_gradient.json").read_text())["results"]

    def cos(prior: str, where: str, name: str) -> float:
        return r[prior]["agreement"][where][name]["median_cosine"]

    own, away, alld, mem = ("prior vs training poses' field", "training poses' exact field 0.1 rad away vs training poses' field",
                            "prior vs all data's field", "training poses' exact field vs all data's")
    body_held = [w for w in r["body"]["agreement"] if w != "in distribution"]
    hand_held = [w for w in r["hand"]["agreement"] if w != "in distribution"]
    return "\n".join([
        f"- **The exact field is smooth where it is measured.** Its gradient 0.1 rad away agrees with its gradient at the pose "
        f"to a median cosine of {cos('body', 'in distribution', away):.2f} on the body and {cos('hand', 'in distribution', away):.2f} on the hand, "
        f"so a smooth network could follow it: the body's {cos('body', body_held[0], alld):.2f} on {body_held[0]} is the fit, not a rough target.",
        f"- **The body prior fits its own training poses' field no better than the held-out one** ({cos('body', 'in distribution', own):.2f} "
        f"in distribution, {cos('body', body_held[0], alld):.2f} on {body_held[0]}), while the hand prior fits its own at "
        f"{cos('hand', 'in distribution', own):.2f}.",
        "- **Held-out poses cap what the training poses can teach.** The memoriser (the training poses' exact field) scores "
        + " and ".join(f"{cos('body', w, mem):.2f} on {w}" for w in body_held)
        + " against all the data's field (the hand's " + ", ".join(f"{cos('hand', w, mem):.2f}" for w in hand_held) + "), where the shipped "
        "body prior scores " + " and ".join(f"{cos('body', w, alld):.2f}" for w in body_held)
        + ": near a held-out pose the exact direction points at a pose no training sample shows.",
    ])


def field_tradeoff_findings(results: Path = RESULTS, prior: str = "body", other: str = "body-test") -> str:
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


def knn_keys_table(results: Path = RESULTS) -> str:
    """Recall@1 and speed-up over the exhaustive search of FAISS with q q^T keys and with raw quaternions (``knn.json``)."""
    data = json.loads((results / "knn.json").read_text())
    by = {(r["database"], r["N"], r["metric"], r["candidates"], r["features"]): r for r in data["runs"]}
    rows = ["| database (poses) | norm | candidates re-ranked | q qᵀ keys: recall@1 / speed-up | raw-quaternion keys: recall@1 / speed-up |",
            "|---|---|---|---|---|"]
    for db, n, metric, cand, feats in by:
        if feats == "qqT" and (db, n, metric, cand, "raw") in by:
            a, b = by[(db, n, metric, cand, "qqT")], by[(db, n, metric, cand, "raw")]
            rows.append(f"| {db} ({n:,}) | {metric} | {cand} | {a['recall@1']:.4f} / {a['speedup']:.0f}x | {b['recall@1']:.4f} / {b['speedup']:.0f}x |")
    s = data["settings"]
    checked = sorted({r["recall_queries"] for r in data["runs"]}, reverse=True)
    rows += ["", f"{s['queries']:,} Alg. 1 queries (recall@1 checked against the exhaustive exact search on "
             + " / ".join(f"{c:,}" for c in checked) + " of them, the smaller database first); speed-up: queries per second over the exhaustive search's, one thread."]
    return "\n".join(rows)


def recentring_angles_table(sets=("body-train", "hand-train")) -> str:
    """Per shipped training set, the joints' median rotation angle in the file's frame and re-centred (the pose sets
    in ``nrdf_manifolds/assets``, as :meth:`~nrdf_manifolds.data.PoseSet.angle_report` prints them)."""
    from nrdf_manifolds.data.poseset import PoseSet, angle_percentiles

    rows = ["| pose set | joints | joints with a median rotation over 90°: file's rotations | re-centred | largest median rotation (deg): file's rotations | that joint re-centred | largest re-centred |",
            "|---|---|---|---|---|---|---|"]
    for name in sets:
        ps = PoseSet.from_asset(name)
        raw, stored = angle_percentiles(ps.local_quaternions())[:, 0], angle_percentiles(ps.quaternions)[:, 0]
        j = int(raw.argmax())
        rows.append(f"| {name} | {ps.num_joints} | {int((raw > 90).sum())} | {int((stored > 90).sum())} | {raw[j]:.0f} ({ps.joint_names[j]}) | "
                    f"{stored[j]:.0f} | {stored.max():.0f} |")
    rows += ["", "The shipped pose sets' median rotation angle per joint, in the BVH rest frame and relative to the joint's Karcher mean "
             "(`nrdf prepare --recenter` prints every joint's percentiles)."]
    return "\n".join(rows)


SECTIONS.update({
    "paper-literal": paper_literal_table, "recentring": recentring_table, "label-norm": label_norm_table, "prop2-solvers": prop2_solvers_table,
    "field-gradient-findings": field_gradient_findings, "field-tradeoff-findings": field_tradeoff_findings, "knn-keys": knn_keys_table, "recentring-angles": recentring_angles_table,
})

# ---------------------------------------------------------------------------------------------


if __name__ == "__main__":
    sys.exit(main())
