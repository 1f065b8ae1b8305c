"""PoseIndex at scale: build time, index memory, queries/s and recall@1 of each FAISS index type, up to millions of poses.

Databases: the shipped body training set (``PoseSet.from_asset("body-train")``, 24,128 re-centred
poses of 20 joints) plus Alg. 1 perturbations of it (sigma ``--copy-sigma`` = 0.1, so they stay
pose-like): ``--scales`` 1 10 100 give 24,128, 241,280 and 2,412,800 poses (each database the
first poses of the next). Queries: ``--queries`` (1000) Alg. 1 samples (half-normal, sigma pi/4,
the training-set builder's) around the training poses. Metric: L2 (the shipped priors' labels).

Per database and index type (``PoseIndex(settings=...)``: ``"exact"`` = Flat, ``"large-flat"`` =
IVF-Flat, ``"large-sq8"`` = IVF-SQ8, ``"large"`` = PCA80 + IVF-SQ8, at ``--nprobe`` probes and ``--candidates`` re-ranked
candidates): build time (keys, training, adding), index memory (the bytes of the serialised FAISS
index, against the raw float32 keys, N x 200 x 4 bytes), queries/s over all queries, and recall@1
against the exhaustive search. The exhaustive geodesic search (``exact_search``) runs on the first
``--exact-queries`` (20) queries for its throughput; the reference distances of all queries are
the flat index's certified results (provably the exhaustive search's: ``PoseIndex.query``'s
``return_certified``) with the exhaustive search on every uncertified query, so they are the
exhaustive search's distances for every query (checked on the ``--exact-queries``). A query
counts as recalled when its distance is within 1e-6 of the reference (ties may pick another pose).

The query cost per query (1 / queries/s) against N is drawn on log-log axes with the exponent
fitted between the two largest databases.

Targets at the largest database: recall@1 >= 0.999 at >= 200x the exhaustive
throughput, index memory <= 2x the raw keys, and a query cost exponent < 0.5.

    python -m benchmarks.scale [--scales 1 10 100] [--queries 1000] [--threads 1] [--out-dir DIR]

Writes scale.json and scale.png to --out-dir (default ``benchmark-results/``; the
committed ones are in ``benchmarks/results/``), atomically.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

import faiss
import torch

from benchmarks import _provenance
from benchmarks.common import databases
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.files import atomic_path, json_safe
from nrdf_manifolds.labels.knn import PoseIndex, exact_search
from nrdf_manifolds.labels.sampling import sample

TARGET_RECALL, TARGET_SPEEDUP, TARGET_MEMORY, TARGET_EXPONENT = 0.999, 200.0, 2.0, 0.5
#: Distances within this of the reference count as the nearest pose (float32 re-rank of the same pose).
TOLERANCE = 1e-6


def parse_args(argv: Optional[Sequence[str]]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--asset", default="body-train", help="the shipped pose set the databases grow from")
    parser.add_argument("--scales", type=int, nargs="+", default=[1, 10, 100], help="database sizes in multiples of the pose set")
    parser.add_argument("--copy-sigma", type=float, default=0.1, help="Alg. 1 sigma of the perturbed copies")
    parser.add_argument("--queries", type=int, default=1000)
    parser.add_argument(
        "--exact-queries", type=int, default=20, help="queries the exhaustive search is timed (and the reference checked) on"
    )
    parser.add_argument("--presets", nargs="+", default=["exact", "large-flat", "large-sq8", "large"])
    parser.add_argument("--nprobe", type=int, nargs="+", default=[16, 32, 64, 128], help="IVF probes measured")
    parser.add_argument("--candidates", type=int, nargs="+", default=[200, 1000])
    parser.add_argument("--reference-candidates", type=int, default=1000, help="candidates of the certified flat reference")
    parser.add_argument("--repeats", type=int, default=2, help="timed passes over the queries per setting (the fastest counts)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch and FAISS threads")
    parser.add_argument(
        "--out-dir",
        type=Path,
        default=Path("benchmark-results"),
        help="folder for scale.json/.png (the committed ones: benchmarks/results)",
    )
    return parser.parse_args(argv)


def _reference(flat: PoseIndex, queries: torch.Tensor, candidates: int) -> Dict[str, Any]:
    """The exhaustive search's nearest distances: certified flat results, the rest searched exhaustively."""
    start = time.perf_counter()
    d, _, certified = flat.query(queries, 1, candidates, return_certified=True)
    if bool((~certified).any()):
        d[~certified] = exact_search(flat.poses, queries[~certified], 1, norm=flat.norm)[0]
    return {"d": d[:, 0], "certified": float(certified.float().mean()), "seconds": time.perf_counter() - start}


