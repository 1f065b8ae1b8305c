"""Recall@1 and throughput of PoseIndex (FAISS + exact re-rank) against the exhaustive exact search.

Database: bandai-1's training split (splits.tsv, 130 clips, 20 prior joints, 24,128 poses) and a
10x larger one (the set plus 9 Alg. 1 perturbations of every pose, sigma 0.1, so it stays
pose-like: 241,280 poses). Queries: 10,000 Alg. 1 samples (half-normal, sigma pi/4) around the
training poses. For each database, key type (qqT: antipodally invariant; raw: the official
code's quaternions without sign handling), metric and number of candidates, the table gives
recall@1 (share of queries whose distance equals the exhaustive search's) and queries per second
of ``PoseIndex.query`` (features + FAISS + re-rank, over all queries), side by side, and the
speed-up over the exhaustive search. The exhaustive search, slow, runs on the first
``--exact-queries-small`` (5000) queries for the training set and ``--exact-queries`` (1000) for
the large database; its throughput and the recall are measured on those queries. A second table
compares FAISS index types on the large database (how IndexFlatL2 was chosen).

Target: recall@1 >= 0.999 at >= 20x the exhaustive throughput on the larger database.

    python -m benchmarks.knn [--threads 1] [--queries 10000] [--exact-queries 1000] [--out-dir DIR]

Writes knn.json to --out-dir (atomically) and prints its tables.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import faiss
import torch
from tqdm import tqdm

from benchmarks import _provenance
from nrdf_manifolds.data import load_bvh
from nrdf_manifolds.files import atomic_path, json_safe
from nrdf_manifolds.labels.knn import PoseIndex, exact_search
from nrdf_manifolds.labels.sampling import sample

REPO = Path(__file__).resolve().parents[1]
# the motion capture data folder beside the clone (raw Bandai Namco Research Motion Dataset 1 clips and splits.tsv)
DEFAULT_DATA = REPO.parent / "shared" / "data" / "bandai-1"
TARGET_RECALL, TARGET_SPEEDUP = 0.999, 20.0


def load_train_poses(data_dir: Path, limit: int = 0) -> torch.Tensor:
    """The 20 prior joints of every frame of the train clips in ``splits.tsv``, (N, 20, 4) float32."""
    with open(data_dir / "splits.tsv") as fh:
        files = [r["file"] for r in csv.DictReader(fh, delimiter="\t") if r["split"] == "train"]
    if limit:
        files = files[:limit]
    out = []
    for name in tqdm(files, desc="loading bandai-1 train clips", leave=False):
        motion = load_bvh(data_dir / name)
        idx = [motion.skeleton.index(n) for n in motion.skeleton.prior_joints()]
        out.append(torch.as_tensor(motion.quaternions[:, idx]))
    return torch.cat(out)


def timed_exact(db: torch.Tensor, queries: torch.Tensor, metric: str, desc: str, block: int = 50):
    """Exhaustive search in blocks (for progress); returns distances (Q, 1) and queries/second."""
    dists = []
    start = time.perf_counter()
    for s in tqdm(range(0, len(queries), block), desc=desc, leave=False):
        dists.append(exact_search(db, queries[s : s + block], 1, norm=metric)[0])
    seconds = time.perf_counter() - start
    return torch.cat(dists), len(queries) / seconds


def timed_query(index: PoseIndex, queries: torch.Tensor, candidates: int, metric: str):
    start = time.perf_counter()
    d, _ = index.query(queries, 1, candidates, norm=metric)
    return d, len(queries) / (time.perf_counter() - start)


def recall(found: torch.Tensor, reference: torch.Tensor) -> float:
    return float((found[: len(reference)] == reference).float().mean())


def parse_args(argv: Optional[Sequence[str]]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data-dir", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--clips", type=int, default=0, help="use only the first N train clips (0: all)")
    parser.add_argument("--queries", type=int, default=10000)
    parser.add_argument("--exact-queries-small", type=int, default=5000, help="exhaustive queries, train set")
    parser.add_argument("--exact-queries", type=int, default=1000, help="exhaustive queries, large database")
    parser.add_argument("--copies", type=int, default=9, help="perturbed copies in the large database")
    parser.add_argument("--copy-sigma", type=float, default=0.1)
    parser.add_argument("--metrics", nargs="+", default=["l1", "l2"])
    parser.add_argument("--candidates", nargs="+", type=int, default=[100, 1000])
    parser.add_argument("--no-factories", action="store_true", help="skip the FAISS index type comparison")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch and FAISS threads (default: theirs). Use 1 on a shared machine: with 2 threads next to "
        "another busy process, torch's many small parallel ops stall (measured 20x slower)",
    )
    parser.add_argument(
        "--out-dir", type=Path, default=Path("benchmark-results"), help="folder for knn.json (the committed ones: benchmarks/results)"
    )
    return parser.parse_args(argv)


def measure(args: argparse.Namespace) -> Dict:
    gen = torch.Generator().manual_seed(0)
    train = load_train_poses(args.data_dir, args.clips)
    N = len(train)
    queries = sample(train, args.queries, generator=gen).poses  # alg1, half-normal, sigma pi/4
    sources = torch.arange(N).repeat(args.copies)
    copies = sample(train, len(sources), sigma=args.copy_sigma, sources=sources, generator=gen).poses
    big = f"train + {args.copies} perturbed copies"
    databases = {"train": train, big: torch.cat([train, copies])}
    n_exact = {"train": args.exact_queries_small, big: args.exact_queries}

    runs: List[Dict] = []
    exhaustive: List[Dict] = []
    refs: Dict = {}
    for name, metric in tqdm([(d, m) for d in databases for m in args.metrics], desc="databases x metrics"):
        db = databases[name]
        desc = f"exhaustive {metric} on {len(db)}"
        ref, exact_qps = timed_exact(db, queries[: n_exact[name]], metric, desc)
        refs[name, metric] = ref
        exhaustive.append(dict(database=name, N=len(db), metric=metric, queries=len(ref), qps=exact_qps))
        for features in ("qqT", "raw"):
            start = time.perf_counter()
            index = PoseIndex(db, norm=metric, features=features)
            build = time.perf_counter() - start
            for c in args.candidates:
                d, qps = timed_query(index, queries, c, metric)
                runs.append(dict(
                    database=name, N=len(db), metric=metric, features=features, candidates=c,
                    recall=recall(d, ref), recall_queries=len(ref), qps=qps, build_s=build,
                    exhaustive_qps=exact_qps, speedup=qps / exact_qps,
                ))  # fmt: skip

    factories = []
    if not args.no_factories:
        db, metric = databases[big], args.metrics[0]
        exact_qps = next(r["qps"] for r in exhaustive if (r["database"], r["metric"]) == (big, metric))
        nlist = 1024 if len(db) > 100_000 else 256
        kinds = [("Flat", {}), (f"IVF{nlist},Flat", {"nprobe": 16}), (f"IVF{nlist},Flat", {"nprobe": 64}),
                 ("HNSW32", {})]  # fmt: skip
        for factory, kw in tqdm(kinds, desc="FAISS index types"):
            start = time.perf_counter()
            index = PoseIndex(db, norm=metric, factory=factory, **kw)
            build = time.perf_counter() - start
            d, qps = timed_query(index, queries, 1000, metric)
            factories.append(dict(
                factory=factory + (f" (nprobe {kw['nprobe']})" if kw else ""), N=len(db), metric=metric,
                recall=recall(d, refs[big, metric]), qps=qps, build_s=build, speedup=qps / exact_qps,
            ))  # fmt: skip
    return {
        "run": _provenance.run_record(),
        "settings": _provenance.portable(vars(args)),
        "threads": {"torch": torch.get_num_threads(), "faiss": faiss.omp_get_max_threads()},
        "queries": len(queries),
        "databases": {name: len(db) for name, db in databases.items()},
        "exhaustive": exhaustive,
        "runs": runs,
        "factories": factories,
    }


def render(payload: Dict) -> str:
    """The markdown tables of a :func:`measure` payload."""
    big = list(payload["databases"])[-1]
    th = payload["threads"]
    exhaustive = ", ".join(f"{r['queries']} queries ({r['database']}, {r['metric']})" for r in payload["exhaustive"])
    lines = [
        f"PoseIndex vs exhaustive exact search: {payload['queries']} Alg. 1 queries (half-normal, "
        f"sigma pi/4) around bandai-1 train poses; {th['torch']} torch threads, {th['faiss']} FAISS threads, "
        f"IndexFlatL2 keys + exact re-rank. Exhaustive throughput measured on {exhaustive}; recall@1 on "
        "those queries.",
        "",
        "| database | N | metric | candidates | recall@1 qqT | recall@1 raw | QPS qqT | QPS raw "
        "| QPS qqT / raw | exhaustive QPS | speed-up qqT | speed-up raw | target met (qqT, larger db) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    by_key = {(r["database"], r["metric"], r["candidates"], r["features"]): r for r in payload["runs"]}
    for name, metric, c, features in by_key:
        if features != "qqT":
            continue
        q, r = by_key[name, metric, c, "qqT"], by_key[name, metric, c, "raw"]
        met = q["recall"] >= TARGET_RECALL and q["speedup"] >= TARGET_SPEEDUP
        verdict = ("yes" if met else "NO") if name == big else "n/a (small)"
        lines.append(
            f"| {name} | {q['N']} | {metric} | {c} | {q['recall']:.4f} | {r['recall']:.4f} | {q['qps']:.0f} "
            f"| {r['qps']:.0f} | {q['qps'] / r['qps']:.2f} | {q['exhaustive_qps']:.1f} | {q['speedup']:.1f}x "
            f"| {r['speedup']:.1f}x | {verdict} |"
        )
    if payload["factories"]:
        f0 = payload["factories"][0]
        lines += [
            "",
            f"FAISS index types, qqT keys, 1000 candidates, {f0['metric']}, N = {f0['N']}:",
            "",
            "| factory | build (s) | recall@1 | QPS | speed-up |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {f['factory']} | {f['build_s']:.1f} | {f['recall']:.4f} | {f['qps']:.0f} | {f['speedup']:.1f}x |"
            for f in payload["factories"]
        ]
    lines += [
        "",
        f"Target: recall@1 >= {TARGET_RECALL} at >= {TARGET_SPEEDUP:.0f}x on the larger database. "
        f"Total runtime {payload['total_s']:.0f} s.",
    ]
    return "\n".join(lines)


@torch.no_grad()  # nothing here differentiates; and no global state left behind for the caller
def main(argv: Optional[Sequence[str]] = None) -> Dict:
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
        faiss.omp_set_num_threads(args.threads)
    start = time.perf_counter()
    payload = measure(args)
    payload["total_s"] = time.perf_counter() - start
    table = render(payload)
    print(table)
    with atomic_path(args.out_dir / "knn.json", suffix=".json") as tmp:
        tmp.write_text(json.dumps(json_safe(payload), allow_nan=False, indent=2) + "\n")
    return payload


def knn_keys_table(results: Path) -> str:
    """Recall@1 and speed-up over the exhaustive search of FAISS with q q^T keys and with raw quaternions (``knn.json``)."""
    data = json.loads((results / "knn.json").read_text())
    by = {(r["database"], r["N"], r["metric"], r["candidates"], r["features"]): r for r in data["runs"]}
    rows = [
        "| database (poses) | norm | candidates re-ranked | q qᵀ keys: recall@1 / speed-up | raw-quaternion keys: recall@1 / speed-up |",
        "|---|---|---|---|---|",
    ]
    for db, n, metric, cand, feats in by:
        if feats == "qqT" and (db, n, metric, cand, "raw") in by:
            a, b = by[(db, n, metric, cand, "qqT")], by[(db, n, metric, cand, "raw")]
            rows.append(
                f"| {db} ({n:,}) | {metric} | {cand} | {a['recall']:.4f} / {a['speedup']:.0f}x | {b['recall']:.4f} / {b['speedup']:.0f}x |"
            )
    s = data["settings"]
    checked = sorted({r["recall_queries"] for r in data["runs"]}, reverse=True)
    rows += [
        "",
        f"{s['queries']:,} Alg. 1 queries (recall@1 checked against the exhaustive exact search on "
        + " / ".join(f"{c:,}" for c in checked)
        + " of them, the smaller database first); speed-up: queries per second over the exhaustive search's, one thread.",
    ]
    return "\n".join(rows)


SECTIONS: Dict[str, Callable[[Path], str]] = {"knn-keys": knn_keys_table}


if __name__ == "__main__":
    main()
