"""Pose denoising (paper Table 1) on held-out real motion capture, every method in one run.

Noisy poses: Alg. 1 samples (half-normal distances, sigma pi/4), ``--n`` around each held-out set:
``body-val`` (bandai-1 val split) and ``body-test`` (bandai-2) for the shipped body prior,
``hand-val`` for the shipped hand prior (``hand-train`` is its training set; there is no hand
test set). Each set's noise comes from its own generator (``--seed`` and the set's name), so a
set's poses do not depend on which priors run. Each method projects them onto a field's zero set
through :func:`nrdf_manifolds.project`; the reference for the errors is the nearest training pose
(``body-train`` / ``hand-train``, exact search under the L2 pose distance) of the noisy input, as
in the paper, and (``source``) the held-out pose the noise was added to, the pose denoising
should give back. Every number is reported per held-out set.

Columns: mean and 95th-percentile steps (``conv`` is the share that stopped before the row's
``max_steps``), wall time per pose, geodesic error in global joint frames (mean over the prior's
joints of the angle between the global rotations by forward kinematics, degrees), joint-to-joint
position error (cm, forward kinematics, root at the origin, :func:`nrdf_manifolds.tasks.metrics.unit_cm`
per skeleton), the final true distance to the training set (exact search, L2 pose norm, rad) and
the final predicted distance.

Rows, each on the prior of the set:

* ``project() defaults``: ``project(field, x)`` with no options at all
  (:func:`~nrdf_manifolds.optim.settings.default_settings`, recorded in the JSON), and the same
  under the paper's stopping rule alone (``stop_on_zero=False``);
* ``paper (Eq. 8, a=1, prop2)``: ``settings="paper"``;
* RDFGrad with lr in {1, 0.5, 0.01} x rgrad {prop2, exact} x step {Eq. 8, Polyak, Polyak-secant};
* the exact field (the distance to the training poses, exhaustive nearest-neighbour search,
  differentiable through the arg-min) for each label norm with RDFGrad's Eq. 8 and Polyak steps;
* Euclidean SGD + renormalisation (Pose-NDF, lr 1, also under the paper's stopping rule alone;
  lr 0.5); geoopt RiemannianSGD and RiemannianAdam; pymanopt steepest descent (backtracking line
  search) and conjugate gradient;
* body only: the ablation models of ``benchmarks/train.py`` projected with ``project()``'s
  defaults;
* the comparators of the paper's Table 1 that map a noisy pose to a clean one by their own
  procedure (:meth:`~nrdf_manifolds.baselines.PosePrior.denoise`), trained by
  ``benchmarks/train_baselines.py`` into ``--baselines``: gradient prediction w/o time and FM-Grad
  (unit steps of 0.01 rad along the predicted direction, the paper's settings) and GFPose-Q (the
  probability-flow ODE from the noisy pose). Their ``steps`` are network evaluations; they have
  no distance, so ``pred f`` is ``-``; they run once (re-centred table; they re-centre internally).

Every row but the preset row and the ``(paper's stopping rule)`` rows uses the library's default
stopping rule. ``--max-steps`` / ``--tol`` (development runs only) override it for every row but
the ``project() defaults`` rows and the preset row, which always run exactly as a user's call does.

Each set's table runs in the re-centred rotations (each joint's data near the identity); the body
sets' also in the raw BVH-convention rotations, where real joints sit near w = 0 (the fields are
the same, re-centring being an isometry; only what prop2 does differs). The summary (the denoising
targets, per held-out set: ``MAX_STEPS_TARGET``, ``RATIO_TARGET``) comes from the re-centred table: the exact-gradient default and SGD +
renorm are equivariant under the isometry, so they match the literal call on BVH-frame poses.

Throughput: pose-steps per second of each torch method over the poses-per-second of one bare
forward+backward pass of the prior on the set's whole batch (the bound).

    python -m benchmarks.denoise [--priors body hand] [--n 128] [--ablations /tmp/nrdf-ablations/models] [--baselines /tmp/nrdf-baselines]

Writes ``benchmark-results/denoise.json`` (``--out``: ``summary`` per held-out set, every
table) and ``denoise.png`` (mean predicted distance vs step, every method, one panel per set and
frame). The ablation models come from ``python -m benchmarks.train`` (its work folder's
``models``; the table gives their scale, and leaves out, saying so, those that are missing).
"""

from __future__ import annotations

import argparse
import json
import math
import time
import zlib
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

import numpy as np
import torch
from tqdm import tqdm

from benchmarks import _provenance
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.files import atomic_path
from nrdf_manifolds.labels.knn import PoseIndex, exact_search
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.math.distance import joint_distance, pose_distance
from nrdf_manifolds.math.quaternion import canonicalize, qmul
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.optim.projection import project
from nrdf_manifolds.optim.settings import default_settings
from nrdf_manifolds.tasks.metrics import unit_cm