def _peak_rss() -> int:
    """The most resident bytes this process has held so far (Linux and macOS; 0 elsewhere)."""
    try:
        import resource
    except ImportError:
        return 0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)


def _index_bytes(index: PoseIndex) -> int:
    return int(faiss.serialize_index(index._index).size)


def _fit(rows: List[Dict[str, Any]]) -> Optional[float]:
    """Exponent of the query cost between the two largest databases."""
    if len(rows) < 2:
        return None
    a, b = sorted(rows, key=lambda r: r["N"])[-2:]
    return math.log(b["seconds_per_query"] / a["seconds_per_query"]) / math.log(b["N"] / a["N"])


def measure(args: argparse.Namespace) -> Dict[str, Any]:
    gen = torch.Generator().manual_seed(args.seed)
    base = PoseSet.from_asset(args.asset).quaternions.float().contiguous()
    queries = sample(base, args.queries, generator=gen).poses  # alg1, half-normal, sigma pi/4
    start = time.perf_counter()
    everything = databases(base, args.scales, args.copy_sigma, gen)
    databases_s = time.perf_counter() - start
    print(f"databases: {len(everything):,} poses in {databases_s:.0f} s", flush=True)

    exhaustive, runs = [], []
    for scale in sorted(args.scales):
        db = everything[: scale * len(base)]
        N = len(db)
        raw_bytes = N * search_dim(db) * 4
        e = args.exact_queries
        start = time.perf_counter()
        exact_d = exact_search(db, queries[:e], 1, norm="l2")[0][:, 0]
        exact_qps = e / (time.perf_counter() - start)
        ref = None
        for preset in args.presets:
            start = time.perf_counter()
            index = PoseIndex(db, norm="l2", settings=preset)
            build_s = time.perf_counter() - start
            nbytes = _index_bytes(index)
            if ref is None:
                if not index.is_flat:
                    raise SystemExit("the first preset must be a flat one (the reference): put 'exact' first")
                ref = _reference(index, queries, args.reference_candidates)
                agree = bool(((ref["d"][:e] - exact_d).abs() <= TOLERANCE).all())
                exhaustive.append(dict(N=N, queries=e, qps=exact_qps, reference_certified=ref["certified"],
                                       reference_s=ref["seconds"], reference_matches_exhaustive=agree))  # fmt: skip
                print(f"N={N:,}: exhaustive {exact_qps:.2f} q/s; reference certified {ref['certified']:.3f}, "
                      f"matches the exhaustive search on {e}: {agree}", flush=True)  # fmt: skip
            probes = args.nprobe if index._ivf is not None else [None]
            for nprobe in probes:
                if nprobe is not None:
                    index._ivf.nprobe = nprobe
                for c in args.candidates:
                    seconds = math.inf
                    for _ in range(args.repeats):
                        t = time.perf_counter()
                        d, _ = index.query(queries, 1, c)
                        seconds = min(seconds, time.perf_counter() - t)
                    t = time.perf_counter()  # the same query, every candidate evaluated exactly
                    full = index.query(queries, 1, c, prune=False)[0]
                    full_s = time.perf_counter() - t
                    if not torch.equal(full, d):
                        raise SystemExit(f"{index.factory}: the pruned re-rank differs from the full one")
                    excess = (d[:, 0] - ref["d"]).double()
                    recall = float((excess <= TOLERANCE).float().mean())
                    relative = excess / ref["d"].double().clamp_min(1e-12)
                    qps = len(queries) / seconds
                    runs.append(dict(
                        N=N, preset=preset, factory=index.factory, nprobe=nprobe, candidates=c, build_s=build_s,
                        index_bytes=nbytes, raw_key_bytes=raw_bytes, memory_ratio=nbytes / raw_bytes,
                        pose_bytes=index.poses.numel() * index.poses.element_size(), recall=recall, qps=qps,
                        seconds_per_query=seconds / len(queries), speedup=qps / exact_qps,
                        qps_full_rerank=len(queries) / full_s, pruning_gain=full_s / seconds,
                        mean_excess=float(excess.mean()), max_relative_excess=float(relative.max()),
                    ))  # fmt: skip
                    print(f"  {index.factory} nprobe {nprobe} C {c}: build {build_s:.1f} s, {nbytes / raw_bytes:.2f}x keys, "
                          f"{qps:.0f} q/s ({qps / exact_qps:.0f}x; {full_s / seconds:.2f}x the full re-rank's), recall {recall:.4f}", flush=True)  # fmt: skip
            del index
            gc.collect()
        exhaustive[-1]["peak_rss_bytes"] = _peak_rss()
    exhaustive_fit = _fit([dict(N=r["N"], seconds_per_query=1 / r["qps"]) for r in exhaustive])
    configs = sorted({(r["preset"], r["nprobe"] or 0, r["candidates"]) for r in runs})
    fits = []
    for preset, nprobe, c in configs:
        rows = [r for r in runs if (r["preset"], r["nprobe"] or 0, r["candidates"]) == (preset, nprobe, c)]
        largest = max(rows, key=lambda r: r["N"])
        exponent = _fit(rows)
        fits.append(dict(
            preset=preset, nprobe=nprobe or None, candidates=c, N=largest["N"], exponent=exponent,
            recall=largest["recall"], speedup=largest["speedup"], memory_ratio=largest["memory_ratio"],
            targets_met=bool(largest["recall"] >= TARGET_RECALL and largest["speedup"] >= TARGET_SPEEDUP
                             and largest["memory_ratio"] <= TARGET_MEMORY and exponent is not None
                             and exponent < TARGET_EXPONENT),
        ))  # fmt: skip
    return {
        "run": _provenance.run_record(),
        "settings": _provenance.portable(vars(args)),
        "databases_s": databases_s,
        "queries": len(queries),
        "exhaustive": exhaustive,
        "exhaustive_exponent": exhaustive_fit,
        "runs": runs,
        "fits": fits,
    }


