"""Labelling throughput of the training-set builder against large pose databases, on 1 and 2 processes.

Databases as in ``benchmarks/scale.py``: the shipped ``body-train`` poses followed by Alg. 1
copies of them (sigma ``--copy-sigma``), ``--scales`` times its size. For each database size and
index preset (``BuildSettings.index``: ``exact`` = FAISS flat, ``large`` = PCA80 + IVF-SQ8), the real
builder (``nrdf make-training-set``: Alg. 1 samples, sigma pi/4, L2 labels, ``--candidates``
re-ranked exactly) labels ``--samples`` samples in each of ``--runs`` layouts, ``PxT``: ``P``
processes (``torchrun --nproc_per_node=P`` for more than one; each rank builds its own index and
labels every P-th chunk) of ``T`` threads each (``OMP_NUM_THREADS``: torch's and FAISS's; one
process with every core is what ``nrdf make-training-set`` does by default).
Recorded: the wall time of the whole command, the time to the first labelled chunk (index build,
which every run pays once), and the labelling rate after it (samples per second), extrapolated to
10M samples (the target: 10M Alg. 1 samples labelled against the 2.4M-pose database in at most
2 hours on 2 cores). ``--long N`` adds one run of ``N`` samples with the last preset on the
largest database in the last layout, whose whole wall time checks the extrapolation.

    python -m benchmarks.labelling [--scales 1 100] [--samples 16384] [--presets exact large] [--runs 1x1 2x1 1x2] [--long 1000000] [--out-dir DIR]

Writes labelling.json to --out-dir (default ``benchmark-results/``; the committed
ones are in ``benchmarks/results/``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np
import torch

from benchmarks import _provenance
from benchmarks.common import databases
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.files import atomic_path, json_safe

TARGET_SAMPLES = 10_000_000


def parse_args(argv: Optional[Sequence[str]]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--asset", default="body-train")
    parser.add_argument("--scales", type=int, nargs="+", default=[1, 100], help="database sizes in multiples of the pose set")
    parser.add_argument("--copy-sigma", type=float, default=0.1)
    parser.add_argument("--samples", type=int, default=16384, help="samples labelled per run")
    parser.add_argument("--long", type=int, default=0, help="samples of one more run (last preset, largest database, last layout); 0: none")
    parser.add_argument("--chunk", type=int, default=2048, help="samples per chunk (the builder's unit of work)")
    parser.add_argument("--candidates", type=int, default=1000)
    parser.add_argument("--presets", nargs="+", default=["exact", "large"])
    parser.add_argument("--runs", nargs="+", default=["1x1", "2x1", "1x2"], help="layouts PxT: P processes of T threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=None, help="folder for the databases and sets (default: a temporary one)")
    parser.add_argument("--out-dir", type=Path, default=Path("benchmark-results"))
    args = parser.parse_args(argv)
    try:
        args.layouts = [tuple(int(n) for n in r.lower().split("x")) for r in args.runs]
    except ValueError:
        parser.error(f"--runs takes layouts PxT such as 2x1, got {args.runs}")
    if any(len(r) != 2 or min(r) < 1 for r in args.layouts):
        parser.error(f"--runs takes layouts PxT with P, T >= 1, got {args.runs}")
    most = max(p for p, _ in args.layouts)
    if args.samples <= args.chunk * most:
        parser.error(f"--samples must exceed {most} x --chunk: the rate is measured after each process's first chunk")
    return args


def _database_file(base: PoseSet, scale: int, sigma: float, seed: int, work: Path) -> Path:
    """``base``'s poses and ``scale - 1`` perturbed copies as a pose set file (the stored frame)."""
    path = work / f"db-x{scale}.npz"
    if not path.exists():
        poses = databases(base.quaternions, [scale], sigma, torch.Generator().manual_seed(seed))
        n = poses.shape[0]
        dataclasses.replace(
            base, quaternions=poses, clip_ids=np.zeros(n, dtype=np.int32), frame_ids=np.arange(n, dtype=np.int32), clips=("database",)
        ).save(path)
    return path


