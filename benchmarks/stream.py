"""Training on sets larger than memory: peak resident memory and samples/s of training streamed from a sharded set against the in-memory .npz.

Data: a real labelled training set of ``--base`` (20,000) Alg. 1 samples around the shipped body
training poses (``nrdf make-training-set``'s defaults: 1000 candidates, L2), built sharded. The
large sets are that set's samples **repeated** to ``--sizes`` samples (each shard of ``--shard``
rows a contiguous run of the base set, cycling), written both sharded and as one ``.npz``: their
labels are exact (every row is a labelled sample), but they hold ``--base`` distinct samples, so
these runs measure memory and speed, not what a model learns. Labelling millions of samples on
one core would take hours (``benchmarks/scale.py`` measures the search at that scale).

Per size and layout, one training process (``nrdf_manifolds.model.train``, default network and
batch 2048, ``--epochs`` epochs, no validation, ``--threads`` threads) records its peak resident
memory (``VmHWM``, so the whole process: Python, torch, the model and whatever the data
path holds), the resident memory after importing torch and the library (the floor any run pays),
the wall time and the epochs' samples/s (noisy and clean poses, as ``train`` reports them). A
reader-only pass (no model) gives the rows/s of one streamed epoch.

Sizes above ``--npz-max`` (2M) are written and trained sharded only: the ``.npz`` would not fit
in this machine's memory at 10M (its fitted line reaches 11.8 GB). The peak memory against the
samples is fitted with a line per layout and extrapolated to 10M samples; a size of 10M or more
measures the target directly (a 10M-sample set trains with a peak RSS under 4 GiB, ``TARGET_RSS``).

    python -m benchmarks.stream [--base 20000] [--sizes 100000 1000000 10000000] [--epochs 1] [--work DIR] [--out-dir DIR]

Writes stream.json to --out-dir (default ``benchmark-results/``; the committed ones
are in ``benchmarks/results/``), atomically; the sets go to --work (default a temporary folder, removed).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence

import numpy as np

from benchmarks import _provenance

TARGET_SAMPLES, TARGET_RSS = 10_000_000, 4 << 30
COLUMNS = ("noisy", "nearest", "joint_distances", "source", "source_distance")


def parse_args(argv: Optional[Sequence[str]]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--asset", default="body-train", help="the shipped pose set the samples are drawn around")
    parser.add_argument("--base", type=int, default=20_000, help="labelled samples (the distinct samples of every set)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000, 10_000_000], help="samples of the repeated sets")
    parser.add_argument("--npz-max", type=int, default=2_000_000, help="largest size also written and trained as one .npz")
    parser.add_argument("--shard", type=int, default=8192, help="rows per shard (the builder's default --chunk)")
    parser.add_argument("--epochs", type=int, default=1)
    parser.add_argument("--batch-size", type=int, default=2048)
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the training processes")
    parser.add_argument("--work", type=Path, default=None, help="folder for the sets (default: a temporary one, removed)")
    parser.add_argument(
        "--out-dir", type=Path, default=Path("benchmark-results"), help="folder for stream.json (the committed ones: benchmarks/results)"
    )
    parser.add_argument("--worker", type=Path, default=None, help=argparse.SUPPRESS)  # one training run (internal)
    return parser.parse_args(argv)


def _peak_rss() -> int:
    """The most resident bytes this process has held so far: ``VmHWM`` on Linux (the high-water
    mark of this program's own memory: ``ru_maxrss`` would count the parent's resident memory at
    the fork too), ``ru_maxrss`` on macOS; 0 elsewhere."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        import resource
    except ImportError:
        return 0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)


