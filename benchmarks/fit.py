"""Pose priors inside fitting (paper Table 4 and Eq. 16-18): 3-D pose from 2-D keypoints, and motion denoising
with a temporal term, on held-out real clips with exact ground truth.

**Keypoints** (Table 4's analog; 3DPW and SMPLer-X are not available here): segments of held-out clips
(``body-test``: Bandai Namco dataset 2; ``hand-val``: ManipNet ``mug3``, taken at 30 fps), each seen by a random
camera (:func:`nrdf_manifolds.tasks.fit.synthetic.random_camera`: 1920x1080, focal 1000 px, 7-14 skeleton sizes
away: 3-6 m for the body) whose 2-D keypoints get 5 px noise, 10% outliers (50-200 px off, confidence 0.3-0.7)
and 10% missing (:func:`~nrdf_manifolds.tasks.fit.synthetic.synthetic_keypoints`). The initial "prediction", a
network's stand-in: every joint rotation turned by a tangent Gaussian of 0.15 rad per component (independent per
frame), the root rotation by 0.1 rad and the root position shifted by 10 cm (body units scaled by the skeleton's
size). Every prior then refines it with :func:`~nrdf_manifolds.tasks.fit.fit_motion` (root solved for, temporal
term off: each frame on its own, as Table 4). Columns: PA-MPJPE and MPJPE (root-aligned), PCK@5 cm (after
Procrustes; 1 cm for the hand), time per frame.

**Motion denoising**: segments of held-out clips with per-frame rotation jitter (0.1 rad per tangent component
on every prior joint) and dropouts (5% of joint tracks freeze for 5-15 frames); root motion given. Rows:
per-frame projection (``project()`` defaults: today's ``nrdf denoise``), the temporal term alone, the temporal term
with each prior. Columns: MPJPE to the clean clip, acceleration error (cm/frame^2), time per frame.

Every row is a mean over segments x repeats with a 95% interval (1.96 standard errors). ``--sweep`` measures the
fit's weights on ``body-val`` clips (Bandai dataset 1, val split), which chose the defaults of
:data:`nrdf_manifolds.tasks.fit.DEFAULT_FIT`; the reported sets are never used for choosing.

    python -m benchmarks.fit [--segments 4] [--frames 60] [--repeats 2] [--baselines /tmp/nrdf-baselines]
                             [--ablations /tmp/nrdf-ablations/models] [--hand-ablations /tmp/nrdf-ablations-hand/models]
                             [--out benchmarks/results/fit.json]
    python -m benchmarks.fit --sweep --out benchmark-results/fit-sweep.json

The FM-Dis rows need ``python -m benchmarks.train --only fm-sampler`` (body) and ``python -m benchmarks.train
--prior hand --only fm-sampler`` (hand) first; the Pose-NDF-style rows ``python -m benchmarks.train_baselines``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from benchmarks import _provenance
from benchmarks.common import split_files
from nrdf_manifolds.baselines import load_baseline
from nrdf_manifolds.data import load_bvh
from nrdf_manifolds.math.quaternion import qnormalize
from nrdf_manifolds.math.sphere import sphere_exp
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.optim import project
from nrdf_manifolds.tasks.fit import DEFAULT_FIT, Keypoints2D, Rotations, fit_motion
from nrdf_manifolds.tasks.fit.clips import ClipVariables, clip_variables
from nrdf_manifolds.tasks.fit.synthetic import random_camera, synthetic_keypoints
from nrdf_manifolds.tasks.ik.problem import skeleton_scale
from nrdf_manifolds.tasks.metrics import mpjpe, pa_mpjpe, pck, unit_cm

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
RESULTS = ROOT / "benchmark-results"


# ----------------------------------------------------------------------------------------- data
def held_out_clips(setname: str) -> Tuple[str, List[Path], int]:
    """The prior's kind, the clip files and the frame step (to 30 fps) of a held-out set."""
    if setname == "body-test":
        return "body", split_files(DATA / "bandai-2", "test"), 1
    if setname == "body-val":
        return "body", split_files(DATA / "bandai-1", "val"), 1
    if setname == "hand-val":
        return "hand", [DATA / "hands" / "mug3_rightHand.bvh"], 4
    raise SystemExit(f"unknown set {setname}")