#: Where results go unless --out says otherwise: a working folder, not the committed
#: benchmarks/results/ (pass --out benchmarks/results/... to update those tables).
RESULTS = Path("benchmark-results")
ABLATIONS = ("posendf-sampler", "fm-sampler", "wo-dq", "l1-labels", "mean-labels", "finetuned")
#: Table 1 comparators with a denoising procedure of their own: folder prefix -> row name.
COMPARATORS = {"gradpred": "gradient prediction w/o time", "fmgrad": "FM-Grad (w/ time)", "gfposeq": "GFPose-Q"}
BASELINE = "baseline"  # the `method` of a comparator row: prior.denoise(), not project()

#: Held-out sets per prior, and the role each plays for the denoising targets below.
HELD_OUT = {"body": ("body-val", "body-test"), "hand": ("hand-val",)}
ROLES = {"body-val": "reported", "body-test": "target", "hand-val": "target"}
DESCRIPTIONS = {"body-val": "bandai-1 val split", "body-test": "bandai-2", "hand-val": "ManipNet val clip"}
FRAMES = {"recentred": "re-centred rotations", "raw": "raw BVH rotations (joints near w = 0)"}

DEFAULT_ROW = "project() defaults"
PAPER_ROW = "paper (Eq. 8, a=1, prop2)"
SGD_ROW = "Euclidean SGD + renorm lr=1 (Pose-NDF)"
POSENDF_ROW = "Pose-NDF-style: posendf-sampler field, SGD + renorm lr=1"
PAPER_RULE = " (paper's stopping rule)"

#: The denoising targets for ``project(prior, noisy)`` with no options: mean steps at most ``MAX_STEPS_TARGET``,
#: at least ``RATIO_TARGET`` times fewer than Euclidean SGD + renormalisation, and a source joint error no worse than its.
MAX_STEPS_TARGET, RATIO_TARGET = 5.0, 6.0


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
        self.index = PoseIndex(poses, norm=norm)
        self.poses, self.norm, self.num_joints = poses, norm, poses.shape[1]
        self._dtype = torch.nn.Parameter(torch.zeros(()), requires_grad=False)  # project() reads it

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _, idx, ok = self.index.query(x.detach(), 1, candidates=1000, return_certified=True)
        idx = idx[:, 0]
        if not bool(ok.all()):
            idx[~ok] = exact_search(self.poses, x.detach()[~ok], 1, norm=self.norm)[1][:, 0]
        return pose_distance(x, self.poses[idx].to(x), self.norm)


@dataclass
class Prior:
    """A shipped prior, its training set and its held-out noisy poses (re-centred frame)."""

    name: str
    model: NRDF
    train: PoseSet
    unit: float  # cm per skeleton offset unit
    noisy: Dict[str, torch.Tensor] = dataclass_field(default_factory=dict)
    refs: Dict[str, torch.Tensor] = dataclass_field(default_factory=dict)  # nearest training pose of each noisy input
    sources: Dict[str, torch.Tensor] = dataclass_field(default_factory=dict)  # held-out pose its noise was added to

    @property
    def reference(self) -> torch.Tensor:
        return self.train.reference


def _rows(
    prior: torch.nn.Module,
    exact: Dict[str, torch.nn.Module],
    ablations: Dict[str, torch.nn.Module],
    comparators: Optional[Dict[str, Any]] = None,
) -> List[Dict[str, Any]]:
    """Every row: ``kwargs`` go to ``project`` as given; ``capped`` rows also take ``--max-steps``
    / ``--tol`` when those are set (the others run exactly as a user's call does)."""

    def row(name, field, method="rdfgrad", capped=True, **kwargs):
        return dict(name=name, field=field, method=method, kwargs=kwargs, capped=capped)

    rows = [
        row(DEFAULT_ROW, prior, capped=False),
        row(DEFAULT_ROW + PAPER_RULE, prior, capped=False, stop_on_zero=False),
        row(PAPER_ROW, prior, capped=False, settings="paper"),
    ]
    for lr in (1.0, 0.5, 0.01):
        for rgrad in ("prop2", "exact"):
            for step in ("rdfgrad", "polyak", "polyak-secant"):
                label = {"rdfgrad": "Eq. 8", "polyak": "Polyak", "polyak-secant": "Polyak-secant"}[step]
                rows.append(row(f"RDFGrad lr={lr:g} {rgrad} {label}", prior, lr=lr, rgrad=rgrad, step_rule=step))
    for norm, field in exact.items():
        rows.append(row(f"exact field {norm}, RDFGrad Eq. 8 lr=1", field, step_rule="rdfgrad", lr=1.0))
        rows.append(row(f"exact field {norm}, RDFGrad Polyak", field, step_rule="polyak"))
    rows += [
        row(SGD_ROW, prior, "sgd-renorm", lr=1.0),
        row(SGD_ROW + PAPER_RULE, prior, "sgd-renorm", lr=1.0, stop_on_zero=False),
        row("Euclidean SGD + renorm lr=0.5", prior, "sgd-renorm", lr=0.5),
        row("geoopt RSGD lr=0.02", prior, "rsgd", lr=0.02),
        row("geoopt RSGD lr=0.1", prior, "rsgd", lr=0.1),
        row("geoopt RAdam lr=0.01", prior, "radam", lr=0.01),
        row("geoopt RAdam lr=0.05", prior, "radam", lr=0.05),
        row("pymanopt SD + line search", prior, "pymanopt-sd"),
        row("pymanopt CG", prior, "pymanopt-cg"),
    ]
    for name, model in ablations.items():
        rows.append(row(f"ablation {name}, project() defaults", model))
    if "posendf-sampler" in ablations:  # Pose-NDF as the paper runs it: its sampler's field, Euclidean SGD + renorm
        rows.append(row(POSENDF_ROW, ablations["posendf-sampler"], "sgd-renorm", lr=1.0))
    for name, model in (comparators or {}).items():
        rows.append(row(name, model, BASELINE, capped=False))
    return rows