def _worker(args: argparse.Namespace) -> None:
    """One training run on ``args.worker``; prints its measurements as JSON."""
    import torch

    from nrdf_manifolds.model.checkpoint import read_config
    from nrdf_manifolds.model.recipes import BEFORE_RECIPE
    from nrdf_manifolds.model.training import TrainSettings, train

    torch.set_num_threads(args.threads)
    floor = _peak_rss()
    out = Path(tempfile.mkdtemp(dir=args.worker.parent, prefix="run-"))
    start = time.perf_counter()
    train(args.worker, out / "m", TrainSettings(**{**BEFORE_RECIPE, "epochs": args.epochs, "batch_size": args.batch_size}), progress=False)
    wall = time.perf_counter() - start
    history = read_config(out / "m")["metrics"]["history"]
    shutil.rmtree(out)
    print(
        json.dumps(
            {
                "peak_rss": _peak_rss(),
                "floor_rss": floor,
                "wall_s": wall,
                "epoch_s": [h["seconds"] for h in history],
                "samples_per_second": float(np.median([h["samples_per_second"] for h in history])),
            }
        )
    )


def _repeated(base: Any, n: int, shard: int) -> Iterator[Dict[str, np.ndarray]]:
    """Shards of ``n`` rows in all, each a contiguous run of the base set's rows (cycling)."""
    every = base.subset(np.arange(len(base)))
    arrays = {k: getattr(every, k).numpy() for k in COLUMNS}
    for start in range(0, n, shard):
        rows = np.arange(start, min(start + shard, n)) % len(base)
        yield {k: v[rows] for k, v in arrays.items()}


def _write_sets(base: Any, n: int, shard: int, work: Path, npz: bool) -> Dict[str, Path]:
    from nrdf_manifolds.errors import TrainingSetError
    from nrdf_manifolds.files import arrays_digest, atomic_path
    from nrdf_manifolds.labels.shards import write_shards

    meta = json.loads(json.dumps(base.meta))
    meta["settings"] = {**meta["settings"], "samples": n, "chunk": shard}
    meta["benchmark"] = f"the {len(base)} samples of a real labelled set repeated to {n} (benchmarks/stream.py)"
    whole = {"clean": base.clean.numpy(), "reference": base.reference.numpy()}
    sharded = write_shards(
        work / f"rep-{n}.shards", _repeated(base, n, shard), arrays=whole, meta=meta, error=TrainingSetError, overwrite=True
    )
    if not npz:
        return {"sharded": sharded}
    arrays = {k: np.concatenate([s[k] for s in _repeated(base, n, shard)]) for k in COLUMNS}
    arrays.update(whole)
    final = {**meta, "sha256": arrays_digest(arrays, meta)}
    arrays["meta"] = np.array(json.dumps(final))
    npz = work / f"rep-{n}.npz"
    with atomic_path(npz) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    return {"sharded": sharded, "npz": npz}


def _run(path: Path, args: argparse.Namespace) -> Dict[str, Any]:
    cmd = [
        sys.executable,
        "-m",
        "benchmarks.stream",
        "--worker",
        str(path),
        "--epochs",
        str(args.epochs),
        "--batch-size",
        str(args.batch_size),
        "--threads",
        str(args.threads),
    ]
    done = subprocess.run(
        cmd, capture_output=True, text=True, check=True, cwd=Path(__file__).resolve().parents[1]
    )  # the repository root: benchmarks is a package
    return json.loads(done.stdout.strip().splitlines()[-1])


def _reader_rows_per_second(path: Path, batch: int) -> float:
    from nrdf_manifolds.labels.training_set import ShardedTrainingSet

    ts = ShardedTrainingSet.open(path, verify=False)
    start = time.perf_counter()
    rows = sum(len(b["noisy"]) for _, b in ts.batches(seed=0, epoch=0, batch_size=batch))
    return rows / (time.perf_counter() - start)


def _fit(points: List[Dict[str, Any]], layout: str) -> Optional[Dict[str, float]]:
    xs = [p["samples"] for p in points if p["layout"] == layout]
    ys = [p["peak_rss"] for p in points if p["layout"] == layout]
    if len(xs) < 2:
        return None
    slope, intercept = np.polyfit(xs, ys, 1)
    # A process never peaks below what it was measured at: over a few small, noisy sizes the line's
    # slope can come out negative, and its value at 10M with it.
    return {
        "bytes_per_sample": float(slope),
        "intercept_bytes": float(intercept),
        "peak_rss_at_10M": max(float(intercept + slope * TARGET_SAMPLES), float(max(ys))),
    }


