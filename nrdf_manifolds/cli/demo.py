"""``nrdf demo``: the main job, with only what the package ships.

Loads the default body prior, corrupts held-out real poses (``body-test``: Bandai Namco
dataset 2, never trained on) with Alg. 1 noise, denoises them with RDFGrad and with Pose-NDF's
Euclidean SGD + renormalisation, generates poses, solves one IK case from the end effectors,
prints a results table and writes PNGs to a folder it names at the end.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any, Dict, List

from ..checks import check_finite
from ._help import HelpFormatter
from ._paths import check_output_folder


def add_parser(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser(
        "demo",
        help="denoise, generate and solve IK with the shipped body prior; print a table, write PNGs",
        description=(
            "The library's main job on the shipped data and prior: corrupt held-out real poses "
            "(body-test, Bandai Namco dataset 2) with the paper's Alg. 1 noise, project them back with "
            "RDFGrad and with Euclidean SGD + renormalisation, generate poses, complete one pose from "
            "its wrists and ankles (IK), print a results table and write PNGs."
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--out", type=Path, default=Path("nrdf-demo"), help="folder for the PNGs and results.json (created; files in it are replaced)"
    )
    p.add_argument("--poses", type=int, default=64, help="held-out poses to corrupt and denoise")
    p.add_argument("--sigma", type=float, default=0.785, help="Alg. 1 noise scale in radians (the paper's pi/4)")
    p.add_argument("--generate", type=int, default=10, help="poses to generate")
    p.add_argument("--hypotheses", type=int, default=6, help="IK solutions from different starts")
    from ..optim.settings import default_settings

    p.add_argument("--max-steps", type=int, default=None, help=f"projection steps at most (default {default_settings().max_steps})")
    p.add_argument("--seed", type=int, default=0, help="seed for the noise, the starts and the IK case")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(run=run)


def _check(args: argparse.Namespace) -> None:
    for name, most in (("poses", 10_000), ("generate", 10_000), ("hypotheses", 1000)):
        check_finite(f"--{name.replace('_', '-')}", getattr(args, name), 1, most, integer=True)
    if args.max_steps is not None:
        check_finite("--max-steps", args.max_steps, 1, 1_000_000, integer=True)
    check_finite("--sigma", args.sigma, 0, 1e6, lo_open=True)
    check_finite("--seed", args.seed, 0, 2**62, integer=True)
    check_output_folder(args.out)


def run(args: argparse.Namespace) -> int:
    _check(args)
    import torch
    from tqdm import tqdm

    from ..data import PoseSet
    from ..files import write_json
    from ..labels.knn import exact_search
    from ..labels.sampling import sample
    from ..math import pose_distance
    from ..model import load_prior
    from ..optim.settings import default_settings
    from ..tasks import denoise, generate, solve_ik
    from ..tasks.ik import visibility_mask
    from ..tasks.metrics import positions_cm
    from ..viz import draw_poses, save_figure

    torch.manual_seed(args.seed)
    stages = tqdm(total=5, desc="nrdf demo", unit="stage", disable=args.quiet)
    timings: Dict[str, float] = {}

    stages.set_postfix_str("loading")
    t0 = time.perf_counter()
    prior = load_prior("body")
    train = PoseSet.from_asset("body-train")
    test = PoseSet.from_asset("body-test")
    skeleton = prior.skeleton
    assert skeleton is not None  # the shipped body prior's checkpoint records its skeleton
    g = torch.Generator().manual_seed(args.seed)
    pick = torch.randperm(len(test), generator=g)[: args.poses]
    clean = test.local_quaternions()[pick]
    noisy_c = sample(test.quaternions[pick], len(pick), generator=g, sources=torch.arange(len(pick)), sigma=args.sigma).poses
    noisy = prior.uncenter(noisy_c)
    timings["load"] = time.perf_counter() - t0
    stages.update()

    stages.set_postfix_str("denoising")
    rows: List[Dict[str, Any]] = []
    results = {}
    for method in ("rdfgrad", "sgd-renorm"):  # first-call costs off the clock
        denoise(noisy[:4], prior, method=method, max_steps=2)
    settings = default_settings()
    for label, method in (
        (f"RDFGrad ({settings.step_rule} step, {settings.rgrad} gradient)", "rdfgrad"),
        ("Euclidean SGD + renorm (Pose-NDF)", "sgd-renorm"),
    ):
        t = time.perf_counter()
        res = denoise(noisy, prior, max_steps=args.max_steps, method=method)
        wall = time.perf_counter() - t
        results[label] = res
        # denoise() projects onto the field, so it records the field's values
        assert res.distances_before is not None and res.distances is not None
        err = (
            (positions_cm(skeleton, prior.joint_names, res.poses) - positions_cm(skeleton, prior.joint_names, clean)).norm(dim=-1).mean(-1)
        )
        rows.append(
            {
                "task": "denoise",
                "method": label,
                "steps (mean)": float(res.steps.double().mean()),
                "f before -> after (median)": f"{float(res.distances_before.median()):.3f} -> {float(res.distances.median()):.4f}",
                "to clean pose (rad, median)": float(pose_distance(res.poses, clean, "l2").median()),
                "joint error vs clean (cm)": float(err.mean()),
                "ms / pose": 1000 * wall / len(pick),
            }
        )
    noisy_err = (positions_cm(skeleton, prior.joint_names, noisy) - positions_cm(skeleton, prior.joint_names, clean)).norm(dim=-1).mean(-1)
    timings["denoise"] = sum(r["ms / pose"] for r in rows) * len(pick) / 1000
    stages.update()

    stages.set_postfix_str("generating")
    t = time.perf_counter()
    gen = generate(prior, args.generate, generator=g, data=train.local_quaternions(), max_steps=args.max_steps)
    wall = time.perf_counter() - t
    d_nn, _ = exact_search(train.local_quaternions(), gen.poses.float(), 1, norm="l2")
    rows.append(
        {
            "task": "generate",
            "method": "RDFGrad from Alg. 1 starts",
            "steps (mean)": float(gen.steps.double().mean()),
            "f before -> after (median)": f"-> {float(gen.distances.median()):.4f}",
            "to clean pose (rad, median)": float("nan"),
            "joint error vs clean (cm)": float("nan"),
            "ms / pose": 1000 * wall / args.generate,
            "dNN (rad, median)": float(d_nn.median()),
        }
    )
    timings["generate"] = wall
    stages.update()

    stages.set_postfix_str("IK")
    t = time.perf_counter()
    target_local = test.local_quaternions()[int(pick[0])]
    # a real pose, turned upright as in its clip, seen only at its wrists and ankles
    upright = test.display_rotation
    assert upright is not None  # PoseSet.__post_init__ sets it (the identity when none is given)
    observed = skeleton.forward_kinematics(test.full_quaternions(target_local[None]), root_rotations=upright[None])[0]
    visible = visibility_mask(skeleton, "end-effectors")
    ik = solve_ik(observed, visible, prior, skeleton, hypotheses=args.hypotheses, generator=g)
    wall = time.perf_counter() - t
    best = int(ik.mpjpe_cm.argmin())
    rows.append(
        {
            "task": "IK (wrists + ankles)",
            "method": "RDFGrad prior + Adam",
            "steps (mean)": float(ik.steps.double().mean()),
            "f before -> after (median)": f"-> {float(ik.prior_values.median()):.4f}" if ik.prior_values is not None else "-",
            "to clean pose (rad, median)": float(pose_distance(ik.poses, target_local[None].to(ik.poses), "l2").median()),
            "joint error vs clean (cm)": float("nan"),
            "ms / pose": 1000 * wall / args.hypotheses,
            "visible MPJPE (cm, best)": float(ik.mpjpe_cm[best]),
        }
    )
    timings["ik"] = wall
    stages.update()

    stages.set_postfix_str("plotting")
    args.out.mkdir(parents=True, exist_ok=True)
    projected_with = results[rows[0]["method"]].settings
    assert projected_with is not None  # denoise() by a projection method records its settings
    summary = {
        "rows": rows,
        "noisy joint error (cm)": float(noisy_err.mean()),
        "timings_s": timings,
        "projection_settings": projected_with.to_dict(),
    }
    from ..files import staged_paths

    names = ("denoise.png", "convergence.png", "generated.png", "ik.png", "results.json")
    with staged_paths(*(args.out / n for n in names)) as staged:  # all five or none
        _plots(
            dict(zip(names, staged)),
            skeleton,
            prior,
            test.display_rotation,
            noisy,
            results,
            gen.poses,
            ik,
            draw_poses,
            save_figure,
            positions_cm,
            clean=clean,
            observed=observed,
            visible=visible,
        )
        write_json(staged[-1], summary)  # NaN cells (not applicable) as null: strict JSON
    written = [args.out / n for n in names[:-1]]
    stages.update()
    stages.close()

    _print_table(rows, float(noisy_err.mean()), len(pick), args)
    print(f"wrote {len(written) + 1} files to {args.out.resolve()}: " + ", ".join(p.name for p in written) + ", results.json")
    return 0


def _print_table(rows: List[Dict[str, Any]], noisy_err: float, n: int, args: argparse.Namespace) -> None:
    print(
        f"\n{n} held-out poses (body-test, Bandai Namco dataset 2) with Alg. 1 noise, sigma {args.sigma:g} rad: "
        f"joint error of the noisy poses {noisy_err:.2f} cm"
    )
    cols = [
        "task",
        "method",
        "steps (mean)",
        "f before -> after (median)",
        "to clean pose (rad, median)",
        "joint error vs clean (cm)",
        "ms / pose",
    ]
    extra = sorted({k for r in rows for k in r} - set(cols))
    cols += extra

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "-" if v != v else f"{v:.3f}" if abs(v) < 100 else f"{v:.0f}"
        return str(v)

    table = [[cell(r.get(c, float("nan"))) for c in cols] for r in rows]
    widths = [max(len(c), *(len(t[i]) for t in table)) for i, c in enumerate(cols)]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths)))
    for t in table:
        print("  ".join(v.ljust(w) for v, w in zip(t, widths)))


def _plots(
    out, skeleton, prior, upright, noisy, results, generated, ik, draw_poses, save_figure, positions_cm, *, clean, observed, visible
):
    """The demo's PNGs, written to ``out[name]``; poses are drawn turned by ``upright`` (the clips' mean orientation): the
    denoised poses over their noisy inputs and the clean poses the noise was added to, the IK
    hypotheses with their targets and the true pose."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import torch

    names = prior.joint_names
    show = slice(0, 5)

    def pos(local, rot=upright):
        return positions_cm(skeleton, names, local, root_rotation=rot)

    written = []
    rdf = next(iter(results.values()))
    out_cm, clean_cm = pos(rdf.poses[show]), pos(clean[show])
    err = (out_cm - clean_cm).norm(dim=-1).mean(-1)
    fig = draw_poses(
        skeleton,
        out_cm,
        overlay=pos(noisy[show]),
        truth=clean_cm,
        legend="RDFGrad denoising: blue result, grey noisy input, green dashed the clean pose the noise was added to",
        titles=[
            f"f {float(a):.2f} -> {float(b):.3f} rad; {float(e):.1f} cm from the clean pose"
            for a, b, e in zip(rdf.distances_before[show], rdf.distances[show], err)
        ],
    )
    written.append(save_figure(fig, out["denoise.png"]))
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    for label, res in results.items():
        h = res.history.double().clone()
        for t in range(1, h.shape[0]):
            h[t] = torch.where(torch.isnan(h[t]), h[t - 1], h[t])  # stopped poses keep their value
        ax.plot(np.maximum(h.mean(1).numpy(), 1e-6), label=label)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("mean predicted distance f (rad)")
    ax.legend()
    fig.tight_layout()
    written.append(save_figure(fig, out["convergence.png"]))
    plt.close(fig)

    fig = draw_poses(skeleton, pos(generated), titles=[f"generated {i + 1}" for i in range(generated.shape[0])])
    written.append(save_figure(fig, out["generated.png"]))
    plt.close(fig)

    H = ik.poses.shape[0]
    true = torch.as_tensor(observed, dtype=torch.float32)[None].expand(H, -1, -1)
    fig = draw_poses(
        skeleton,
        ik.positions,
        truth=true,
        targets=true,
        target_mask=visible,
        legend="IK from the wrists and ankles: blue hypotheses, red x the targets, green dashed the true pose",
        titles=[f"hypothesis {h + 1}: targets missed by {float(m):.1f} cm" for h, m in enumerate(ik.mpjpe_cm)],
    )
    written.append(save_figure(fig, out["ik.png"]))
    plt.close(fig)
    return written