def _errors(skeleton, joint_idx: List[int], unit: float, local_a: torch.Tensor, local_b: torch.Tensor) -> Dict[str, torch.Tensor]:
    """Per-pose geodesic error of the global joint frames (deg) and joint position error (cm)."""

    def fk(local):
        full = torch.zeros(local.shape[0], len(skeleton), 4, dtype=torch.float64)
        full[..., 0] = 1
        full[:, joint_idx] = local.double()
        return skeleton.forward_kinematics(full, return_rotations=True)

    pa, ga = fk(local_a)
    pb, gb = fk(local_b)
    geo = joint_distance(ga[:, joint_idx], gb[:, joint_idx]).mean(-1)
    pos = torch.linalg.vector_norm(pa - pb, dim=-1).mean(-1) * unit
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


def run_table(rows, prior: Prior, set_name: str, centred: bool, cap: Dict[str, Any], bound: float, progress: bool) -> List[Dict[str, Any]]:
    """Every row on one held-out set's noisy poses (stored re-centred), run in the re-centred or
    the raw BVH frame; errors against the nearest training pose and the source pose."""
    reference, train = prior.reference, prior.train
    skeleton, joint_idx = train.skeleton, train.joint_indices
    train_local = train.local_quaternions()
    y = prior.noisy[set_name]
    ref_local = qmul(reference, prior.refs[set_name])
    # The pose the noise was added to: what denoising should give back. A prior that has
    # memorised its training poses does well against `ref` and badly against this.
    src_local = qmul(reference, prior.sources[set_name])
    x0 = y if centred else canonicalize(qmul(reference, y))
    out = []
    for row in tqdm(rows, desc=f"{set_name}, {'re-centred' if centred else 'raw BVH frame'}", disable=not progress):
        kwargs = dict(row["kwargs"], **(cap if row["capped"] else {}))
        t = time.perf_counter()
        if row["method"] == BASELINE:  # its own procedure, on BVH-convention poses
            res = row["field"].denoise(qmul(reference, y), generator=torch.Generator().manual_seed(0))
            wall = time.perf_counter() - t
            local, method, settings, max_steps = res.poses, res.method, {"max_steps": res.max_steps}, res.max_steps
            f_final, curve = torch.full((y.shape[0],), float("nan"), dtype=torch.float64), None
        else:
            res = project(row["field"], x0, method=row["method"], **kwargs)
            wall = time.perf_counter() - t
            local = qmul(reference, res.poses) if centred else res.poses
            method, settings, max_steps = res.method, res.settings.to_dict(), res.settings.max_steps
            f_final = res.distances.double()
            curve = [float(v) for v in _ffill(res.history, res.history.shape[0]).mean(1)]
        steps = res.steps.double()
        err = _errors(skeleton, joint_idx, prior.unit, local, ref_local)
        src = _errors(skeleton, joint_idx, prior.unit, local, src_local)
        d_true, _ = exact_search(train_local, local.float(), 1, norm="l2")
        # Pose-steps: pymanopt counts its own iterations (several cost calls each); torch methods
        # take one forward+backward per step.
        B = steps.numel()
        pose_steps_per_s = float(steps.sum()) / wall if wall > 0 else float("nan")
        out.append(
            {
                "name": row["name"],
                "method": method,
                "settings": settings,
                "steps_mean": float(steps.mean()),
                "steps_p95": float(torch.quantile(steps, 0.95)),
                # a fixed-length integration (GFPose's probability flow) has no stopping rule to meet
                "converged": float("nan") if method == "probability-flow" else float((res.steps < max_steps).double().mean()),
                "ms_per_pose": 1000 * wall / B,
                "geodesic_deg": float(err["geodesic_deg"].mean()),
                "position_cm": float(err["position_cm"].mean()),
                "source_geodesic_deg": float(src["geodesic_deg"].mean()),
                "source_position_cm": float(src["position_cm"].mean()),
                "true_distance_mean": float(d_true.mean()),
                "true_distance_median": float(d_true.median()),
                "predicted_median": float(f_final.median()),
                "pose_steps_per_s": pose_steps_per_s,
                "throughput_ratio": pose_steps_per_s / bound if not row["method"].startswith(("pymanopt", BASELINE)) else float("nan"),
                "curve": curve,
            }
        )
    return out