def segments(setname: str, model: NRDF, count: int, frames: int) -> List[ClipVariables]:
    """``count`` segments of ``frames`` frames (at 30 fps) from the set's clips, spread evenly over
    the clips long enough to hold one (every k-th clip, several segments per clip for the hand)."""
    kind, files, step = held_out_clips(setname)
    out: List[ClipVariables] = []
    long_enough = []
    for f in files:
        motion = load_bvh(f)
        if motion.num_frames // step >= frames:
            long_enough.append((f, motion))
    if not long_enough:
        raise SystemExit(f"{setname}: no clip has {frames} frames")
    per_clip = max(1, math.ceil(count / len(long_enough)))
    picks = long_enough[:: max(1, len(long_enough) // count)] if per_clip == 1 else long_enough
    for f, motion in picks:
        v = clip_variables(motion, model.skeleton, model.joint_names)
        span = v.poses.shape[0] // step
        for s in range(per_clip):
            first = (s * (span - frames)) // max(1, per_clip - 1) if per_clip > 1 else (span - frames) // 2
            rows = slice(first * step, (first + frames) * step, step)
            out.append(ClipVariables(v.poses[rows], v.root_rotations[rows], v.root_positions[rows], v.positions[rows], v.skeleton))
            if len(out) == count:
                return out
    return out


def jitter(q: torch.Tensor, sigma: float, g: torch.Generator) -> torch.Tensor:
    """Unit quaternions ``q (..., 4)`` turned by a tangent Gaussian of ``sigma`` per component."""
    v = sigma * torch.randn(q.shape, generator=g, dtype=q.dtype)
    v = v - (v * q).sum(-1, keepdim=True) * q
    return qnormalize(sphere_exp(q, v))


def dropouts(q: torch.Tensor, share: float, g: torch.Generator, length: Tuple[int, int] = (5, 15)) -> torch.Tensor:
    """``q (T, K, 4)`` with a share of joint tracks frozen for ``length`` frames (a tracker holding its last value)."""
    out = q.clone()
    T, K = q.shape[:2]
    starts = torch.rand(T, K, generator=g) < share / ((length[0] + length[1]) / 2)
    for t, k in starts.nonzero().tolist():
        n = int(torch.randint(length[0], length[1] + 1, (), generator=g))
        out[t : t + n, k] = out[t, k].clone()  # the slice holds row t itself
    return out


# ----------------------------------------------------------------------------------------- priors
@dataclass
class Row:
    name: str
    prior: Any
    options: Dict[str, Any]


def prior_rows(kind: str, model: NRDF, args: argparse.Namespace, notes: List[str], include_nrdf_penalty: bool = True) -> List[Row]:
    rows = [Row("no prior", "none", {})]
    for name, folder in (
        ("GMM", args.baselines / f"gmm-{kind}"),
        ("VAE (latent)", args.baselines / f"vae-{kind}"),
        ("Pose-NDF-style", args.baselines / f"posendf-{kind}"),
        ("GAN-S", args.baselines / f"gans-{kind}"),
        ("FM-Dis", (args.ablations if kind == "body" else args.hand_ablations) / "fm-sampler"),
    ):
        if folder.is_dir():
            field = name in ("Pose-NDF-style", "FM-Dis")  # distance fields: NRDF checkpoints, used as Pose-NDF does (a cost)
            rows.append(Row(name, NRDF.load(folder) if field else load_baseline(folder), {"scheme": "penalty"} if field else {}))
        else:
            notes.append(
                f"{kind}: {name} left out: no {folder.name} in {folder.parent.name} (benchmarks/train_baselines.py, benchmarks/train.py)"
            )
    if include_nrdf_penalty:
        rows.append(Row("NRDF (penalty)", None, {"scheme": "penalty"}))
    rows.append(Row("NRDF (hybrid)", None, {"scheme": "hybrid"}))
    return rows


# ----------------------------------------------------------------------------------------- tasks
def _size_cm(model: NRDF) -> Tuple[float, float]:
    return skeleton_scale(model.skeleton), unit_cm(model.skeleton)


def keypoint_case(model: NRDF, seg: ClipVariables, repeat: int) -> Dict[str, Any]:
    """Camera, keypoints and the corrupted prediction of one segment and repeat (seeded by both)."""
    s, _ = _size_cm(model)
    g = torch.Generator().manual_seed(1000 * repeat + int(seg.root_positions.sum().abs() * 1000) % 997)
    cam = random_camera(seg.positions, (7 * s, 14 * s), generator=g)
    kp, conf = synthetic_keypoints(seg.positions, cam, noise_px=5.0, outliers=0.1, outlier_px=100.0, missing=0.1, generator=g)
    init = jitter(seg.poses.double(), 0.15, g).float()
    root_r = jitter(seg.root_rotations.double()[:, None], 0.1 / math.sqrt(3), g)[:, 0].float()
    shift = torch.randn(seg.root_positions.shape, generator=g)
    root_t = seg.root_positions + (10.0 * s / 43.0) * shift / shift.norm(dim=-1, keepdim=True)
    return {"camera": cam, "keypoints": kp, "confidence": conf, "init": init, "root_r": root_r, "root_t": root_t}


def score_positions(model: NRDF, pred: torch.Tensor, truth: torch.Tensor) -> Dict[str, float]:
    _, cm = _size_cm(model)
    root = model.skeleton.roots[0]
    aligned = pred - pred[:, root : root + 1] + truth[:, root : root + 1]
    threshold = 5.0 if model.skeleton.kind != "hand" else 1.0
    return {
        "pa_mpjpe_cm": float(pa_mpjpe(pred.double(), truth.double()).mean()) * cm,
        "mpjpe_cm": float(mpjpe(aligned.double(), truth.double()).mean()) * cm,
        "pck": float(pck(pred.double(), truth.double(), threshold / cm).mean()),
    }


def run_keypoints(model: NRDF, seg: ClipVariables, case: Dict[str, Any], row: Row, settings: Dict[str, Any]) -> Dict[str, float]:
    term = Keypoints2D.of(case["camera"], range(len(model.skeleton)), case["keypoints"], case["confidence"])
    started = time.perf_counter()
    res = fit_motion(
        model,
        [term],
        strategy=row.prior,
        init_rotations=case["init"],
        init_root_rotations=case["root_r"],
        init_root_positions=case["root_t"],
        temporal_weight=0.0,
        **{**settings, **row.options},
    )
    seconds = time.perf_counter() - started
    return {
        **score_positions(model, res.positions, seg.positions),
        "ms_per_frame": 1000 * seconds / seg.poses.shape[0],
        "iterations": res.iterations,
    }


def init_scores(model: NRDF, seg: ClipVariables, case: Dict[str, Any]) -> Dict[str, float]:
    sk = model.skeleton
    x = sk.forward_kinematics(sk.fill_rotations(case["init"], model.joint_names), case["root_t"], case["root_r"])
    return {**score_positions(model, x, seg.positions), "ms_per_frame": 0.0, "iterations": 0}


def acceleration_error_cm(model: NRDF, pred: torch.Tensor, truth: torch.Tensor) -> float:
    _, cm = _size_cm(model)
    acc = lambda x: x[2:] - 2 * x[1:-1] + x[:-2]  # noqa: E731
    return float(torch.linalg.vector_norm(acc(pred.double()) - acc(truth.double()), dim=-1).mean()) * cm


def motion_case(seg: ClipVariables, repeat: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(5000 + 1000 * repeat + int(seg.root_positions.sum().abs() * 1000) % 997)
    return dropouts(jitter(seg.poses.double(), 0.1, g).float(), 0.05, g)


def run_motion(model: NRDF, seg: ClipVariables, noisy: torch.Tensor, row: Row, settings: Dict[str, Any]) -> Dict[str, float]:
    sk = model.skeleton
    started = time.perf_counter()
    if row.name == "per-frame projection":
        poses = project(model, noisy).poses.float()
    else:
        res = fit_motion(
            model,
            [Rotations.of(noisy)],
            strategy=row.prior,
            init_rotations=noisy,
            root_rotations=seg.root_rotations,
            root_positions=seg.root_positions,
            **{**settings, **row.options},
        )
        poses = res.poses
    seconds = time.perf_counter() - started
    x = sk.forward_kinematics(sk.fill_rotations(poses, model.joint_names), seg.root_positions, seg.root_rotations)
    _, cm = _size_cm(model)
    return {
        "mpjpe_cm": float(mpjpe(x.double(), seg.positions.double()).mean()) * cm,
        "accel_error_cm": acceleration_error_cm(model, x, seg.positions),
        "ms_per_frame": 1000 * seconds / seg.poses.shape[0],
    }


def summarise(values: Sequence[Dict[str, float]]) -> Dict[str, Any]:
    out: Dict[str, Any] = {"n": len(values)}
    for key in values[0]:
        arr = np.array([v[key] for v in values], dtype=float)
        out[key] = {"mean": float(arr.mean()), "ci95": float(1.96 * arr.std(ddof=1) / math.sqrt(len(arr))) if len(arr) > 1 else 0.0}
    return out


# ----------------------------------------------------------------------------------------- tables
def _cell(stat: Dict[str, float], fmt: str = "{:.2f}") -> str:
    return f"{fmt.format(stat['mean'])} ± {fmt.format(stat['ci95'])}"


def render(results: Dict[str, Any]) -> str:
    lines: List[str] = []
    for setname, rows in results.get("keypoints", {}).items():
        unit = "cm"
        lines += [
            f"**2-D keypoints, {setname}** ({rows[0]['summary']['n']} segment x repeat fits of {results['settings_frames']} frames)",
            "",
            f"| prior | PA-MPJPE ({unit}) | MPJPE ({unit}) | PCK@{'5' if setname.startswith('body') else '1'} cm | time per frame (ms) |",
            "|---|---|---|---|---|",
        ]
        for r in rows:
            s = r["summary"]
            lines.append(
                f"| {r['name']} | {_cell(s['pa_mpjpe_cm'])} | {_cell(s['mpjpe_cm'])} | {_cell(s['pck'], '{:.3f}')} | {s['ms_per_frame']['mean']:.1f} |"
            )
        lines.append("")
    for setname, rows in results.get("motion", {}).items():
        lines += [
            f"**Motion denoising, {setname}** ({rows[0]['summary']['n']} segment x repeat clips of {results['settings_frames']} frames)",
            "",
            "| method | MPJPE to the clean clip (cm) | acceleration error (cm/frame²) | time per frame (ms) |",
            "|---|---|---|---|",
        ]
        for r in rows:
            s = r["summary"]
            lines.append(
                f"| {r['name']} | {_cell(s['mpjpe_cm'])} | {_cell(s['accel_error_cm'], '{:.3f}')} | {s['ms_per_frame']['mean']:.1f} |"
            )
        lines.append("")
    left_out = sorted({n.split(": ", 1)[1].split(" left out")[0] for n in results.get("notes", []) if " left out" in n})
    if left_out:
        lines += [f"Not measured in this run (their priors were not trained on this machine): {', '.join(left_out)}.", ""]
    if "long_clip" in results:
        t = results["long_clip"]
        lines += [
            f"A {t['frames']}-frame body-test clip with the defaults ({t['threads']} torch thread{'s' if t['threads'] != 1 else ''}): keypoints fit "
            f"{t['keypoints_seconds']:.1f} s ({t['keypoints_iterations']} iterations), motion denoising {t['motion_seconds']:.1f} s.",
            "",
        ]
    return "\n".join(lines).rstrip()


def long_clip_timing(frames: int, threads: int) -> Dict[str, Any]:
    """Wall time of both tasks on a ``frames``-frame body clip (held-out body-test clips end to end)
    with the default settings and ``threads`` torch threads: the "a 1,000-frame clip in under a
    minute" check."""
    model = NRDF.from_pretrained("body")
    parts: List[ClipVariables] = []
    total = 0
    for f in held_out_clips("body-test")[1]:
        parts.append(clip_variables(load_bvh(f), model.skeleton, model.joint_names))
        total += parts[-1].poses.shape[0]
        if total >= frames:
            break
    cat = lambda name: torch.cat([getattr(v, name) for v in parts])[:frames]  # noqa: E731
    seg = ClipVariables(cat("poses"), cat("root_rotations"), cat("root_positions"), cat("positions"), model.skeleton)
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        out: Dict[str, Any] = {"frames": int(seg.poses.shape[0]), "threads": threads}
        case = keypoint_case(model, seg, 0)
        started = time.perf_counter()
        kp = run_keypoints(model, seg, case, Row("NRDF (hybrid)", None, {}), {})
        out["keypoints_seconds"] = time.perf_counter() - started
        out["keypoints_iterations"] = kp["iterations"]
        noisy = motion_case(seg, 0)
        started = time.perf_counter()
        run_motion(model, seg, noisy, Row("NRDF (hybrid)", None, {}), {})
        out["motion_seconds"] = time.perf_counter() - started
    finally:
        torch.set_num_threads(previous)
    return out


def figures(out: Path, frames: int) -> List[str]:
    """The three figures of docs/fitting.md, from the first body-test segment (seed 0): keypoints against
    the reprojected NRDF fit, the fitted skeleton against the truth, one joint's trajectory denoised per frame
    and with the temporal term."""
    from nrdf_manifolds.viz import draw_keypoint_fit, draw_poses, draw_trajectories, save_figure

    model = NRDF.from_pretrained("body")
    seg = segments("body-test", model, 1, frames)[0]
    sk = model.skeleton
    case = keypoint_case(model, seg, 0)
    term = Keypoints2D.of(case["camera"], range(len(sk)), case["keypoints"], case["confidence"])
    fit = fit_motion(
        model,
        [term],
        init_rotations=case["init"],
        init_root_rotations=case["root_r"],
        init_root_positions=case["root_t"],
        temporal_weight=0.0,
    )
    T = seg.poses.shape[0]
    shown = [0, T // 3, (2 * T) // 3, T - 1]
    uv = term.camera.project(fit.positions.double())
    names = []
    save_figure(
        draw_keypoint_fit(
            case["keypoints"], uv, case["confidence"], sk.parents, range(len(sk)), frames=shown, titles=[f"frame {t}" for t in shown]
        ),
        out.with_name(out.stem + "-keypoints.png"),
    )
    init = sk.forward_kinematics(sk.fill_rotations(case["init"], model.joint_names), case["root_t"], case["root_r"])
    both = torch.cat([init[shown], fit.positions[shown]])
    truth = seg.positions[shown].float()
    pa = [float(pa_mpjpe(x.double(), seg.positions[t].double())) for x, t in zip(both, shown + shown)]
    titles = [f"prediction, frame {t}: PA {e:.1f} cm" for t, e in zip(shown, pa[:4])] + [
        f"NRDF fit, frame {t}: PA {e:.1f} cm" for t, e in zip(shown, pa[4:])
    ]
    save_figure(
        draw_poses(sk, both, titles=titles, overlay=torch.cat([truth, truth]), columns=4), out.with_name(out.stem + "-skeleton.png")
    )
    noisy = motion_case(seg, 0)
    per_frame = project(model, noisy).poses.float()
    smooth = fit_motion(
        model, [Rotations.of(noisy)], init_rotations=noisy, root_rotations=seg.root_rotations, root_positions=seg.root_positions
    )
    fk = lambda q: sk.forward_kinematics(sk.fill_rotations(q, model.joint_names), seg.root_positions, seg.root_rotations)  # noqa: E731
    joint = sk.index("Hand_R")
    series = [seg.positions[:, joint], fk(noisy)[:, joint], fk(per_frame)[:, joint], smooth.positions[:, joint]]
    save_figure(
        draw_trajectories(
            series,
            ["clean", "noisy input", "per-frame projection", "temporal + NRDF"],
            unit="cm",
            fps=30.0,
            title="Hand_R, body-test segment: rotation jitter 0.1 rad and dropouts",
        ),
        out.with_name(out.stem + "-trajectory.png"),
    )
    names += [out.stem + s for s in ("-keypoints.png", "-skeleton.png", "-trajectory.png")]
    return names


# ----------------------------------------------------------------------------------------- main
def _evaluate(
    task: str,
    setname: str,
    model: NRDF,
    rows: List[Row],
    args: argparse.Namespace,
    settings: Dict[str, Any],
    progress: Callable[[str], None],
) -> List[Dict[str, Any]]:
    segs = segments(setname, model, args.segments, args.frames)
    table: List[Dict[str, Any]] = []
    cases = [(seg, r) for seg in segs for r in range(args.repeats)]
    if task == "keypoints":
        built = [(seg, keypoint_case(model, seg, r)) for seg, r in cases]
        table.append({"name": "initial prediction", "summary": summarise([init_scores(model, seg, c) for seg, c in built])})
        for row in rows:
            progress(f"{setname} keypoints {row.name}")
            table.append(
                {
                    "name": row.name,
                    "options": row.options,
                    "summary": summarise([run_keypoints(model, seg, c, row, settings) for seg, c in built]),
                }
            )
    else:
        built_m = [(seg, motion_case(seg, r)) for seg, r in cases]
        for row in [Row("per-frame projection", None, {})] + rows:
            progress(f"{setname} motion {row.name}")
            name = (
                row.name
                if row.name == "per-frame projection"
                else ("temporal term only" if row.name == "no prior" else f"temporal + {row.name}")
            )
            table.append(
                {
                    "name": name,
                    "options": row.options,
                    "summary": summarise([run_motion(model, seg, n, row, settings) for seg, n in built_m]),
                }
            )
    return table


def main(argv: Optional[List[str]] = None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sets", nargs="+", default=["body-test", "hand-val"])
    parser.add_argument("--tasks", nargs="+", choices=("keypoints", "motion"), default=["keypoints", "motion"])
    parser.add_argument("--segments", type=int, default=4, help="clip segments per set")
    parser.add_argument("--frames", type=int, default=60, help="frames per segment (30 fps)")
    parser.add_argument("--repeats", type=int, default=2, help="noise draws per segment")
    parser.add_argument("--baselines", type=Path, default=Path("/tmp/nrdf-baselines"))
    parser.add_argument("--ablations", type=Path, default=Path("/tmp/nrdf-ablations/models"), help="benchmarks.train's models (body)")
    parser.add_argument(
        "--hand-ablations", type=Path, default=Path("/tmp/nrdf-ablations-hand/models"), help="benchmarks.train --prior hand's models"
    )
    parser.add_argument("--only", nargs="+", default=None, help="prior rows to run (default all)")
    parser.add_argument("--max-iters", type=int, default=None)
    parser.add_argument("--figures", action=argparse.BooleanOptionalAction, default=True, help="draw the docs' three figures beside OUT")
    parser.add_argument("--long-clip", type=int, default=1000, help="frames of the whole-clip timing (0: skip)")
    parser.add_argument("--sweep", action="store_true", help="measure weights on body-val (how the defaults were chosen)")
    parser.add_argument("--out", type=Path, default=RESULTS / "fit.json", help="the JSON")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    notes: List[str] = []
    results: Dict[str, Any] = {"settings_frames": args.frames, "defaults": DEFAULT_FIT.__dict__}
    settings: Dict[str, Any] = {} if args.max_iters is None else {"max_steps": args.max_iters}
    log = lambda m: print(f"[{time.strftime('%H:%M:%S')}] {m}", flush=True)  # noqa: E731
    if args.sweep:
        results.update(sweep(args, log))
    else:
        for setname in args.sets:
            kind = setname.split("-")[0]
            model = NRDF.from_pretrained(kind)
            rows = prior_rows(kind, model, args, notes)
            if args.only:
                rows = [r for r in rows if r.name in args.only]
            for task in args.tasks:
                results.setdefault(task, {})[setname] = _evaluate(task, setname, model, rows, args, settings, log)
        if args.figures:
            log("figures")
            results["figures"] = figures(args.out, args.frames)
        if args.long_clip:
            log(f"timing a {args.long_clip}-frame clip")
            results["long_clip"] = long_clip_timing(args.long_clip, threads=1)  # one thread: what 2 busy cores surely give
    results["notes"] = notes
    text = render(results) if not args.sweep else render_sweep(results)
    _provenance.write(args.out, vars(args), results)
    print(text)
    return results


def sweep(args: argparse.Namespace, log: Callable[[str], None]) -> Dict[str, Any]:
    """The weights of the fit on body-val (the defaults' source)."""
    model = NRDF.from_pretrained("body")
    out: Dict[str, Any] = {"sweep": []}
    grid = [("keypoints", {"scheme": "hybrid", "prior_weight": w}) for w in (0.5, 1.0)]
    grid += [("keypoints", {"scheme": "penalty", "prior_weight": w}) for w in (0.03, 0.1, 0.3)]
    grid += [("motion", {"scheme": "hybrid", "temporal_weight": 1.0, "prior_weight": w}) for w in (0.25, 0.5, 1.0)]
    grid += [("motion", {"scheme": "hybrid", "temporal_weight": t, "prior_weight": 0.5}) for t in (0.3, 3.0)]
    grid += [("motion", {"scheme": "penalty", "temporal_weight": 1.0, "prior_weight": 0.1})]
    for task, opts in grid:
        log(f"sweep {task} {opts}")
        row = Row("NRDF", None, opts)
        table = _evaluate(task, "body-val", model, [row], args, {} if args.max_iters is None else {"max_steps": args.max_iters}, log)
        out["sweep"].append({"task": task, "options": opts, "summary": table[-1]["summary"], "baseline": table[0]})
    return out


def render_sweep(results: Dict[str, Any]) -> str:
    lines = ["| task | options | PA-MPJPE or MPJPE (cm) | acceleration error (cm/frame²) | time per frame (ms) |", "|---|---|---|---|---|"]
    for r in results["sweep"]:
        s = r["summary"]
        main_err = s.get("pa_mpjpe_cm", s.get("mpjpe_cm"))
        acc = s.get("accel_error_cm")
        lines.append(
            f"| {r['task']} | {r['options']} | {_cell(main_err)} | {_cell(acc, '{:.3f}') if acc else '-'} | {s['ms_per_frame']['mean']:.1f} |"
        )
    first = results["sweep"][0]["summary"]["n"]
    lines += [
        "",
        f"body-val, {first} segments of {results['settings_frames']} frames per row (keypoints: PA-MPJPE; motion: MPJPE to the clean "
        "clip); the times come from a machine shared with other jobs and compare only within this table.",
    ]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# Its tables in the docs (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def fit_table(results: Path) -> str:
    """The fitting benchmark's tables (``fit.json``: 2-D keypoints and motion denoising per set)."""
    return render(json.loads((results / "fit.json").read_text())["results"])


def fit_sweep_table(results: Path) -> str:
    """The fit's weights on body-val (``fit_sweep.json``), which chose :data:`~nrdf_manifolds.tasks.fit.DEFAULT_FIT`."""
    return render_sweep(json.loads((results / "fit_sweep.json").read_text())["results"])


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"fit": fit_table, "fit-sweep": fit_sweep_table}


if __name__ == "__main__":
    main()
