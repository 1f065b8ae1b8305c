"""Where a user waits, each time against a reference measured in the same run: the projection's
throughput against its bound, the network against a roofline, its fixed cost per call, the
projection on held-out poses against its pose-steps, the first call against the second, and the
commands' start-up against ``import torch``.

Sections (the shipped body prior; one torch thread by default, ``--threads``):

* ``bound``: pose-steps per second of each torch solver of :func:`nrdf_manifolds.project` with
  every pose active (``tol = 0``, ``--steps`` steps) over the poses per second of one bare
  forward+backward pass of the prior on the same batch (Alg. 1 noise around ``body-val``);
* ``roofline``: the network's matmul FLOPs per pose (forward, and the backward to the input: the
  same matmuls again) against a float32 matmul measured here, of the network's largest layer at
  the batch and of a square 1024 matmul (the thread's peak); the estimate is that rate over the
  FLOPs, and the ratio the bare rate over it;
* ``per_call``: milliseconds of one forward+backward at batch 1, 3, 30, 256 and 300 (rounds that
  take every batch in turn, so that a burst of load on a shared machine hits them alike),
  and each against batch 256;
* ``projection``: ``project(prior, x)`` with no options on ``--poses`` noisy ``body-test`` poses
  (Alg. 1, sigma pi/4, as ``benchmarks/denoise.py``): its wall time against its pose-steps (the
  network evaluations it made, pose by pose) at the bare forward+backward rate of the whole batch,
  measured alternately with it; the steps' distribution; the joint position error to the source
  pose (cm), before and after;
* ``first_call``: the first and the second ``project()`` of a fresh interpreter (``--fresh`` of them);
* ``startup``: ``python -c "import torch"`` (and ``torch, geoopt``) against ``nrdf --help``, every
  ``nrdf CMD --help``, ``import nrdf_manifolds`` and ``from nrdf_manifolds import NRDF, project``,
  each a fresh interpreter, in rounds.

Each timing is the fastest of rounds that take the things compared in turn (on a shared machine
the others measure its load, not the code; the medians are in the JSON too), but the first call's,
a median over fresh interpreters. Targets (ratios within this run): start-up <= 0.15x ``import torch``, ``import nrdf_manifolds``
<= 1.1x ``import torch, geoopt``; first call <= 1.2x the second; batch 1 <= 0.08x batch 256,
batch 256 >= 0.3 of the roofline (of the peak matmul); projection wall <= 1.5x its pose-steps at
the bare rate, p99 steps <= 12.

    python -m benchmarks.throughput [--batch 256 1024] [--steps 30] [--out benchmarks/results/throughput.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

import torch

from benchmarks import _provenance
from nrdf_manifolds import NRDF, PoseSet
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.optim.projection import project
from nrdf_manifolds.tasks.metrics import mpjpe, positions_cm

#: Where results go unless --out says otherwise: a working folder, not the committed
#: benchmarks/results/ (pass --out benchmarks/results/... to update those tables).
RESULTS = Path("benchmark-results")
METHODS = {
    "RDFGrad, the defaults": ("rdfgrad", {}),
    "RDFGrad Eq. 8, prop2": ("rdfgrad", dict(step_rule="rdfgrad", rgrad="prop2")),
    "Euclidean SGD + renorm": ("sgd-renorm", {}),
    "geoopt RSGD": ("rsgd", dict(lr=0.02)),
    "geoopt RAdam": ("radam", dict(lr=0.01)),
}
CALL_BATCHES = (1, 3, 30, 256, 300)
TARGETS = {
    "help_vs_import_torch": 0.15,
    "import_vs_torch_geoopt": 1.1,
    "first_vs_second_call": 1.2,
    "batch1_vs_batch256": 0.08,
    "batch256_vs_roofline": 0.3,
    "projection_wall_vs_pose_steps": 1.5,
    "projection_p99_steps": 12,
}


def _fb(prior: torch.nn.Module, x: torch.Tensor) -> Callable[[], None]:
    """One bare forward+backward pass (gradient to the poses only, the weights frozen)."""

    def run() -> None:
        xx = x.clone().requires_grad_(True)
        torch.autograd.grad(prior(xx).sum(), xx)

    return run


def _noisy(set_name: str, n: int, seed: int) -> tuple:
    """``n`` Alg. 1 noisy poses (sigma pi/4) around ``set_name``: (noisy, source), BVH convention."""
    ps = PoseSet.from_asset(set_name)
    drawn = sample(ps.quaternions, n, method="alg1", sigma=math.pi / 4, generator=torch.Generator().manual_seed(seed))
    return ps, ps.to_local(drawn.poses), ps.to_local(ps.quaternions[drawn.source])


def matmul_flops(prior: NRDF) -> float:
    """Matmul FLOPs of one pose through the network: ``2 * MACs`` of the encoders and the decoder."""
    c = prior.config
    K, H, E = c.num_joints, c.encoder_hidden, c.encoder_out
    encoder = K * ((10 + E) * H + H * E)
    widths = [K * E, *c.decoder, 1]
    decoder = sum(a * b for a, b in zip(widths[:-1], widths[1:]))
    return 2.0 * (encoder + decoder)


def bound_rows(prior: NRDF, batches: List[int], steps: int, repeats: int) -> List[Dict[str, Any]]:
    val = PoseSet.from_asset("body-val")
    rows = []
    for B in batches:
        x = val.to_local(sample(val.quaternions, B, generator=torch.Generator().manual_seed(B)).poses)
        runs = {
            name: (
                lambda method=method, options=options: project(prior, x, method=method, max_steps=steps, tol=0.0, zero_tol=0.0, **options)
            )
            for name, (method, options) in METHODS.items()
        }
        runs["bare"] = _fb(prior, x)
        times: Dict[str, List[float]] = {name: [] for name in runs}
        for name, fn in runs.items():
            warm = fn()  # warm-up
            # every pose must take every step, or the pose-steps counted below were not made
            if name != "bare" and int(warm.steps.min()) != steps:
                raise RuntimeError(f"{name}: a pose stopped before {steps} steps; the bound table needs every pose moving")
        for _ in range(repeats):  # in turn, so that load hits the bound and every method alike
            for name, fn in runs.items():
                for _ in range(5 if name == "bare" else 1):
                    t = time.perf_counter()
                    fn()
                    times[name].append(time.perf_counter() - t)
        bound = B / min(times.pop("bare"))
        for name, ts in times.items():
            rate = B * steps / min(ts)
            rows.append({"batch": B, "method": name, "pose_steps_per_s": rate, "bound_poses_per_s": bound, "ratio": rate / bound})
    return rows


def roofline(prior: NRDF, batch: int, repeats: int) -> Dict[str, Any]:
    flops = 2 * matmul_flops(prior)  # forward, and the backward to the input
    val = PoseSet.from_asset("body-val")
    x = val.to_local(sample(val.quaternions, batch, generator=torch.Generator().manual_seed(batch)).poses)
    width = prior.config.num_joints * prior.config.encoder_out
    a, w = torch.randn(batch, width), torch.randn(width, prior.config.decoder[0])
    p, q = torch.randn(1024, 1024), torch.randn(1024, 1024)
    fb = _fb(prior, x)
    times: Dict[str, List[float]] = {"network": [], "layer": [], "peak": []}
    for fn, key in ((fb, "network"), (lambda: a @ w, "layer"), (lambda: p @ q, "peak")):
        fn()
    for _ in range(repeats):  # in turn, so that load hits all three alike
        for fn, key in ((fb, "network"), (lambda: a @ w, "layer"), (lambda: p @ q, "peak")):
            t = time.perf_counter()
            fn()
            times[key].append(time.perf_counter() - t)
    med = {k: min(v) for k, v in times.items()}
    layer_rate = 2 * a.shape[0] * a.shape[1] * w.shape[1] / med["layer"]
    peak_rate = 2 * 1024**3 / med["peak"]
    rate = batch / med["network"]
    return {
        "batch": batch,
        "network_mflop_per_pose": flops / 1e6,
        "poses_per_s": rate,
        "network_gflops": rate * flops / 1e9,
        "layer_matmul_gflops": layer_rate / 1e9,
        "peak_matmul_gflops": peak_rate / 1e9,
        "roofline_poses_per_s": peak_rate / flops,
        "of_roofline": rate * flops / peak_rate,
        "of_layer_roofline": rate * flops / layer_rate,
    }


def per_call(prior: NRDF, rounds: int) -> List[Dict[str, Any]]:
    _, x, _ = _noisy("body-test", max(CALL_BATCHES), 1)
    fns = {B: _fb(prior, x[:B]) for B in CALL_BATCHES}
    times: Dict[int, List[float]] = {B: [] for B in CALL_BATCHES}
    for fn in fns.values():
        for _ in range(3):
            fn()
    for _ in range(rounds):
        for B, fn in fns.items():
            for _ in range(3 if B < 100 else 1):
                t = time.perf_counter()
                fn()
                times[B].append(time.perf_counter() - t)
    low = {B: min(v) for B, v in times.items()}
    med = {B: statistics.median(v) for B, v in times.items()}
    return [
        {
            "batch": B,
            "ms_per_call": low[B] * 1e3,
            "us_per_pose": low[B] / B * 1e6,
            "vs_batch_256": low[B] / low[256],
            "median_ms_per_call": med[B] * 1e3,
            "median_vs_batch_256": med[B] / med[256],
        }
        for B in CALL_BATCHES
    ]


def projection(prior: NRDF, n: int, repeats: int, tail_poses: int) -> Dict[str, Any]:
    ps, x, source = _noisy("body-test", n, 2)
    names = prior.joint_names
    result = project(prior, x)
    bare = _fb(prior, x)
    walls, bares = [], []
    for _ in range(repeats):  # alternately, so that load hits both alike
        t = time.perf_counter()
        result = project(prior, x)
        walls.append(time.perf_counter() - t)
        t = time.perf_counter()
        bare()
        bares.append(time.perf_counter() - t)
    wall, bare_s = min(walls), min(bares)
    # pose-steps: the network evaluations the projection made, pose by pose (each pose's steps and
    # the evaluation that stopped it)
    evaluations = int(torch.isfinite(result.history).sum())
    skeleton = ps.skeleton

    def err(a: torch.Tensor) -> float:
        return float(mpjpe(positions_cm(skeleton, names, a.double()), positions_cm(skeleton, names, source.double())).mean())

    _, xt, _ = _noisy("body-test", tail_poses, 3)
    tail = project(prior, xt).steps.double()
    q = lambda s, p: float(torch.quantile(s, p))  # noqa: E731
    return {
        "poses": n,
        "wall_s": wall,
        "median_wall_vs_pose_steps": statistics.median(walls) / (int(torch.isfinite(result.history).sum()) / n * statistics.median(bares)),
        "iterations": int(result.history.shape[0]),
        "pose_evaluations": evaluations,
        "mean_steps": float(result.steps.double().mean()),
        "bare_s_at_batch": bare_s,
        "pose_steps_at_bare_rate_s": evaluations / n * bare_s,
        "wall_vs_pose_steps": wall / (evaluations / n * bare_s),
        "source_error_cm_noisy": err(x),
        "source_error_cm_projected": err(result.poses),
        "tail_poses": tail_poses,
        "steps_median": q(tail, 0.5),
        "steps_p90": q(tail, 0.9),
        "steps_p99": q(tail, 0.99),
        "steps_max": float(tail.max()),
    }


_FIRST = """
import sys, time, torch
torch.set_num_threads({threads})
from benchmarks.throughput import _noisy
from nrdf_manifolds import NRDF, project
prior = NRDF.from_pretrained("body")
_, x, _ = _noisy("body-test", {n}, 4)
times = []
for _ in range(2):
    t = time.perf_counter()
    project(prior, x)
    times.append(time.perf_counter() - t)