def _ffill(history: torch.Tensor, length: int) -> torch.Tensor:
    """History padded to ``length`` steps, each stopped pose's last value carried forward (it no
    longer moves)."""
    h = torch.cat([history.double(), history.new_full((length - history.shape[0], history.shape[1]), float("nan")).double()])
    for t in range(1, h.shape[0]):
        h[t] = torch.where(torch.isnan(h[t]), h[t - 1], h[t])
    return h


def _summary(rows: List[Dict[str, Any]], set_name: str, prior: str, n: int, noisy_source_cm: float) -> Dict[str, Any]:
    """The denoising targets' numbers on one held-out set, from its re-centred table."""
    by = {r["name"]: r for r in rows}
    d, s = by[DEFAULT_ROW], by[SGD_ROW]
    ratio = s["steps_mean"] / d["steps_mean"] if d["steps_mean"] > 0 else None
    met = {
        "steps_le_5": d["steps_mean"] <= MAX_STEPS_TARGET,
        "ratio_ge_6": ratio is None or ratio >= RATIO_TARGET,
        "source_le_sgd": d["source_position_cm"] <= s["source_position_cm"],
    }
    return {
        "prior": prior,
        "role": ROLES[set_name],
        "n": n,
        "default_steps": d["steps_mean"],
        "sgd_steps": s["steps_mean"],
        "ratio": ratio,
        "default_source_cm": d["source_position_cm"],
        "sgd_source_cm": s["source_position_cm"],
        "noisy_source_cm": noisy_source_cm,
        "default_steps_paper_rule": by[DEFAULT_ROW + PAPER_RULE]["steps_mean"],
        "sgd_steps_paper_rule": by[SGD_ROW + PAPER_RULE]["steps_mean"],
        "default_settings": d["settings"],
        "targets_met": met,
        "all_targets_met": all(met.values()),
    }


def _summary_line(set_name: str, s: Dict[str, Any]) -> str:
    def mark(ok: bool) -> str:
        return "met" if ok else "**not met**"

    met = s["targets_met"]
    ratio = "inf" if s["ratio"] is None else f"{s['ratio']:.1f}"
    role = "a target set" if s["role"] == "target" else "reported, not a target set"
    return (
        f"- **{set_name}** ({s['prior']} prior, {s['n']} poses; {role}): `project()` defaults take "
        f"{s['default_steps']:.2f} steps on average (target <= {MAX_STEPS_TARGET:g}: {mark(met['steps_le_5'])}), "
        f"Euclidean SGD + renorm lr 1 {s['sgd_steps']:.2f}: {ratio}x fewer (target >= {RATIO_TARGET:g}x: {mark(met['ratio_ge_6'])}); "
        f"source joint error {s['default_source_cm']:.2f} cm vs SGD + renorm's {s['sgd_source_cm']:.2f} cm "
        f"(target: no worse: {mark(met['source_le_sgd'])}; noisy inputs {s['noisy_source_cm']:.2f} cm). "
        f"Under the paper's stopping rule alone: {s['default_steps_paper_rule']:.2f} and {s['sgd_steps_paper_rule']:.2f} steps."
    )


