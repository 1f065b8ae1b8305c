"""Pose denoising (paper Table 1) on held-out real motion capture, every method in one run.

Noisy poses: Alg. 1 samples (half-normal distances, sigma pi/4) around the held-out body sets,
``body-val`` (bandai-1 val split) and ``body-test`` (bandai-2). Each method projects them onto a
field's zero set through :func:`nrdf_manifolds.project`; the reference for the errors is the
nearest training pose (``body-train``, exact search under the L2 pose distance) of the noisy
input, as in the paper.

Columns: mean and 95th-percentile steps (a pose's steps stop at ``|f_k - f_(k-1)| < tol`` or at
``--max-steps``; ``conv`` is the share that stopped before the cap), wall time per pose,
geodesic error in global joint frames (mean over the prior's joints of the angle between the
global rotations by forward kinematics, degrees), joint-to-joint position error (cm, forward
kinematics on the Bandai skeleton, root at the origin), the final true distance to the training
set (exact search, L2 pose norm, rad) and the final predicted distance.

Rows: RDFGrad with alpha in {1, 0.5, 0.01} x {prop2, exact} x {Eq. 8, Polyak step} on the shipped
body prior; the exact field (the distance to the training poses, exhaustive nearest-neighbour
search, differentiable through the arg-min) for each label norm with RDFGrad's Eq. 8 and Polyak
steps; Euclidean SGD + renormalisation (Pose-NDF); geoopt RiemannianSGD and RiemannianAdam;
pymanopt steepest descent (backtracking line search) and conjugate gradient; the ablation models
of ``benchmarks/train.py`` projected with RDFGrad (Polyak step, exact gradient: the CLI default).

The whole table runs twice: optimising the re-centred rotations (each joint's data near the
identity; the library's convention) and the raw BVH-convention rotations, where real joints sit
near w = 0. The fields are the same (re-centring is an isometry); only what prop2 does differs.

Throughput: pose-steps per second of each torch method over the poses-per-second of one bare
forward+backward pass of the prior on the whole batch (the bound).

    python benchmarks/denoise.py [--n 128] [--max-steps 100] [--ablations /tmp/nrdf-ablations/models]

Writes ``benchmarks/results/denoise.md``, ``denoise.json`` and ``denoise.png`` (mean predicted
distance vs step, every method). The ablation models come from ``python benchmarks/train.py``
(its work folder's ``models``; the table gives their scale, and leaves out, saying so, those
that are missing).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np
import torch
from tqdm import tqdm

from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.io import atomic_path
from nrdf_manifolds.knn import PoseIndex, exact_search
from nrdf_manifolds.math.distance import joint_distance, pose_distance
from nrdf_manifolds.math.quaternion import canonicalize, qconj, qmul
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.project import project
from nrdf_manifolds.sampling import sample

RESULTS = Path(__file__).resolve().parent / "results"
ABLATIONS = ("posendf-sampler", "fm-sampler", "wo-dq", "l1-labels", "mean-labels", "finetuned")


class Centred(torch.nn.Module):
    """A prior seen from re-centred rotations ``y = conj(r) (x) x``: ``f(y) = model(r (x) y)``."""

    def __init__(self, model: torch.nn.Module, reference: torch.Tensor):
        super().__init__()
        self.model = model
        self.register_buffer("ref", reference)
        self.num_joints = reference.shape[0]

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        return self.model(qmul(self.ref.to(y), y))


class ExactField(torch.nn.Module):
    """The distance to ``poses`` under ``norm``: nearest pose by search (FAISS candidates, exact
    re-ranking, certified, exhaustive search for any query the certificate does not cover), then
    :func:`pose_distance` to it, differentiable in the query through the arg-min."""

    def __init__(self, poses: torch.Tensor, norm: str):
        super().__init__()
        self.index = PoseIndex(poses, metric=norm)
        self.poses, self.norm, self.num_joints = poses, norm, poses.shape[1]
        self._dtype = torch.nn.Parameter(torch.zeros(()), requires_grad=False)  # project() reads it

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _, idx, ok = self.index.query(x.detach(), 1, candidates=1000, return_certified=True)
        idx = idx[:, 0]
        if not bool(ok.all()):
            idx[~ok] = exact_search(self.poses, x.detach()[~ok], 1, metric=self.norm)[1][:, 0]
        return pose_distance(x, self.poses[idx].to(x), self.norm)


def _rows(prior: torch.nn.Module, exact: Dict[str, torch.nn.Module], ablations: Dict[str, torch.nn.Module]) -> List[Dict[str, Any]]:
    rows: List[Dict[str, Any]] = []
    for alpha in (1.0, 0.5, 0.01):
        for rgrad in ("prop2", "exact"):
            for step in ("rdfgrad", "polyak"):
                label = "Eq. 8" if step == "rdfgrad" else "Polyak"
                rows.append(dict(name=f"RDFGrad a={alpha:g} {rgrad} {label}", field=prior, method="rdfgrad", options=dict(alpha=alpha, rgrad=rgrad, step=step)))
    for norm, field in exact.items():
        for step in ("rdfgrad", "polyak"):
            label = "Eq. 8 a=1" if step == "rdfgrad" else "Polyak"
            rows.append(dict(name=f"exact field {norm}, RDFGrad {label}", field=field, method="rdfgrad", options=dict(step=step), exact=True))
    rows += [
        dict(name="Euclidean SGD + renorm a=1 (Pose-NDF)", field=prior, method="sgd-renorm", options=dict(alpha=1.0)),
        dict(name="Euclidean SGD + renorm a=0.5", field=prior, method="sgd-renorm", options=dict(alpha=0.5)),
        dict(name="geoopt RSGD lr=0.02", field=prior, method="rsgd", options=dict(lr=0.02)),
        dict(name="geoopt RSGD lr=0.1", field=prior, method="rsgd", options=dict(lr=0.1)),
        dict(name="geoopt RAdam lr=0.01", field=prior, method="radam", options=dict(lr=0.01)),
        dict(name="geoopt RAdam lr=0.05", field=prior, method="radam", options=dict(lr=0.05)),
        dict(name="pymanopt SD + line search", field=prior, method="pymanopt-sd", options={}),
        dict(name="pymanopt CG", field=prior, method="pymanopt-cg", options={}),
    ]
    for name, model in ablations.items():
        rows.append(dict(name=f"ablation {name}, RDFGrad Polyak", field=model, method="rdfgrad", options=dict(step="polyak")))
    return rows


def _errors(skeleton, joint_idx: List[int], local_a: torch.Tensor, local_b: torch.Tensor) -> Dict[str, torch.Tensor]:
    """Per-pose geodesic error of the global joint frames (deg) and joint position error (cm)."""
    def fk(local):
        full = torch.zeros(local.shape[0], len(skeleton), 4, dtype=torch.float64)
        full[..., 0] = 1
        full[:, joint_idx] = local.double()
        return skeleton.forward_kinematics(full, return_rotations=True)

    pa, ga = fk(local_a)
    pb, gb = fk(local_b)
    geo = joint_distance(ga[:, joint_idx], gb[:, joint_idx]).mean(-1)
    pos = torch.linalg.vector_norm(pa - pb, dim=-1).mean(-1)
    return {"geodesic_deg": torch.rad2deg(geo), "position_cm": pos}


def _bound(prior: torch.nn.Module, x: torch.Tensor, repeats: int = 10) -> float:
    """Poses per second of one bare forward+backward pass of the prior on the batch."""
    times = []
    for _ in range(repeats):
        xx = x.detach().clone().requires_grad_(True)
        t = time.perf_counter()
        prior(xx).sum().backward()
        times.append(time.perf_counter() - t)
    return x.shape[0] / float(np.median(times))


def run_table(rows, noisy: Dict[str, torch.Tensor], refs: Dict[str, torch.Tensor], centred: bool, train_local: torch.Tensor, reference: torch.Tensor,
              skeleton, joint_idx, max_steps: int, tol: float, bound: float, progress: bool,
              sources: Dict[str, torch.Tensor]) -> List[Dict[str, Any]]:
    """Every row on every noisy set. ``noisy`` holds re-centred poses, ``refs`` their nearest
    training poses and ``sources`` the held-out poses their noise was added to (both re-centred);
    each row runs in the re-centred or the raw BVH frame."""
    out = []
    for row in tqdm(rows, desc="re-centred" if centred else "raw BVH frame", disable=not progress):
        per_set, curves = {}, []
        for set_name, y in noisy.items():
            x0 = y if centred else canonicalize(qmul(reference, y))
            t = time.perf_counter()
            res = project(row["field"], x0, method=row["method"], max_steps=max_steps, tol=tol, **row["options"])
            wall = time.perf_counter() - t
            local = qmul(reference, res.poses) if centred else res.poses
            per_set[set_name] = dict(res=res, wall=wall, local=local, start=x0)
            curves.append(res.history)
        steps = torch.cat([v["res"].steps for v in per_set.values()]).double()
        local = torch.cat([v["local"] for v in per_set.values()])
        wall = sum(v["wall"] for v in per_set.values())
        ref = torch.cat([refs[s] for s in per_set])
        err = _errors(skeleton, joint_idx, local, qmul(reference, ref))
        # The pose the noise was added to: what denoising should give back. A prior that has
        # memorised its training poses does well against `ref` and badly against this.
        src = _errors(skeleton, joint_idx, local, qmul(reference, torch.cat([sources[s] for s in per_set])))
        d_true, _ = exact_search(train_local, local.float(), 1, metric="l2")
        f_final = torch.cat([v["res"].distances for v in per_set.values()]).double()
        # Pose-steps: pymanopt counts its own iterations (several cost calls each); torch methods
        # take one forward+backward per step.
        B = steps.numel()
        pose_steps_per_s = float(steps.sum()) / wall if wall > 0 else float("nan")
        T = max(c.shape[0] for c in curves)
        hist = torch.cat([_ffill(c, T) for c in curves], dim=1)
        out.append({
            "name": row["name"],
            "steps_mean": float(steps.mean()),
            "steps_p95": float(torch.quantile(steps, 0.95)),
            "converged": float((steps < max_steps).double().mean()),
            "ms_per_pose": 1000 * wall / B,
            "geodesic_deg": float(err["geodesic_deg"].mean()),
            "position_cm": float(err["position_cm"].mean()),
            "source_geodesic_deg": float(src["geodesic_deg"].mean()),
            "source_position_cm": float(src["position_cm"].mean()),
            "true_distance_mean": float(d_true.mean()),
            "true_distance_median": float(d_true.median()),
            "predicted_median": float(f_final.median()),
            "pose_steps_per_s": pose_steps_per_s,
            "throughput_ratio": pose_steps_per_s / bound if not row["method"].startswith("pymanopt") else float("nan"),
            "curve": [float(v) for v in hist.mean(1)],
        })
    return out


def _ffill(history: torch.Tensor, length: int) -> torch.Tensor:
    """History padded to ``length`` steps, each stopped pose's last value carried forward (it no
    longer moves)."""
    h = torch.cat([history.double(), history.new_full((length - history.shape[0], history.shape[1]), float("nan")).double()])
    for t in range(1, h.shape[0]):
        h[t] = torch.where(torch.isnan(h[t]), h[t - 1], h[t])
    return h


def _markdown(rows: List[Dict[str, Any]]) -> List[str]:
    lines = [
        "| method | steps mean | steps p95 | conv | ms/pose | geodesic err (deg) | joint err (cm) | source err (deg) | source joint err (cm) | true dist mean | true dist median | pred f median | pose-steps/s | / bound |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = "-" if math.isnan(r["throughput_ratio"]) else f"{r['throughput_ratio']:.2f}"
        lines.append(
            f"| {r['name']} | {r['steps_mean']:.1f} | {r['steps_p95']:.0f} | {100 * r['converged']:.0f}% | {r['ms_per_pose']:.2f} | "
            f"{r['geodesic_deg']:.2f} | {r['position_cm']:.2f} | {r['source_geodesic_deg']:.2f} | {r['source_position_cm']:.2f} | {r['true_distance_mean']:.3f} | {r['true_distance_median']:.3f} | "
            f"{r['predicted_median']:.4f} | {r['pose_steps_per_s']:,.0f} | {ratio} |"
        )
    return lines


def _plot(tables: Dict[str, List[Dict[str, Any]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nrdf_manifolds.viz import save_figure

    fig, axes = plt.subplots(1, len(tables), figsize=(8 * len(tables), 6), squeeze=False)
    for ax, (title, rows) in zip(axes[0], tables.items()):
        for r in rows:
            style = "-" if r["name"].startswith("RDFGrad") else "--" if r["name"].startswith("exact") else ":"
            ax.plot(np.maximum(r["curve"], 1e-6), style, label=r["name"], lw=1.2)
        ax.set_yscale("log")
        ax.set_xlabel("step")
        ax.set_ylabel("mean field value f (rad)")
        ax.set_title(title)
    axes[0][-1].legend(fontsize=6, ncol=2, loc="upper right")
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: Optional[List[str]] = None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=128, help="noisy poses per held-out set")
    parser.add_argument("--max-steps", type=int, default=100)
    parser.add_argument("--tol", type=float, default=1e-5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ablations", type=Path, default=Path("/tmp/nrdf-ablations/models"))
    parser.add_argument("--only-recentred", action="store_true", help="skip the raw-frame table")
    parser.add_argument("--quick", action="store_true", help="RDFGrad and baseline rows only, no exact field / pymanopt / ablations")
    parser.add_argument("--out", type=Path, default=RESULTS / "denoise.md")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)

    prior = NRDF.from_pretrained("body")
    train = PoseSet.from_asset("body-train")
    reference = train.reference
    skeleton, joint_idx = train.skeleton, train.joint_indices
    train_local = train.local_quaternions()
    g = torch.Generator().manual_seed(args.seed)
    noisy: Dict[str, torch.Tensor] = {}
    refs: Dict[str, torch.Tensor] = {}
    sources: Dict[str, torch.Tensor] = {}
    for name in ("body-val", "body-test"):
        ps = PoseSet.from_asset(name)
        if not torch.allclose(ps.reference, reference):
            raise SystemExit(f"{name} is not re-centred like body-train; rebuild the assets")
        drawn = sample(ps.quaternions, args.n, generator=g)
        noisy[name], sources[name] = drawn.poses, ps.quaternions[drawn.source]
        # the reference pose of each noisy input: its nearest training pose (re-centred frame)
        refs[name] = train.quaternions[exact_search(train.quaternions, noisy[name], 1, metric="l2")[1][:, 0]]

    ablations: Dict[str, NRDF] = {}
    missing = []
    if not args.quick:
        for name in ABLATIONS:
            folder = args.ablations / name
            if (folder / "model.safetensors").is_file():
                ablations[name] = NRDF.load(folder)
            else:
                missing.append(name)
    norms = () if args.quick else ("l2", "l1", "mean")

    tables: Dict[str, List[Dict[str, Any]]] = {}
    warm = noisy["body-val"][:8]
    for method in ("rdfgrad", "sgd-renorm", "rsgd", "radam", "pymanopt-sd"):  # first-call costs off the clock
        project(Centred(prior, reference), warm, method=method, max_steps=3)
    bound = _bound(prior, qmul(reference, torch.cat(list(noisy.values()))))
    frames = [True] if args.only_recentred else [True, False]
    for centred in frames:
        if centred:
            learned = Centred(prior, reference)
            exact = {n: ExactField(train.quaternions, n) for n in norms}
            abl = {k: Centred(m, reference) for k, m in ablations.items()}
        else:
            learned = prior
            exact = {n: ExactField(train_local, n) for n in norms}
            abl = dict(ablations)
        rows = _rows(learned, exact, abl)
        if args.quick:
            rows = [r for r in rows if not r["method"].startswith("pymanopt")]
        title = "re-centred rotations" if centred else "raw BVH rotations (joints near w = 0)"
        tables[title] = run_table(rows, noisy, refs, centred, train_local, reference, skeleton, joint_idx,
                                  args.max_steps, args.tol, bound, not args.quiet, sources)

    all_sources = torch.cat(list(sources.values()))
    noisy_source_cm = float(_errors(skeleton, joint_idx, qmul(reference, torch.cat(list(noisy.values()))), qmul(reference, all_sources))["position_cm"].mean())
    first = next(iter(tables.values()))
    best = min((r for r in first if r["name"].startswith("RDFGrad") and r["converged"] > 0.9), key=lambda r: r["steps_mean"], default=None)
    sgd = next(r for r in first if r["name"].startswith("Euclidean SGD + renorm a=1"))
    lines = [
        f"Pose denoising on held-out poses: {args.n} Alg. 1 noisy poses around each of body-val (bandai-1 val) and body-test (bandai-2),",
        f"{2 * args.n} in all; at most {args.max_steps} steps, a pose stops at |f_k - f_(k-1)| < {args.tol:g}. Errors against the nearest",
        "training pose of each noisy input, and (source err) against the held-out pose its noise was added to, the pose denoising",
        "should give back; true distance: exact search over body-train (L2 pose norm, rad).",
        f"Prior: the shipped body prior (L2 labels). Bound for the throughput ratio: {bound:,.0f} poses/s for one forward+backward pass of the prior on all {2 * args.n} poses;",
        "pose-steps/s here count only moving poses, whose batch shrinks as poses stop (small batches cost more per pose): the solvers' own",
        "overhead with the whole batch moving is measured by `benchmarks/throughput.py` (RDFGrad 0.85-0.90 of the bound).",
        "",
    ]
    if best is not None:
        lines += [
            f"Best RDFGrad row: **{best['name']}**, {best['steps_mean']:.1f} steps on average (target <= 10), "
            f"{sgd['steps_mean'] / best['steps_mean']:.1f}x fewer than Euclidean SGD + renormalisation ({sgd['steps_mean']:.1f}; target >= 4x); "
            f"joint error {best['position_cm']:.2f} cm vs {sgd['position_cm']:.2f} cm against the nearest training pose, "
            f"{best['source_position_cm']:.2f} cm vs {sgd['source_position_cm']:.2f} cm against the pose the noise was added to "
            f"(noisy inputs: {noisy_source_cm:.2f} cm).",
            "",
        ]
    if ablations:
        from nrdf_manifolds.model.checkpoint import read_config

        scales = sorted({
            (f["train_set"]["samples"], f["settings"]["epochs"])
            for f in (read_config(args.ablations / n)["provenance"]["training"] for n in ablations)
        })
        lines += [
            "Ablation models (`benchmarks/train.py`, from " + f"{args.ablations}): "
            + "; ".join(f"{n:,} training samples, {e} epochs" for n, e in scales)
            + ". With `benchmarks/train.py`'s defaults (100,000 / 12) the `finetuned` one is the shipped prior's recipe.",
            "",
        ]
    if missing:
        lines += [f"Ablation models not found in {args.ablations} (left out): {', '.join(missing)}; build them with `python benchmarks/train.py`.", ""]
    for title, rows in tables.items():
        lines += [f"## {title}", ""] + _markdown(rows) + [""]
    lines += ["![convergence](denoise.png)", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out) as tmp:
        Path(tmp).write_text("\n".join(lines))
    payload = {"settings": {k: str(v) for k, v in vars(args).items()}, "bound_poses_per_s": bound, "tables": tables}
    with atomic_path(args.out.with_suffix(".json")) as tmp:
        Path(tmp).write_text(json.dumps(payload, indent=1))
    _plot(tables, args.out.with_suffix(".png"))
    print("\n".join(lines))
    return payload


if __name__ == "__main__":
    main()