def _run(db: Path, out: Path, preset: str, processes: int, threads: int, args: argparse.Namespace, samples: int) -> Dict[str, Any]:
    """One ``nrdf make-training-set`` run of ``samples``; the first chunk file on disk gives the time of the first chunk."""
    command = [
        "make-training-set",
        str(db),
        "--out",
        str(out),
        "--samples",
        str(samples),
        "--chunk",
        str(args.chunk),
        "--candidates",
        str(args.candidates),
        "--index",
        preset,
        "--seed",
        str(args.seed),
        "--samples-only",
        "--overwrite",
        "--quiet",
    ]
    launch = (
        [sys.executable, "-m", "nrdf_manifolds.cli"]
        if processes == 1
        else [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(processes), "-m", "nrdf_manifolds.cli"]
    )
    parts = out.with_name(out.name + ".parts")
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    start = time.perf_counter()
    proc = subprocess.Popen(launch + command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    first = None
    while proc.poll() is None:
        if first is None and parts.is_dir() and any(parts.glob("part-*.npz")):
            first = time.perf_counter() - start
        time.sleep(0.05)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed: {proc.stderr.read()[-2000:]}")
    first = wall if first is None else first
    chunks = -(-samples // args.chunk)
    # After the first chunk: the remaining chunks at the steady rate (each rank has built its index).
    steady = (samples - args.chunk * min(processes, chunks)) / max(wall - first, 1e-9)
    return {
        "preset": preset,
        "processes": processes,
        "threads": threads,
        "samples": samples,
        "wall_s": wall,
        "first_chunk_s": first,
        "samples_per_s": steady,
        "hours_for_10M": TARGET_SAMPLES / steady / 3600 + first / 3600,
    }


def measure(args: argparse.Namespace, work: Path) -> Dict[str, Any]:
    base = PoseSet.from_asset(args.asset)
    rows: List[Dict[str, Any]] = []
    for scale in args.scales:
        db = _database_file(base, scale, args.copy_sigma, args.seed, work)
        for preset in args.presets:
            for processes, threads in args.layouts:
                out = work / f"set-x{scale}-{preset}-{processes}x{threads}.npz"
                row = {"N": scale * len(base), **_run(db, out, preset, processes, threads, args, args.samples)}
                rows.append(row)
                print(
                    f"N {row['N']:,} {preset} {processes}x{threads}: {row['samples_per_s']:.0f} samples/s after {row['first_chunk_s']:.0f} s; "
                    f"10M: {row['hours_for_10M']:.1f} h",
                    flush=True,
                )
    if args.long:
        (scale, preset), (processes, threads) = (max(args.scales), args.presets[-1]), args.layouts[-1]
        out = work / f"long-x{scale}-{preset}-{processes}x{threads}.npz"
        db = _database_file(base, scale, args.copy_sigma, args.seed, work)  # already written by the runs above
        row = {"N": scale * len(base), **_run(db, out, preset, processes, threads, args, args.long), "long": True}
        rows.append(row)
        print(f"long run, {args.long:,} samples: {row['wall_s']:.0f} s", flush=True)
    return {"run": _provenance.run_record(), "settings": _provenance.portable(vars(args)), "rows": rows}


def render(payload: Dict[str, Any]) -> str:
    s = payload["settings"]
    lines = [
        "# Labelling throughput of the training-set builder",
        "",
        f"`python -m benchmarks.labelling` (Alg. 1 samples, L2 labels, {s['candidates']} candidates re-ranked exactly, "
        f"chunks of {s['chunk']:,}).",
        "",
        "| database poses | index | processes x threads | samples | wall (s) | first chunk (s) | samples/s after it | 10M samples (h) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in payload["rows"]:
        n = r.get("samples", s["samples"])
        lines.append(
            f"| {r['N']:,} | {r['preset']} | {r['processes']}x{r.get('threads', 1)} | {n:,} | {r['wall_s']:.0f} | {r['first_chunk_s']:.0f} | "
            f"{r['samples_per_s']:.0f} | {r['hours_for_10M']:.1f} |"
        )
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    args = parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        payload = measure(args, work)
    table = render(payload)
    print(table)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out_dir / "labelling.json", suffix=".json") as tmp:
        tmp.write_text(json.dumps(json_safe(payload), allow_nan=False, indent=2) + "\n")
    return payload


# ---------------------------------------------------------------------------------------------
# Its table in the docs (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def labelling_table(results: Path) -> str:
    """The training-set builder's labelling rate (``labelling.json``) per database size, index
    preset and process count, and the hours 10M samples would take at that rate."""
    data = json.loads((results / "labelling.json").read_text())
    s = data["settings"]
    rows = [
        "| database poses | index | processes x threads | samples | index built, first chunk labelled (s) | samples/s after it | 10M samples (h) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in data["rows"]:
        rows.append(
            f"| {r['N']:,} | {r['preset']} | {r['processes']}x{r.get('threads', 1)} | {r.get('samples', s['samples']):,} | {r['first_chunk_s']:.0f} "
            f"| {r['samples_per_s']:,.0f} | {r['hours_for_10M']:.1f} |"
        )
    long = [r for r in data["rows"] if r.get("long")]
    rows += [
        "",
        f"Alg. 1 samples in chunks of {s['chunk']:,}, L2 labels, {s['candidates']} candidates re-ranked "
        "exactly (`nrdf make-training-set --index`, under torchrun for 2 processes; threads: `OMP_NUM_THREADS`)."
        + "".join(f" The {r['samples']:,}-sample run took {r['wall_s'] / 60:.1f} minutes in all." for r in long),
    ]
    return "\n".join(rows)


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"labelling": labelling_table}


if __name__ == "__main__":
    main()