def search_dim(db: torch.Tensor) -> int:
    """qqT key dimensions of a pose set: 10 per joint."""
    return 10 * db.shape[1]


def render(payload: Dict[str, Any], png: Optional[str]) -> str:
    s = payload["settings"]
    ex = {r["N"]: r for r in payload["exhaustive"]}
    lines = [
        f"PoseIndex at scale: {payload['queries']} Alg. 1 queries (half-normal, sigma pi/4) around {s['asset']}; "
        f"databases {s['asset']} plus Alg. 1 copies (sigma {s['copy_sigma']}); L2 metric, qqT keys, "
        f"{payload['run']['threads'].get('torch')} torch / {payload['run']['threads'].get('faiss')} FAISS threads. "
        "Recall@1 against the exhaustive search (reference: certified flat search + exhaustive search of the "
        "uncertified queries); memory: serialised FAISS index / raw float32 keys (the poses, kept for the "
        f"re-rank, add 0.4x of the keys); q/s: the fastest of {s['repeats']} passes over the queries; "
        "mean excess: the mean over queries of the found distance minus the exhaustive one (rad), max rel.: "
        "its largest ratio to the exhaustive distance; pruning: q/s with the pruned re-rank (the default, the same "
        "results) over one pass evaluating every candidate exactly.",
        "",
        "| N | exhaustive q/s | reference certified | reference = exhaustive (checked queries) | peak RSS of the run so far (GB) |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {n:,} | {r['qps']:.2f} | {r['reference_certified']:.3f} | {'yes' if r['reference_matches_exhaustive'] else 'NO'} "
        f"({r['queries']}) | {r['peak_rss_bytes'] / 1e9:.1f} |"
        for n, r in ex.items()
    ]
    lines += [
        "",
        "| N | index | nprobe | candidates | build (s) | index memory (MB) | / raw keys | recall@1 | mean excess | max rel. | q/s | speed-up | pruning |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in payload["runs"]:
        lines.append(
            f"| {r['N']:,} | {r['factory']} | {r['nprobe'] or '-'} | {r['candidates']} | {r['build_s']:.1f} "
            f"| {r['index_bytes'] / 1e6:.0f} | {r['memory_ratio']:.2f}x | {r['recall']:.4f} | {r['mean_excess']:.1e} | {r['max_relative_excess']:.1e} | {r['qps']:.0f} | {r['speedup']:.0f}x | {r['pruning_gain']:.2f}x |"
        )
    top = max(ex)
    lines += [
        "",
        f"Query cost exponent (log cost / log N between the two largest databases) and the targets at N = {top:,} "
        f"(recall >= {TARGET_RECALL}, speed-up >= {TARGET_SPEEDUP:.0f}x, memory <= {TARGET_MEMORY:.0f}x keys, "
        f"exponent < {TARGET_EXPONENT}); the exhaustive search's exponent: "
        + ("-" if payload["exhaustive_exponent"] is None else f"{payload['exhaustive_exponent']:.2f}")
        + ".",
        "",
        "| index | nprobe | candidates | exponent | recall@1 | speed-up | memory | targets met |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for f in payload["fits"]:
        exponent = "-" if f["exponent"] is None else f"{f['exponent']:.2f}"
        lines.append(
            f"| {f['preset']} | {f['nprobe'] or '-'} | {f['candidates']} | {exponent} | {f['recall']:.4f} "
            f"| {f['speedup']:.0f}x | {f['memory_ratio']:.2f}x | {'yes' if f['targets_met'] else 'no'} |"
        )
    lines += ["", f"Databases built in {payload['databases_s']:.0f} s; total runtime {payload['total_s']:.0f} s."]
    if png:
        lines += ["", f"![query cost against database size]({png})"]
    return "\n".join(lines)


def plot(payload: Dict[str, Any], path: Path, nprobe: int = 64, candidates: int = 1000) -> bool:
    """Log-log query cost against N: the exhaustive search and each index at ``nprobe`` / ``candidates``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    ex = payload["exhaustive"]
    label = "exhaustive" + ("" if payload["exhaustive_exponent"] is None else f" (exponent {payload['exhaustive_exponent']:.2f})")
    ax.loglog([r["N"] for r in ex], [1 / r["qps"] for r in ex], "k--o", label=label)
    drawn = False
    for f in payload["fits"]:
        if f["candidates"] != candidates or f["nprobe"] not in (None, nprobe):
            continue
        rows = sorted((r for r in payload["runs"] if (r["preset"], r["nprobe"], r["candidates"]) == (f["preset"], f["nprobe"], f["candidates"])),
                      key=lambda r: r["N"])  # fmt: skip
        name = rows[-1]["factory"].split(",")[-1] if f["nprobe"] else "Flat"
        name = f"{f['preset']} ({'IVF,' + name if f['nprobe'] else name}" + (f", nprobe {f['nprobe']})" if f["nprobe"] else ")")
        if f["exponent"] is not None:
            name += f", exponent {f['exponent']:.2f}"
        ax.loglog([r["N"] for r in rows], [r["seconds_per_query"] for r in rows], "o-", label=name)
        drawn = True
    sizes = sorted(r["N"] for r in ex)
    span = f"\nexponents fitted from N = {sizes[-2]:,} to {sizes[-1]:,}" if len(sizes) > 1 else ""
    ax.set(xlabel="database poses N", ylabel="seconds per query (1 thread)", title=f"PoseIndex query cost, {candidates} candidates{span}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return drawn


@torch.no_grad()  # nothing here differentiates; and no global state left behind for the caller
def main(argv: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    faiss.omp_set_num_threads(args.threads)
    start = time.perf_counter()
    payload = measure(args)
    payload["total_s"] = time.perf_counter() - start
    png = args.out_dir / "scale.png"
    plot(payload, png, nprobe=64 if 64 in args.nprobe else args.nprobe[0], candidates=max(args.candidates))
    table = render(payload, png.name)
    print(table)
    with atomic_path(args.out_dir / "scale.json", suffix=".json") as tmp:
        tmp.write_text(json.dumps(json_safe(payload), allow_nan=False, indent=2) + "\n")
    return payload


# ---------------------------------------------------------------------------------------------
# Its table in the docs (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def scale_table(results: Path, candidates: int = 1000) -> str:
    """PoseIndex per database size and preset at ``candidates`` and the presets' nprobe (``scale.json``):
    recall@1, queries/s, speed-up, memory, the cost exponent between the two largest databases; then
    recall@1 at the largest database for every nprobe measured."""
    from nrdf_manifolds.labels.knn import INDEX_PRESETS

    data = json.loads((results / "scale.json").read_text())
    exhaustive = {r["N"]: r["qps"] for r in data["exhaustive"]}
    fits = {(f["preset"], f["nprobe"]): f for f in data["fits"] if f["candidates"] == candidates}
    rows = [
        "| index (`settings=`) | nprobe | N | build (s) | memory / raw keys | recall@1 | q/s | speed-up over exhaustive | pruned re-rank gain | cost exponent |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in data["runs"]:
        preset = INDEX_PRESETS.get(r["preset"])
        if r["candidates"] != candidates or r["nprobe"] != (preset.nprobe if preset and r["nprobe"] else None):
            continue
        f = fits[r["preset"], r["nprobe"]]
        exponent = f"{f['exponent']:.2f}" if r["N"] == f["N"] and f["exponent"] is not None else ""
        rows.append(
            f"| {r['factory']} (`{r['preset']}`) | {r['nprobe'] or '-'} | {r['N']:,} | {r['build_s']:.1f} | {r['memory_ratio']:.2f}x "
            f"| {r['recall']:.4f} | {r['qps']:.0f} | {r['speedup']:.0f}x | {r['pruning_gain']:.2f}x | {exponent} |"
        )
    top = max(exhaustive)
    probes = sorted({r["nprobe"] for r in data["runs"] if r["nprobe"]})
    ivf = [p for p in dict.fromkeys(r["preset"] for r in data["runs"] if r["nprobe"])]
    rows += [
        "",
        f"| N = {top:,}, recall@1 / speed-up at nprobe | " + " | ".join(str(n) for n in probes) + " |",
        "|---|" + "---|" * len(probes),
    ]
    by = {(r["preset"], r["nprobe"]): r for r in data["runs"] if r["N"] == top and r["candidates"] == candidates}
    for p in ivf:
        rows.append(f"| `{p}` | " + " | ".join(f"{by[p, n]['recall']:.4f} / {by[p, n]['speedup']:.0f}x" for n in probes) + " |")
    ex = ", ".join(f"{q:.3g} q/s at {n:,}" for n, q in exhaustive.items())
    rows += [
        "",
        f"{data['queries']} Alg. 1 queries, {candidates} candidates, L2, one thread; the exhaustive search: {ex}; "
        "pruned re-rank gain: queries/s against the same query with every candidate evaluated exactly (`prune=False`, the same results).",
    ]
    return "\n".join(rows)


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"scale": scale_table}


if __name__ == "__main__":
    main()