def _markdown(rows: List[Dict[str, Any]]) -> List[str]:
    lines = [
        "| method | steps mean | steps p95 | conv | ms/pose | geodesic err (deg) | joint err (cm) | source err (deg) | source joint err (cm) | true dist mean | true dist median | pred f median | pose-steps/s | / bound |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = "-" if math.isnan(r["throughput_ratio"]) else f"{r['throughput_ratio']:.2f}"
        pred = "-" if math.isnan(r["predicted_median"]) else f"{r['predicted_median']:.4f}"
        conv = "-" if math.isnan(r["converged"]) else f"{100 * r['converged']:.0f}%"
        lines.append(
            f"| {r['name']} | {r['steps_mean']:.2f} | {r['steps_p95']:.0f} | {conv} | {r['ms_per_pose']:.2f} | "
            f"{r['geodesic_deg']:.2f} | {r['position_cm']:.2f} | {r['source_geodesic_deg']:.2f} | {r['source_position_cm']:.2f} | {r['true_distance_mean']:.3f} | {r['true_distance_median']:.3f} | "
            f"{pred} | {r['pose_steps_per_s']:,.0f} | {ratio} |"
        )
    return lines


def _plot(tables: Dict[str, Dict[str, List[Dict[str, Any]]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nrdf_manifolds.viz import save_figure

    frames = [f for f in FRAMES if any(f in t for t in tables.values())]
    fig, axes = plt.subplots(len(tables), len(frames), figsize=(8 * len(frames), 5 * len(tables)), squeeze=False)
    spare = []
    for i, (set_name, per_frame) in enumerate(tables.items()):
        for j, frame in enumerate(frames):
            ax = axes[i][j]
            if frame not in per_frame:
                ax.set_axis_off()
                spare.append(ax)
                continue
            for r in per_frame[frame]:
                name = r["name"]
                if r["curve"] is None:  # a comparator: no distance to plot
                    continue
                style = "-" if name.startswith(("project()", "paper", "RDFGrad")) else "--" if name.startswith("exact") else ":"
                main_row = dict(color="k", lw=2.4) if name == DEFAULT_ROW else dict(lw=1.2)
                ax.plot(np.maximum(r["curve"], 1e-6), style, label=name, **main_row)
            ax.set_yscale("log")
            ax.set_xlabel("step")
            ax.set_ylabel("mean field value f (rad)")
            ax.set_title(f"{set_name}, {FRAMES[frame]}")
    handles, labels = axes[0][0].get_legend_handles_labels()
    if spare:  # an empty panel (the hand has no raw-frame table) holds the legend
        spare[0].legend(handles, labels, fontsize=7, ncol=2, loc="center")
        fig.tight_layout()
    else:
        ncol = 4
        legend_in = 0.3 + 0.15 * math.ceil(len(labels) / ncol)  # inches: one line of 7 pt text per row
        fig.set_figheight(fig.get_figheight() + legend_in)
        fig.tight_layout(rect=(0, legend_in / fig.get_figheight(), 1, 1))
        fig.legend(handles, labels, fontsize=7, ncol=ncol, loc="lower center")
    save_figure(fig, path)


def _set_seed(seed: int, set_name: str) -> int:
    return zlib.crc32(f"{set_name}:{seed}".encode())


def _load_prior(name: str, n: int, seed: int) -> Prior:
    train = PoseSet.from_asset(f"{name}-train")
    prior = Prior(name, NRDF.from_pretrained(name), train, unit_cm(train.skeleton))
    for set_name in HELD_OUT[name]:
        ps = PoseSet.from_asset(set_name)
        if not torch.allclose(ps.reference, train.reference):
            raise SystemExit(f"{set_name} is not re-centred like {name}-train; rebuild the assets")
        g = torch.Generator().manual_seed(_set_seed(seed, set_name))
        drawn = sample(ps.quaternions, n, method="alg1", sigma=math.pi / 4, generator=g)
        prior.noisy[set_name], prior.sources[set_name] = drawn.poses, ps.quaternions[drawn.source]
        # the reference pose of each noisy input: its nearest training pose (re-centred frame)
        prior.refs[set_name] = train.quaternions[exact_search(train.quaternions, drawn.poses, 1, norm="l2")[1][:, 0]]
    return prior


def main(argv: Optional[List[str]] = None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--priors", nargs="+", choices=list(HELD_OUT), default=list(HELD_OUT), help="shipped priors to run (default both)")
    parser.add_argument("--n", type=int, default=128, help="noisy poses per held-out set")
    parser.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="development runs: cap every row but the project() defaults and preset rows (default: the library's, %d)"
        % default_settings().max_steps,
    )
    parser.add_argument(
        "--tol",
        type=float,
        default=None,
        help="development runs: tolerance of every row but the project() defaults and preset rows (default: the library's, %g)"
        % default_settings().tol,
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--ablations", type=Path, default=Path("/tmp/nrdf-ablations/models"), help="body ablation models (benchmarks/train.py)"
    )
    parser.add_argument(
        "--baselines", type=Path, default=Path("/tmp/nrdf-baselines"), help="Table 1 comparators (benchmarks/train_baselines.py)"
    )
    parser.add_argument("--only-recentred", action="store_true", help="skip the body's raw-frame tables")
    parser.add_argument("--quick", action="store_true", help="RDFGrad and baseline rows only, no exact field / pymanopt / ablations")
    parser.add_argument("--out", type=Path, default=RESULTS / "denoise.json", help="the JSON (the .png beside it)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    priors_wanted = list(dict.fromkeys(args.priors))
    cap = {k: v for k, v in (("max_steps", args.max_steps), ("tol", args.tol)) if v is not None}

    ablations: Dict[str, NRDF] = {}
    missing: List[str] = []
    if "body" in priors_wanted and not args.quick:
        for name in ABLATIONS:
            folder = args.ablations / name
            if (folder / "model.safetensors").is_file():
                ablations[name] = NRDF.load(folder)
            else:
                missing.append(name)
    norms = () if args.quick else ("l2", "l1", "mean")
    comparators: Dict[str, Dict[str, Any]] = {}
    if not args.quick:
        from nrdf_manifolds.baselines import load_baseline

        for prior_name in priors_wanted:
            comparators[prior_name] = {}
            for prefix, label in COMPARATORS.items():
                folder = args.baselines / f"{prefix}-{prior_name}"
                if (folder / "config.json").is_file():
                    comparators[prior_name][label] = load_baseline(folder)
                else:
                    missing.append(f"{prefix}-{prior_name}")

    tables: Dict[str, Dict[str, List[Dict[str, Any]]]] = {}
    sets: Dict[str, Dict[str, Any]] = {}
    summary: Dict[str, Dict[str, Any]] = {}
    for prior_name in priors_wanted:
        prior = _load_prior(prior_name, args.n, args.seed)
        reference, train = prior.reference, prior.train
        centred_prior = Centred(prior.model, reference)
        warm = next(iter(prior.noisy.values()))[:8]
        for method in ("rdfgrad", "sgd-renorm", "rsgd", "radam", "pymanopt-sd"):  # first-call costs off the clock
            project(centred_prior, warm, method=method, max_steps=3)
        frames = ["recentred"] + ([] if args.only_recentred or prior_name != "body" else ["raw"])
        for frame in frames:
            if frame == "recentred":
                learned = centred_prior
                exact = {n: ExactField(train.quaternions, n) for n in norms}
                abl = {k: Centred(m, reference) for k, m in ablations.items()} if prior_name == "body" else {}
            else:
                learned = prior.model
                exact = {n: ExactField(train.local_quaternions(), n) for n in norms}
                abl = dict(ablations) if prior_name == "body" else {}
            rows = _rows(learned, exact, abl, comparators.get(prior_name) if frame == "recentred" else None)
            if args.quick:
                rows = [r for r in rows if not r["method"].startswith("pymanopt")]
            for set_name in HELD_OUT[prior_name]:
                if set_name not in sets:
                    y = prior.noisy[set_name]
                    noisy_err = _errors(
                        train.skeleton, train.joint_indices, prior.unit, qmul(reference, y), qmul(reference, prior.sources[set_name])
                    )
                    sets[set_name] = {
                        "prior": prior_name,
                        "role": ROLES[set_name],
                        "n": int(y.shape[0]),
                        "train_set": f"{prior_name}-train",
                        "unit_cm": prior.unit,
                        "noisy_source_cm": float(noisy_err["position_cm"].mean()),
                        "noisy_source_deg": float(noisy_err["geodesic_deg"].mean()),
                        "bound_poses_per_s": _bound(prior.model, qmul(reference, y)),
                    }
                tables.setdefault(set_name, {})[frame] = run_table(
                    rows, prior, set_name, frame == "recentred", cap, sets[set_name]["bound_poses_per_s"], not args.quiet
                )
        for set_name in HELD_OUT[prior_name]:
            summary[set_name] = _summary(
                tables[set_name]["recentred"], set_name, prior_name, sets[set_name]["n"], sets[set_name]["noisy_source_cm"]
            )

    lib = default_settings()
    set_list = "; ".join(f"{s} ({DESCRIPTIONS[s]}, {v['prior']} prior, trained on {v['train_set']})" for s, v in sets.items())
    lines = [
        "# Pose denoising (paper Table 1)",
        "",
        f"{args.n} Alg. 1 noisy poses (half-normal distances, sigma pi/4) around each held-out set: {set_list}.",
        "Errors against the nearest training pose of each noisy input, and (source err) against the held-out pose its noise was added to, the pose denoising",
        "should give back; joint errors in cm (forward kinematics, root at the origin); true distance: exact search over the prior's training set (L2 pose norm, rad).",
        f"Stopping: `project()` defaults ({lib.step_rule} step, {lib.rgrad} gradient, lr {lib.lr:g}) stop a pose at |f_k - f_(k-1)| < {lib.tol:g} or f_k < {lib.zero_tol:g} rad,",
        f'at most {lib.max_steps} steps; every row uses that rule but the preset row (`settings="paper"`: the first criterion alone) and the rows marked',
        "\"(paper's stopping rule)\" (`stop_on_zero=False`). `conv`: the share of poses that stopped before the row's step cap.",
        "Throughput: pose-steps/s over one forward+backward pass of the prior on the set's whole batch (the bound, below); pose-steps/s here count only",
        "moving poses, whose batch shrinks as poses stop (small batches cost more per pose): the solvers' own overhead with the whole batch moving is",
        "measured by `benchmarks/throughput.py`.",
        "",
    ]
    if cap:
        lines += [
            "**Development run**: every row but the `project()` defaults rows and the preset row runs with "
            + ", ".join(f"{k} = {v:g}" for k, v in cap.items())
            + " instead of the library's default; not the benchmark.",
            "",
        ]
    lines += [
        f"## Summary (the targets: `project(prior, noisy)` with no options, mean steps <= {MAX_STEPS_TARGET:g}, >= {RATIO_TARGET:g}x fewer than Euclidean SGD + renorm, "
        "source joint error no worse than its)",
        "",
    ]
    lines += [_summary_line(s, v) for s, v in summary.items()]
    lines += [
        "",
        "From each set's re-centred table; the exact-gradient default and SGD + renorm do not depend on the frame (re-centring is an isometry they are equivariant under).",
        "",
    ]
    if ablations:
        from nrdf_manifolds.model.checkpoint import read_config

        scales = sorted(
            {
                (f["train_set"]["samples"], f["settings"]["epochs"])
                for f in (read_config(args.ablations / n)["provenance"]["training"] for n in ablations)
            }
        )
        lines += [
            "Ablation models of the body prior (`benchmarks/train.py`, from "
            + f"`{args.ablations.name}/`): "
            + "; ".join(f"{n:,} training samples, {e} epochs" for n, e in scales)
            + ". With `benchmarks/train.py`'s defaults (100,000 / 12) the `finetuned` one is the shipped body prior's recipe without its sharp output and gradient term (`sharp-gradient-0.03` there).",
            "",
        ]
    missing_ablations = [m for m in missing if m in ABLATIONS]
    missing_comparators = [m for m in missing if m not in ABLATIONS]
    if missing_ablations:
        lines += [
            f"Ablation models not found in `{args.ablations.name}/` (left out): {', '.join(missing_ablations)}; build them with `python -m benchmarks.train`.",
            "",
        ]
    if missing_comparators:
        lines += [
            f"Comparators not found in `{args.baselines.name}/` (left out): {', '.join(missing_comparators)}; build them with `python -m benchmarks.train_baselines`.",
            "",
        ]
    for prior_name in priors_wanted:
        lines += [f"## {prior_name} prior", ""]
        for frame in FRAMES:
            for set_name in HELD_OUT[prior_name]:
                if frame not in tables[set_name]:
                    continue
                info = sets[set_name]
                lines += (
                    [
                        f"### {set_name}, {FRAMES[frame]}",
                        "",
                        f"{info['n']} noisy poses, source joint error of the noisy inputs {info['noisy_source_cm']:.2f} cm ({info['noisy_source_deg']:.2f} deg); "
                        f"bound {info['bound_poses_per_s']:,.0f} poses/s.",
                        "",
                    ]
                    + _markdown(tables[set_name][frame])
                    + [""]
                )
    lines += ["![convergence](denoise.png)", ""]
    payload = {
        "run": _provenance.run_record(),
        "settings": {k: str(v) for k, v in _provenance.portable(vars(args)).items()},
        "default_settings": lib.to_dict(),
        "sets": sets,
        "summary": summary,
        "ablations": {"found": list(ablations), "missing": missing_ablations},
        "comparators": {"found": {p: list(c) for p, c in comparators.items()}, "missing": missing_comparators},
        "tables": tables,
    }
    with atomic_path(args.out) as tmp:
        Path(tmp).write_text(json.dumps(payload, indent=1))
    _plot(tables, args.out.with_suffix(".png"))
    print("\n".join(lines))  # its tables; the JSON is what is stored (and rendered by python -m benchmarks.report)
    return payload


# ---------------------------------------------------------------------------------------------
# The README's and the docs' table of this benchmark (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def denoise_table(results: Path) -> str:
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
    rows += [
        "",
        f"{n} Alg. 1-noisy poses per set; source error: mean joint position error against the held-out pose the noise was added to.",
    ]
    return "\n".join(rows)


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
_DEFAULTS_ROW, _SGD_ROW, _PAPER_ROW = "project() defaults", "Euclidean SGD + renorm lr=1 (Pose-NDF)", "paper (Eq. 8, a=1, prop2)"


def _denoise_rows(data: Dict[str, Any], set_name: str, frame: str) -> Dict[str, Dict[str, Any]]:
    """``denoise.json``'s rows of one held-out set in one frame (``"recentred"`` or ``"raw"``), by name."""
    return {r["name"]: r for r in data["tables"].get(set_name, {}).get(frame, [])}


def paper_literal_table(results: Path) -> str:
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
    rows += [
        "",
        f"{n} Alg. 1-noisy poses per set, at most {data['default_settings']['max_steps']} steps (-: a set measured re-centred only); SGD + renorm: Pose-NDF's "
        f"projection (Euclidean SGD at lr 1, then renormalisation), the library's stopping rule. `project()` with the "
        f"defaults takes {min(ratios):.1f}-{max(ratios):.1f}x fewer steps than SGD + renorm (the Denoising table).",
    ]
    tp = json.loads((results / "throughput.json").read_text())["results"].get("bound") or []
    by = {(b["batch"], b["method"]): b for b in tp}
    batch = min((b for b, _ in by), default=None)
    ours, theirs = by.get((batch, "RDFGrad, the defaults")), by.get((batch, "Euclidean SGD + renorm"))
    if ours and theirs:
        rows[-1] += (
            f" One step costs about the same in both (`benchmarks/throughput.py`, batch {batch}: "
            f"{ours['pose_steps_per_s']:,.0f} pose-steps/s against {theirs['pose_steps_per_s']:,.0f}), so the step ratio is the speed ratio."
        )
    return "\n".join(rows)


def recentring_table(results: Path) -> str:
    """RDFGrad with each gradient variant on re-centred rotations and on the file's own (``denoise.json``, the sets with both frames)."""
    data = json.loads((results / "denoise.json").read_text())
    methods = [
        ("exact gradient, Polyak step", "RDFGrad lr=1 exact Polyak"),
        ("Prop. 2, Polyak step", "RDFGrad lr=1 prop2 Polyak"),
        ("Prop. 2, Eq. 8", "RDFGrad lr=1 prop2 Eq. 8"),
    ]
    rows = [
        "| held-out set | RDFGrad, lr 1 | re-centred: steps | source joint error | file's rotations: steps | source joint error |",
        "|---|---|---|---|---|---|",
    ]
    for name in data["summary"]:
        centred, raw = _denoise_rows(data, name, "recentred"), _denoise_rows(data, name, "raw")
        if not raw:
            continue
        for label, key in methods:
            a, b = centred[key], raw[key]
            rows.append(
                f"| {name} | {label} | {a['steps_mean']:.1f} | {a['source_position_cm']:.2f} cm | {b['steps_mean']:.1f} | {b['source_position_cm']:.2f} cm |"
            )
    return "\n".join(rows)


def label_norm_table(results: Path) -> str:
    """RDFGrad on the exact distance field of the training poses, per label norm and step rule (``denoise.json``)."""
    data = json.loads((results / "denoise.json").read_text())
    cap = data["default_settings"]["max_steps"]
    rows = [
        f"| held-out set | label norm | Eq. 8, lr 1: steps | stopped within {cap} | Polyak step: steps | stopped within {cap} |",
        "|---|---|---|---|---|---|",
    ]
    for name in data["summary"]:
        centred = _denoise_rows(data, name, "recentred")
        for norm in ("l2", "l1", "mean"):
            eq8, pol = centred.get(f"exact field {norm}, RDFGrad Eq. 8 lr=1"), centred.get(f"exact field {norm}, RDFGrad Polyak")
            if eq8 and pol:
                rows.append(
                    f"| {name} | {norm} | {eq8['steps_mean']:.1f} | {eq8['converged']:.0%} | {pol['steps_mean']:.1f} | {pol['converged']:.0%} |"
                )
    return "\n".join(rows)


def recentring_angles_table(sets=("body-train", "hand-train")) -> str:
    """Per shipped training set, the joints' median rotation angle in the file's frame and re-centred (the pose sets
    in ``nrdf_manifolds/assets``, as :meth:`~nrdf_manifolds.data.PoseSet.angle_report` prints them)."""
    from nrdf_manifolds.data.poseset import PoseSet, angle_percentiles

    rows = [
        "| pose set | joints | joints with a median rotation over 90°: file's rotations | re-centred | largest median rotation (deg): file's rotations | that joint re-centred | largest re-centred |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in sets:
        ps = PoseSet.from_asset(name)
        raw, stored = angle_percentiles(ps.local_quaternions())[:, 0], angle_percentiles(ps.quaternions)[:, 0]
        j = int(raw.argmax())
        rows.append(
            f"| {name} | {ps.num_joints} | {int((raw > 90).sum())} | {int((stored > 90).sum())} | {raw[j]:.0f} ({ps.joint_names[j]}) | "
            f"{stored[j]:.0f} | {stored.max():.0f} |"
        )
    rows += [
        "",
        "The shipped pose sets' median rotation angle per joint, in the BVH rest frame and relative to the joint's Karcher mean "
        "(`nrdf prepare --recenter` prints every joint's percentiles).",
    ]
    return "\n".join(rows)


SECTIONS: Dict[str, Callable[[Path], str]] = {
    "denoise": denoise_table,
    "paper-literal": paper_literal_table,
    "recentring": recentring_table,
    "label-norm": label_norm_table,
    "recentring-angles": lambda results: recentring_angles_table(),
}


if __name__ == "__main__":
    main()