print(times[0], times[1])
"""


def first_call(threads: int, n: int, fresh: int) -> Dict[str, Any]:
    code = _FIRST.format(threads=threads, n=n)
    runs = []
    for _ in range(fresh):
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=600, cwd=Path(__file__).resolve().parents[1]
        )
        first, second = map(float, out.stdout.split()[-2:])
        runs.append((first, second))
    ratios = [a / b for a, b in runs]
    return {
        "poses": n,
        "interpreters": fresh,
        "first_s": statistics.median(a for a, _ in runs),  # a fresh interpreter per run: medians
        "second_s": statistics.median(b for _, b in runs),
        "first_vs_second": statistics.median(ratios),
    }


def _command(argv: List[str]) -> float:
    t = time.perf_counter()
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, timeout=600)
    return time.perf_counter() - t


def startup(rounds: int) -> List[Dict[str, Any]]:
    from nrdf_manifolds.cli import COMMANDS

    py = sys.executable
    script = Path(py).with_name("nrdf")
    nrdf = [str(script)] if script.is_file() else [py, "-m", "nrdf_manifolds.cli"]
    cases = {
        "python -c 'import torch'": [py, "-c", "import torch"],
        "python -c 'import torch, geoopt'": [py, "-c", "import torch, geoopt"],
        "python -c 'import nrdf_manifolds'": [py, "-c", "import nrdf_manifolds"],
        "python -c 'from nrdf_manifolds import NRDF, project'": [py, "-c", "from nrdf_manifolds import NRDF, project"],
        "nrdf --help": nrdf + ["--help"],
    }
    cases.update({f"nrdf {name} --help": nrdf + [name, "--help"] for name in COMMANDS})
    times: Dict[str, List[float]] = {k: [] for k in cases}
    for argv in cases.values():
        _command(argv)  # file caches
    for _ in range(rounds):
        for name, argv in cases.items():
            times[name].append(_command(argv))
    med = {k: min(v) for k, v in times.items()}
    mid = {k: statistics.median(v) for k, v in times.items()}
    torch_s, torch_geoopt_s = med["python -c 'import torch'"], med["python -c 'import torch, geoopt'"]
    return [
        {
            "command": k,
            "s": v,
            "vs_import_torch": v / torch_s,
            "vs_import_torch_geoopt": v / torch_geoopt_s,
            "median_s": mid[k],
            "median_vs_import_torch": mid[k] / mid["python -c 'import torch'"],
        }
        for k, v in med.items()
    ]


def checks(r: Dict[str, Any]) -> Dict[str, Any]:
    """Each target of the module docstring: the measured ratio and whether it is met."""
    helps = [row for row in r["startup"] if row["command"].startswith("nrdf ")]
    imports = [row for row in r["startup"] if "nrdf_manifolds" in row["command"]]
    calls = {row["batch"]: row for row in r["per_call"]}
    measured = {
        "help_vs_import_torch": max(row["vs_import_torch"] for row in helps),
        "import_vs_torch_geoopt": max(row["vs_import_torch_geoopt"] for row in imports),
        "first_vs_second_call": r["first_call"]["first_vs_second"],
        "batch1_vs_batch256": calls[1]["vs_batch_256"],
        "batch256_vs_roofline": r["roofline"]["of_roofline"],
        "projection_wall_vs_pose_steps": r["projection"]["wall_vs_pose_steps"],
        "projection_p99_steps": r["projection"]["steps_p99"],
    }
    at_least = {"batch256_vs_roofline"}
    return {
        k: {"measured": v, "target": TARGETS[k], "met": bool(v >= TARGETS[k] if k in at_least else v <= TARGETS[k])}
        for k, v in measured.items()
    }


def report(r: Dict[str, Any], args: argparse.Namespace) -> str:
    mark = lambda ok: "met" if ok else "NOT met"  # noqa: E731
    lines = [
        f"Throughput and latency, shipped body prior, {args.threads} torch thread(s); every ratio within this run.",
        "",
        "| target | measured | target | |",
        "|---|---|---|---|",
    ] + [
        f"| {k} | {c['measured']:.3g} | {'>=' if k == 'batch256_vs_roofline' else '<='} {c['target']:g} | {mark(c['met'])} |"
        for k, c in r["checks"].items()
    ]
    lines += [
        "",
        "Timings are the fastest of interleaved rounds (the others measure the machine's load; medians are in the JSON).",
        "",
        "Start-up (fresh interpreters):",
        "",
        "| command | s | vs import torch | vs import torch, geoopt | median vs import torch |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| `{row['command']}` | {row['s']:.3f} | {row['vs_import_torch']:.3f} | {row['vs_import_torch_geoopt']:.3f} | {row['median_vs_import_torch']:.3f} |"
        for row in r["startup"]
    ]
    f = r["first_call"]
    lines += [
        "",
        f"First project() of a fresh interpreter ({f['poses']} noisy body-test poses, median of {f['interpreters']}): "
        f"{f['first_s']:.3f} s, the second {f['second_s']:.3f} s ({f['first_vs_second']:.2f}x).",
    ]
    lines += [
        "",
        "One forward+backward (gradient to the poses) per batch:",
        "",
        "| batch | ms per call | us per pose | vs batch 256 | median vs batch 256 |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {row['batch']} | {row['ms_per_call']:.2f} | {row['us_per_pose']:.1f} | {row['vs_batch_256']:.3f} | {row['median_vs_batch_256']:.3f} |"
        for row in r["per_call"]
    ]
    o = r["roofline"]
    lines += [
        "",
        f"Roofline at batch {o['batch']}: {o['network_mflop_per_pose']:.2f} MFLOP per pose (matmuls, forward and backward), "
        f"{o['poses_per_s']:,.0f} poses/s = {o['network_gflops']:.1f} GFLOP/s; a 1024 matmul runs {o['peak_matmul_gflops']:.1f} GFLOP/s "
        f"(roofline {o['roofline_poses_per_s']:,.0f} poses/s: {o['of_roofline']:.2f} of it), the network's largest layer at this batch "
        f"{o['layer_matmul_gflops']:.1f} GFLOP/s ({o['of_layer_roofline']:.2f} of that).",
    ]
    p = r["projection"]
    lines += [
        "",
        f"project() with the defaults on {p['poses']} noisy body-test poses: {p['wall_s']:.3f} s, {p['iterations']} iterations, "
        f"{p['pose_evaluations']} pose evaluations (mean {p['mean_steps']:.2f} steps); at the bare rate of the whole batch "
        f"({p['bare_s_at_batch'] * 1e3:.1f} ms per pass) they take {p['pose_steps_at_bare_rate_s']:.3f} s: {p['wall_vs_pose_steps']:.2f}x. "
        f"Source joint error {p['source_error_cm_noisy']:.2f} cm noisy, {p['source_error_cm_projected']:.2f} cm projected. "
        f"Steps on {p['tail_poses']} poses: median {p['steps_median']:g}, p90 {p['steps_p90']:g}, p99 {p['steps_p99']:.1f}, max {p['steps_max']:g}.",
    ]
    lines += [
        "",
        f"Projection throughput, {args.steps} steps with every pose active; bound: poses per second of one bare forward+backward pass on the same batch.",
        "",
        "| batch | method | pose-steps/s | bound (poses/s) | ratio |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {row['batch']} | {row['method']} | {row['pose_steps_per_s']:,.0f} | {row['bound_poses_per_s']:,.0f} | {row['ratio']:.2f} |"
        for row in r["bound"]
    ]
    return "\n".join(lines)


def main(argv: Optional[List[str]] = None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, nargs="+", default=[256, 1024], help="batches of the bound table")
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=15, help="rounds of the per-call and start-up timings")
    parser.add_argument("--poses", type=int, default=300, help="noisy body-test poses of the projection timing")
    parser.add_argument("--tail-poses", type=int, default=1000, help="noisy body-test poses of the steps' distribution")
    parser.add_argument("--fresh", type=int, default=3, help="fresh interpreters of the first-call timing")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=RESULTS / "throughput.json", help="the JSON")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))  # the subprocesses' torch too

    prior = NRDF.from_pretrained("body")
    for p in prior.parameters():
        p.requires_grad_(False)
    r: Dict[str, Any] = {}
    r["startup"] = startup(max(3, args.rounds // 3))
    r["first_call"] = first_call(args.threads, args.poses, args.fresh)
    r["per_call"] = per_call(prior, args.rounds)
    r["roofline"] = roofline(prior, 256, args.rounds)
    r["projection"] = projection(prior, args.poses, max(5, args.repeats), args.tail_poses)
    r["bound"] = bound_rows(prior, args.batch, args.steps, args.repeats)
    r["checks"] = checks(r)
    text = report(r, args)
    _provenance.write(args.out, vars(args), r)
    print(text)
    return r


# ---------------------------------------------------------------------------------------------
# Its table in the docs (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def _ok(flag: bool) -> str:
    return "yes" if flag else "**no**"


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


def throughput_table(results: Path) -> str:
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
        rows += [
            "",
            "With every pose moving ("
            + f"{s['steps']} steps"
            + "), `project()` with the defaults runs at "
            + ", ".join(f"{row['ratio']:.2f} (batch {row['batch']})" for row in bound)
            + " of a bare forward+backward pass of the prior on the same batch.",
        ]
    return "\n".join(rows)


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"throughput": throughput_table}


if __name__ == "__main__":
    main()