def measure(args: argparse.Namespace, work: Path) -> Dict[str, Any]:
    from nrdf_manifolds.data import PoseSet
    from nrdf_manifolds.labels.training_set import BuildSettings, ShardedTrainingSet, build_training_set

    start = time.perf_counter()
    base_path = build_training_set(
        PoseSet.from_asset(args.asset),
        work / "base.shards",
        BuildSettings(samples=args.base, chunk=args.shard),
        progress=False,
        overwrite=True,
    )
    label_s = time.perf_counter() - start
    base = ShardedTrainingSet.open(base_path)
    rows: List[Dict[str, Any]] = []
    for n in args.sizes:
        sets = _write_sets(base, n, args.shard, work, npz=n <= args.npz_max)
        disk = {k: sum(f.stat().st_size for f in ([p] if p.is_file() else p.iterdir())) for k, p in sets.items()}
        start = time.perf_counter()
        ShardedTrainingSet.open(sets["sharded"])
        verify_s = time.perf_counter() - start
        reader = _reader_rows_per_second(sets["sharded"], args.batch_size)
        for layout in sets:
            got = _run(sets[layout], args)
            rows.append(
                {
                    "samples": n,
                    "layout": layout,
                    "disk_bytes": disk[layout],
                    **got,
                    **({"open_verify_s": verify_s, "reader_rows_per_second": reader} if layout == "sharded" else {}),
                }
            )
            print(f"{n} {layout}: peak RSS {got['peak_rss'] / 2**20:.0f} MiB, {got['samples_per_second']:.0f} samples/s", file=sys.stderr)
        for p in sets.values():
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    fits = {layout: _fit(rows, layout) for layout in ("sharded", "npz")}
    measured = [r for r in rows if r["layout"] == "sharded" and r["samples"] >= TARGET_SAMPLES]
    return {
        "run": _provenance.run_record(),
        "settings": _provenance.portable({k: v for k, v in vars(args).items() if k != "worker"}),
        "base": {"samples": args.base, "labelling_s": label_s},
        "rows": rows,
        "fit": fits,
        "target": {
            "samples": TARGET_SAMPLES,
            "peak_rss_bytes": TARGET_RSS,
            "met_by_extrapolation": None if fits["sharded"] is None else fits["sharded"]["peak_rss_at_10M"] < TARGET_RSS,
            "met_measured": None if not measured else all(r["peak_rss"] < TARGET_RSS for r in measured),
        },
    }


