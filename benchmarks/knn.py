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

    python benchmarks/knn.py [--threads 1] [--queries 10000] [--exact-queries 1000] [--out-dir benchmarks/results]

Writes knn.md and knn.json to --out-dir (atomically).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from pathlib import Path
from typing import Dict, List, Sequence

import faiss
import torch
from tqdm import tqdm

from nrdf_manifolds.data import load_bvh
from nrdf_manifolds.io import atomic_path
from nrdf_manifolds.knn import PoseIndex, exact_search
from nrdf_manifolds.sampling import sample

REPO = Path(__file__).resolve().parents[1]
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
        dists.append(exact_search(db, queries[s : s + block], 1, metric=metric)[0])
    seconds = time.perf_counter() - start
    return torch.cat(dists), len(queries) / seconds


def timed_query(index: PoseIndex, queries: torch.Tensor, candidates: int, metric: str):
    start = time.perf_counter()
    d, _ = index.query(queries, 1, candidates, metric=metric)
    return d, len(queries) / (time.perf_counter() - start)


def recall(found: torch.Tensor, reference: torch.Tensor) -> float:
    return float((found[: len(reference)] == reference).float().mean())


def main(argv: Sequence[str] = None) -> Dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data-dir", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--clips", type=int, default=0, help="use only the first N train clips (0: all)")
    parser.add_argument("--queries", type=int, default=10000)
    parser.add_argument("--exact-queries-small", type=int, default=5000, help="exhaustive queries on the training set")
    parser.add_argument("--exact-queries", type=int, default=1000, help="exhaustive queries on the large database")
    parser.add_argument("--copies", type=int, default=9, help="perturbed copies in the large database")
    parser.add_argument("--copy-sigma", type=float, default=0.1)
    parser.add_argument("--metrics", nargs="+", default=["l1", "l2"])
    parser.add_argument("--candidates", nargs="+", type=int, default=[100, 1000])
    parser.add_argument("--no-factories", action="store_true", help="skip the FAISS index type comparison")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch and FAISS threads (default: theirs). Use 1 on a shared machine: with 2 threads "
                             "and another busy process, torch's many small parallel ops stall (measured 20x slower)")
    parser.add_argument("--out-dir", type=Path, default=REPO / "benchmarks" / "results")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
        faiss.omp_set_num_threads(args.threads)
    t_start = time.perf_counter()
    torch.set_grad_enabled(False)

    gen = torch.Generator().manual_seed(0)
    train = load_train_poses(args.data_dir, args.clips)
    N = len(train)
    queries = sample(train, args.queries, generator=gen).poses  # alg1, half-normal, sigma pi/4
    copies = sample(train, args.copies * N, sigma=args.copy_sigma, sources=torch.arange(N).repeat(args.copies), generator=gen)
    databases = {"train": train, f"train + {args.copies} perturbed copies": torch.cat([train, copies.poses])}
    n_exact = {"train": min(args.exact_queries_small, len(queries)),
               f"train + {args.copies} perturbed copies": min(args.exact_queries, len(queries))}  # fmt: skip

    runs: List[Dict] = []
    exact_rows: List[Dict] = []
    refs: Dict = {}
    settings = [(db, m) for db in databases for m in args.metrics]
    for db_name, metric in tqdm(settings, desc="databases x metrics"):
        db = databases[db_name]
        ref, exact_qps = timed_exact(db, queries[: n_exact[db_name]], metric, f"exhaustive {metric} on {len(db)}")
        refs[db_name, metric] = ref
        exact_rows.append({"database": db_name, "N": len(db), "metric": metric, "queries": n_exact[db_name], "qps": exact_qps})
        for features in ("qqT", "raw"):
            start = time.perf_counter()
            index = PoseIndex(db, metric=metric, features=features)
            build = time.perf_counter() - start
            for c in args.candidates:
                d, qps = timed_query(index, queries, c, metric)
                runs.append({
                    "database": db_name, "N": len(db), "metric": metric, "features": features, "candidates": c,
                    "recall@1": recall(d, ref), "recall_queries": len(ref), "qps": qps, "build_s": build,
                    "exhaustive_qps": exact_qps, "speedup": qps / exact_qps,
                })  # fmt: skip

    factories = []
    if not args.no_factories:
        big_name = list(databases)[-1]
        db, metric = databases[big_name], args.metrics[0]
        ref_row = next(r for r in exact_rows if r["database"] == big_name and r["metric"] == metric)
        ref = refs[big_name, metric]
        nlist = 1024 if len(db) > 100_000 else 256
        for factory, kw in tqdm(
            [("Flat", {}), (f"IVF{nlist},Flat", {"nprobe": 16}), (f"IVF{nlist},Flat", {"nprobe": 64}), ("HNSW32", {})],
            desc="FAISS index types",
        ):
            start = time.perf_counter()
            index = PoseIndex(db, metric=metric, factory=factory, **kw)
            build = time.perf_counter() - start
            d, qps = timed_query(index, queries, 1000, metric)
            factories.append({
                "factory": factory + (f" (nprobe {kw['nprobe']})" if kw else ""), "N": len(db), "metric": metric,
                "recall@1": recall(d, ref), "qps": qps, "build_s": build, "speedup": qps / ref_row["qps"],
            })  # fmt: skip

    total = time.perf_counter() - t_start
    lines = [
        f"PoseIndex vs exhaustive exact search: {len(queries)} Alg. 1 queries (half-normal, sigma pi/4) around "
        f"bandai-1 train poses; {torch.get_num_threads()} torch threads, {faiss.omp_get_max_threads()} FAISS threads, "
        f"IndexFlatL2 keys + exact re-rank. Exhaustive throughput measured on "
        + ", ".join(f"{r['queries']} queries ({r['database']}, {r['metric']})" for r in exact_rows)
        + "; recall@1 on those queries.",
        "",
        "| database | N | metric | candidates | recall@1 qqT | recall@1 raw | QPS qqT | QPS raw | QPS qqT / raw "
        "| exhaustive QPS | speed-up qqT | speed-up raw | target met (qqT, larger db) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for db_name in databases:
        for metric in args.metrics:
            for c in args.candidates:
                q, r = (next(x for x in runs if (x["database"], x["metric"], x["candidates"], x["features"]) == (db_name, metric, c, f))
                        for f in ("qqT", "raw"))  # fmt: skip
                met = q["recall@1"] >= TARGET_RECALL and q["speedup"] >= TARGET_SPEEDUP
                verdict = ("yes" if met else "NO") if db_name == list(databases)[-1] else "n/a (small)"
                lines.append(
                    f"| {db_name} | {q['N']} | {metric} | {c} | {q['recall@1']:.4f} | {r['recall@1']:.4f} | {q['qps']:.0f} "
                    f"| {r['qps']:.0f} | {q['qps'] / r['qps']:.2f} | {q['exhaustive_qps']:.1f} | {q['speedup']:.1f}x "
                    f"| {r['speedup']:.1f}x | {verdict} |"
                )
    if factories:
        lines += [
            "",
            f"FAISS index types, qqT keys, 1000 candidates, {factories[0]['metric']}, N = {factories[0]['N']}:",
            "",
            "| factory | build (s) | recall@1 | QPS | speed-up |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {f['factory']} | {f['build_s']:.1f} | {f['recall@1']:.4f} | {f['qps']:.0f} | {f['speedup']:.1f}x |"
            for f in factories
        ]
    lines += ["", f"Target: recall@1 >= {TARGET_RECALL} at >= {TARGET_SPEEDUP:.0f}x on the larger database. "
              f"Total runtime {total:.0f} s."]  # fmt: skip
    table = "\n".join(lines)
    print(table)
    payload = {
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "threads": {"torch": torch.get_num_threads(), "faiss": faiss.omp_get_max_threads()},
        "exhaustive": exact_rows, "runs": runs, "factories": factories, "total_s": total,
    }  # fmt: skip
    args.out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out_dir / "knn.md", suffix=".md") as tmp:
        tmp.write_text(table + "\n")
    with atomic_path(args.out_dir / "knn.json", suffix=".json") as tmp:
        tmp.write_text(json.dumps(payload, indent=2) + "\n")
    return payload


if __name__ == "__main__":
    main()