def render(payload: Dict[str, Any]) -> str:
    mib = 2**20
    lines = [
        "# Streamed training on sharded sets",
        "",
        f"Repeated copies of {payload['base']['samples']} real labelled samples (labelled in {payload['base']['labelling_s']:.0f} s); "
        f"default network, batch {payload['settings']['batch_size']}, {payload['settings']['threads']} thread(s), "
        f"{payload['settings']['epochs']} epoch(s). Peak RSS of the whole training process.",
        "",
        "| samples | layout | on disk (MiB) | peak RSS (MiB) | RSS after imports (MiB) | samples/s | wall (s) | reader rows/s | open + verify (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in payload["rows"]:
        reader = f"{r['reader_rows_per_second']:.0f}" if "reader_rows_per_second" in r else "-"
        verify = f"{r['open_verify_s']:.1f}" if "open_verify_s" in r else "-"
        lines.append(
            f"| {r['samples']} | {r['layout']} | {r['disk_bytes'] / mib:.0f} | {r['peak_rss'] / mib:.0f} | {r['floor_rss'] / mib:.0f} | "
            f"{r['samples_per_second']:.0f} | {r['wall_s']:.0f} | {reader} | {verify} |"
        )
    lines += [
        "",
        "Peak RSS fitted linearly in the samples, extrapolated to 10M:",
        "",
        "| layout | bytes per sample | intercept (MiB) | peak RSS at 10M (MiB) |",
        "|---|---|---|---|",
    ]
    for layout, f in payload["fit"].items():
        if f:
            lines.append(
                f"| {layout} | {f['bytes_per_sample']:.1f} | {f['intercept_bytes'] / mib:.0f} | {f['peak_rss_at_10M'] / mib:.0f} |"
            )
    met, measured = payload["target"]["met_by_extrapolation"], payload["target"].get("met_measured")
    if measured is not None:
        verdict = "met (measured)" if measured else "not met (measured)"
    else:
        verdict = "met (extrapolated)" if met else "not met (extrapolated)" if met is not None else "not measured"
    lines += ["", f"Target: 10M samples under {TARGET_RSS / 2**30:.0f} GiB peak RSS: {verdict}"]
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> Optional[Dict[str, Any]]:
    args = parse_args(argv)
    if args.worker is not None:
        _worker(args)
        return None
    import torch

    torch.set_num_threads(args.threads)
    work = args.work or Path(tempfile.mkdtemp(prefix="nrdf-stream-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        start = time.perf_counter()
        payload = measure(args, work)
        payload["total_s"] = time.perf_counter() - start
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    from nrdf_manifolds.files import atomic_path, json_safe

    table = render(payload)
    print(table)
    with atomic_path(args.out_dir / "stream.json", suffix=".json") as tmp:
        tmp.write_text(json.dumps(json_safe(payload), allow_nan=False, indent=2) + "\n")
    return payload


# ---------------------------------------------------------------------------------------------
# Its table in the docs (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def stream_table(results: Path) -> str:
    """Streamed (sharded) against in-memory (.npz) training (``stream.json``): peak RSS and
    samples/s per set size, and the peak RSS extrapolated to 10M samples."""
    data = json.loads((results / "stream.json").read_text())
    mib = 2**20
    rows = ["| samples | layout | on disk (MiB) | peak RSS (MiB) | samples/s | reader alone (rows/s) |", "|---|---|---|---|---|---|"]
    for r in data["rows"]:
        reader = f"{r['reader_rows_per_second']:,.0f}" if "reader_rows_per_second" in r else "-"
        rows.append(
            f"| {r['samples']:,} | {'sharded (streamed)' if r['layout'] == 'sharded' else '.npz (in memory)'} | {r['disk_bytes'] / mib:.0f} "
            f"| {r['peak_rss'] / mib:.0f} | {r['samples_per_second']:,.0f} | {reader} |"
        )
    floor = min(r["floor_rss"] for r in data["rows"])
    rows += ["", "| layout | peak RSS per sample (bytes, fitted) | peak RSS at 10M samples (MiB, extrapolated) |", "|---|---|---|"]
    for layout, f in data["fit"].items():
        if f:
            rows.append(f"| {layout} | {f['bytes_per_sample']:.1f} | {f['peak_rss_at_10M'] / mib:,.0f} |")
    measured = data["target"].get("met_measured")
    if measured is not None:
        rows += [
            "",
            f"Measured at {max(r['samples'] for r in data['rows']):,} samples, streamed: peak RSS "
            f"{max(r['peak_rss'] for r in data['rows'] if r['layout'] == 'sharded' and r['samples'] >= data['target']['samples']) / mib:,.0f} MiB, "
            f"{'under' if measured else 'over'} the {data['target']['peak_rss_bytes'] / 2**30:.0f} GiB target.",
        ]
    s = data["settings"]
    rows += [
        "",
        f"{data['base']['samples']:,} real labelled samples repeated to each size; default network, batch {s['batch_size']}, "
        f"{s['threads']} thread(s), {s['epochs']} epoch(s); the training process's peak RSS (VmHWM), of which {floor / mib:.0f} MiB "
        "after importing torch and the library.",
    ]
    return "\n".join(rows)


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"stream": stream_table}


if __name__ == "__main__":
    main()
