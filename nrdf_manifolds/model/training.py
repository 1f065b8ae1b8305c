r"""Training an NRDF (paper Sec. 4.2 and supplementary C.2), on one process or under torchrun.

Loss per batch: :math:`\operatorname{mean}|f(\hat\theta) - y| + \lambda\,\operatorname{mean}
f(\theta)`, ``B`` noisy poses :math:`\hat\theta` with labels ``y`` (the distance to the nearest
data pose under the chosen norm) and ``B * clean_fraction`` clean data poses kept at 0
(the paper: 0.5 L1 + 0.1 on clean poses, i.e. :math:`\lambda = 0.2`). Optional terms on the
field's gradient: a gradient (Sobolev) term :math:`\mu\,\operatorname{mean}\lVert
\operatorname{grad} f(\hat\theta) - \operatorname{grad} d(\hat\theta)\rVert^2` against the exact
distance field's gradient, known from each sample's nearest data pose (``gradient_weight``), and an
eikonal term on its norm alone (``eikonal_weight``) (:mod:`~nrdf_manifolds.model.losses`). Adam with a
cosine learning-rate decay. An optional second stage fine-tunes on the normalised
:math:`\mathcal N(0, I)` poses (``finetune_set=``, the paper's second stage; the stages and their
batches: :mod:`~nrdf_manifolds.model.training_data`).

Every epoch: validation (prediction error on held-out noisy poses binned by their true
distance, predicted distance of held-out clean poses), a checkpoint with the optimiser and RNG
state (an interrupted run resumes to the same weights as an uninterrupted one), a loss curve PNG.
A run whose loss or weights stop being finite stops with an error, the last checkpoint (of the
last whole epoch) left as it was. While a run writes its output folder it holds a lock on it: a
second run on the same folder is refused at once instead of overwriting the first one's epochs
(the run folder: :mod:`~nrdf_manifolds.model.run_folder`). This module holds the loop: one
process or torchrun's ranks under DDP, each epoch's batches, validation and checkpoint.

From the command line: ``nrdf train`` (:mod:`nrdf_manifolds.cli.train`), under torchrun
``torchrun --nproc_per_node=2 -m nrdf_manifolds.cli train TRAIN.npz --out DIR ...``.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import torch
from tqdm import tqdm

from ..checks import check_device
from ..errors import NRDFError
from ..labels.training_set import TrainingSet, load_training_set
from ..math.distance import POSE_NORMS
from .checkpoint import CONFIG, save_checkpoint
from .diagnostics import gradient_agreement
from .losses import batch_loss, eikonal_penalty, gradient_penalty, segment_samples  # noqa: F401 (the last three re-exported)
from .nrdf import NRDF, NRDFConfig, pose_features
from .run_folder import LOSS_CURVE, diverged, locked, optimizer_tensors, plot_history, remove_stale, resume
from .settings import EIKONAL_NORM, FEATURE_STATS, TrainingError, TrainSettings  # noqa: F401 (re-exported)
from .training_data import FEATURE_STATS_ROWS, prior_parents, stages, standardisation_poses, validation  # noqa: F401 (re-exported)

__all__ = ["DISTANCE_BINS", "EIKONAL_NORM", "TrainSettings", "TrainingError", "evaluate", "train"]

#: Edges (radians of the label norm) of the validation bins.
DISTANCE_BINS = (0.0, 0.1, 0.25, 0.5, 1.0, 2.0, math.inf)


# ---------------------------------------------------------------------------- evaluation
def evaluate(
    model: NRDF,
    noisy: torch.Tensor,
    labels: torch.Tensor,
    clean: torch.Tensor,
    batch_size: int = 8192,
    *,
    nearest: Optional[torch.Tensor] = None,
    norm: Optional[str] = "l2",
) -> Dict[str, Any]:
    """Validation metrics: per distance bin the count, median absolute and median relative error
    of the prediction on ``noisy`` (BVH-frame poses) against ``labels``; overall medians; the
    median prediction on ``clean`` poses; and, given each noisy pose's ``nearest`` data pose and a
    geodesic label ``norm``, the agreement of the field's gradient with the exact one
    (:func:`~nrdf_manifolds.model.diagnostics.gradient_agreement`, under ``"gradient"``)."""
    model.eval()
    out = _evaluate_values(model, noisy, labels, clean, batch_size)
    if nearest is not None and norm is not None:
        out["gradient"] = gradient_agreement(model, noisy, nearest, norm=norm, batch_size=batch_size).summary()
    return out


@torch.no_grad()
def _evaluate_values(model: NRDF, noisy: torch.Tensor, labels: torch.Tensor, clean: torch.Tensor, batch_size: int) -> Dict[str, Any]:

    def predict(x):
        return torch.cat([model(x[i : i + batch_size]) for i in range(0, x.shape[0], batch_size)]) if x.shape[0] else x.new_zeros(0)

    pred = predict(noisy)
    err = (pred - labels).abs()
    rel = err / labels.clamp_min(1e-6)
    bins = []
    for lo, hi in zip(DISTANCE_BINS[:-1], DISTANCE_BINS[1:]):
        mask = (labels >= lo) & (labels < hi)
        if mask.any():
            bins.append(
                {
                    "lo": lo,
                    "hi": hi,
                    "count": int(mask.sum()),
                    "median_abs": float(err[mask].median()),
                    "median_rel": float(rel[mask].median()),
                }
            )
    clean_pred = predict(clean)
    return {
        "median_abs": float(err.median()) if err.numel() else float("nan"),
        "median_rel": float(rel.median()) if rel.numel() else float("nan"),
        "mean_abs": float(err.mean()) if err.numel() else float("nan"),
        "median_label": float(labels.median()) if labels.numel() else float("nan"),
        "clean_median": float(clean_pred.median()) if clean_pred.numel() else float("nan"),
        "bins": bins,
    }


def _lr_at(step: int, total: int, s: TrainSettings) -> float:
    return s.min_lr + 0.5 * (s.lr - s.min_lr) * (1 + math.cos(math.pi * min(step, total) / max(total, 1)))


# ---------------------------------------------------------------------------- training
def _distributed(device: str):
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, None
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    return dist.get_rank(), dist.get_world_size(), dist


@dataclass
class _Run:
    """What one training run works with once its inputs are loaded (shared by the steps below)."""

    out: Path
    settings: TrainSettings
    run_facts: Dict[str, Any]
    model: NRDF
    opt: torch.optim.Optimizer
    gen: torch.Generator
    eikonal_target: float
    rank: int
    world: int
    dist: Any
    dev: torch.device
    device: str
    progress: bool


def train(
    train_set: os.PathLike,
    out: os.PathLike,
    settings: TrainSettings,
    *,
    val_set: Optional[os.PathLike] = None,
    finetune_set: Optional[os.PathLike] = None,
    device: str = "cpu",
    progress: bool = True,
) -> Optional[NRDF]:
    """Train (or resume training) an NRDF; the checkpoint folder ``out`` holds the result.

    ``train_set`` (and ``val_set``, ``finetune_set``) is a training set's ``.npz``, read into memory,
    or a sharded one's folder (:class:`~nrdf_manifolds.labels.training_set.ShardedTrainingSet`),
    streamed: each epoch reads the shards in an order fixed by ``(settings.seed, epoch)``
    (:func:`~nrdf_manifolds.labels.shards.epoch_batches`), so memory holds a few shards' row indices
    and one batch, not the set (plus 4 bytes a sample for the labels' median, the output scale).

    Returns the trained model on rank 0 (``None`` on other ranks under torchrun).
    """
    out = Path(out)
    try:
        check_device(device, "device")
    except NRDFError as exc:
        raise TrainingError(str(exc)) from None
    rank, world, dist = _distributed(device)
    if world > 1 and settings.double_backward:
        # DDP's gradient hooks do not cover the double back-propagation of the gradient terms.
        raise TrainingError(
            "the eikonal and gradient terms are single-process only; train without torchrun or with eikonal_weight and gradient_weight 0"
        )
    if device == "cuda" and world > 1:
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", rank)))
    dev = torch.device(device)
    ts, vs, fs = _load_sets(train_set, val_set, finetune_set)
    run_facts = _run_facts(settings, world, (train_set, ts), (val_set, vs), finetune_set)
    torch.manual_seed(settings.seed)
    model = NRDF(_model_config(ts, settings)).to(dev)
    eikonal_target = EIKONAL_NORM[settings.norm](len(ts.joint_names)) if settings.eikonal_weight > 0 else 0.0
    opt = torch.optim.Adam(model.parameters(), lr=settings.lr)
    gen = torch.Generator().manual_seed(settings.seed + 1)
    run = _Run(out, settings, run_facts, model, opt, gen, eikonal_target, rank, world, dist, dev, device, progress)
    with locked(out) if rank == 0 else contextlib.nullcontext():
        return _train(run, ts, vs, fs)


def _load_sets(train_set: os.PathLike, val_set: Optional[os.PathLike], finetune_set: Optional[os.PathLike]) -> Tuple[Any, Any, Any]:
    """The training, validation and fine-tuning sets, checked to have the same joints."""
    ts = load_training_set(train_set)
    vs = load_training_set(val_set) if val_set else None
    fs = load_training_set(finetune_set) if finetune_set else None
    for other, name, path in ((vs, "val_set", val_set), (fs, "finetune_set", finetune_set)):
        if other is not None and other.joint_names != ts.joint_names:
            raise TrainingError(
                f"{name} {path} has other joints ({len(other.joint_names)}: {', '.join(other.joint_names[:3])}...) "
                f"than the training set {train_set} ({len(ts.joint_names)}: {', '.join(ts.joint_names[:3])}...)"
            )
    return ts, vs, fs


def _run_facts(
    settings: TrainSettings,
    world: int,
    train: Tuple[os.PathLike, Any],
    val: Tuple[Optional[os.PathLike], Any],
    finetune_set: Optional[os.PathLike],
) -> Dict[str, Any]:
    """What identifies a run (saved with its checkpoints; a resumed run must have the same)."""
    (train_set, ts), (val_set, vs) = train, val
    return {
        "settings": asdict(settings),
        "train_set": {
            "path": Path(train_set).name,
            "samples": len(ts),
            "build": ts.meta["settings"],
            "poseset": ts.meta["poseset"]["fingerprint"],
        },
        # What the validation numbers in the history mean: which poses the samples were drawn
        # around and which the labels refer to (a resumed run must not mix two validations).
        "val_set": None
        if vs is None or val_set is None  # vs is None exactly when val_set is (_load_sets)
        else {
            "path": Path(val_set).name,
            "samples": len(vs),
            "labels_against": vs.meta["poseset"]["fingerprint"],
            "labels_split": vs.meta["poseset"].get("split"),
            "around": (vs.meta["poseset"].get("around") or {}).get("fingerprint"),
        },
        "finetune_set": Path(finetune_set).name if finetune_set else None,
        "world_size": world,
    }


def _model_config(ts: Any, settings: TrainSettings) -> NRDFConfig:
    """The untrained network's configuration: the settings' widths, the training set's joints and
    re-centring, its feature standardisation and its median label as the output scale."""
    feats = pose_features(standardisation_poses(ts, settings.feature_stats))  # the stored (re-centred) frame, what the model sees
    return NRDFConfig(
        joint_names=tuple(ts.joint_names),
        parents=tuple(prior_parents(ts)),
        encoder_hidden=settings.encoder_hidden,
        encoder_out=settings.encoder_out,
        decoder=tuple(settings.decoder),
        reference=tuple(tuple(r) for r in ts.reference.tolist()),
        feature_mean=tuple(tuple(r) for r in feats.mean(0).tolist()),
        feature_scale=tuple(tuple(r) for r in feats.std(0).clamp_min(1e-2).tolist()),
        output_scale=float(ts.labels(settings.norm).median().clamp_min(1e-6)),
        output_beta=settings.output_beta,
    )


def _train(run: _Run, ts: Any, vs: Any, fs: Any) -> Optional[NRDF]:
    """The body of :func:`train` once its inputs are loaded and the output folder is locked."""
    out, model = run.out, run.model
    history, start_epoch = (
        resume(out, run.run_facts, model, run.opt, run.gen, run.rank == 0 and run.progress) if (out / CONFIG).exists() else ([], 0)
    )
    if run.rank == 0 and out.is_dir():
        remove_stale(out)
    net: torch.nn.Module = model
    if run.dist is not None:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[run.dev.index] if run.device == "cuda" else None)

    use_gradient = run.settings.gradient_weight > 0 or run.settings.segment_fraction > 0
    epochs = [stage for stage in stages(ts, fs, run.settings, use_gradient) for _ in range(stage.epochs)]
    clean = ts.to_local(ts.clean)
    # Full batches only (the remainder of an epoch's permutation is dropped), so every rank of a
    # torchrun job always has a share of each batch.
    steps_per_epoch = [max(1, len(stage) // run.settings.batch_size) for stage in epochs]
    val = validation(vs, run.settings) if vs is not None else None

    for epoch in range(start_epoch, len(epochs)):
        record = _train_epoch(run, net, epochs[epoch], clean, epoch, steps_per_epoch, history)
        if run.rank == 0:
            _finish_epoch(run, ts, record, val, history, len(epochs))
        if run.dist is not None:
            run.dist.barrier()
    if run.rank != 0:
        return None
    return model.cpu().eval()


def _train_epoch(
    run: _Run, net: torch.nn.Module, stage: Any, clean: torch.Tensor, epoch: int, steps_per_epoch: List[int], history: List[Dict[str, Any]]
) -> Dict[str, Any]:
    """One epoch over ``stage``'s samples; returns its record (loss, timing; no validation yet)."""
    s = run.settings
    run.model.train()
    batches = stage.batches(epoch, s.batch_size, run.rank, run.world, run.gen)
    step0, total_steps = sum(steps_per_epoch[:epoch]), sum(steps_per_epoch)
    losses: List[float] = []
    started = time.perf_counter()
    bar = tqdm(
        range(steps_per_epoch[epoch]),
        desc=f"epoch {epoch + 1}/{len(steps_per_epoch)}",
        unit="batch",
        disable=not run.progress or run.rank != 0,
        leave=False,
    )
    for b, (n_rows, xb, yb, nb) in zip(bar, batches):
        for group in run.opt.param_groups:
            group["lr"] = _lr_at(step0 + b, total_steps, s)
        losses.append(_step(run, net, clean, n_rows, xb, yb, nb, f"epoch {epoch + 1}, batch {b + 1}", history))
        if b % 20 == 0:
            bar.set_postfix(loss=f"{losses[-1]:.4f}")
    if not all(bool(torch.isfinite(p).all()) for p in run.model.parameters()):
        raise diverged(run.out, f"epoch {epoch + 1}: the weights are no longer finite", history)
    seconds = time.perf_counter() - started
    return {
        "epoch": epoch + 1,
        "stage": "finetune" if epoch >= s.epochs else "main",
        "train_loss": float(np.mean(losses)),
        "seconds": seconds,
        "samples_per_second": len(stage) * (1 + s.clean_fraction) / max(seconds, 1e-9),
    }


def _step(
    run: _Run,
    net: torch.nn.Module,
    clean: torch.Tensor,
    n_rows: int,
    xb: torch.Tensor,
    yb: torch.Tensor,
    nb: Optional[torch.Tensor],
    where: str,
    history: List[Dict[str, Any]],
) -> float:
    """One optimiser step on a batch (``n_rows`` rows of the global batch; this rank's noisy poses
    ``xb``, labels ``yb``, nearest poses ``nb``) and clean poses drawn from ``clean``; its loss."""
    s = run.settings
    clean_rows = torch.randint(clean.shape[0], (int(round(n_rows * s.clean_fraction)),), generator=run.gen)
    # Each rank takes its share of the global batch (the stage gave it its noisy rows); DDP averages the gradients.
    clean_rows = clean_rows[run.rank :: run.world]
    xb, yb, cb = xb.to(run.dev), yb.to(run.dev), clean[clean_rows].to(run.dev)
    nb = None if nb is None else nb.to(run.dev)
    loss = batch_loss(net, s, run.gen, run.eikonal_target, xb, yb, cb, nb, xb.shape[0])
    if not bool(torch.isfinite(loss)):
        raise diverged(run.out, f"{where}: the loss is {float(loss.detach())}", history, s)
    run.opt.zero_grad(set_to_none=True)
    loss.backward()
    try:
        run.opt.step()
    except RuntimeError as exc:  # torch's "value cannot be converted to type float without overflow"
        if "overflow" not in str(exc):
            raise
        raise diverged(run.out, f"{where}: the optimiser step overflowed ({exc})", history) from None
    return float(loss.detach())


def _finish_epoch(
    run: _Run,
    ts: TrainingSet,
    record: Dict[str, Any],
    val: Optional[Dict[str, torch.Tensor]],
    history: List[Dict[str, Any]],
    total_epochs: int,
) -> None:
    """Rank 0 after an epoch: validation, the checkpoint (with the state to resume), the loss curve."""
    s, dev = run.settings, run.dev
    if val is not None:
        record["val"] = evaluate(
            run.model,
            val["noisy"].to(dev),
            val["labels"].to(dev),
            val["clean"].to(dev),
            nearest=val["nearest"].to(dev),
            norm=s.norm if s.norm in POSE_NORMS else None,
        )
    history.append(record)
    extras = {"epoch": torch.tensor(record["epoch"]), "rng": run.gen.get_state(), **optimizer_tensors(run.opt)}
    save_checkpoint(
        run.model,
        run.out,
        skeleton=ts.meta["poseset"]["skeleton"],
        provenance={"training": run.run_facts, "data": ts.meta["poseset"]["provenance"]},
        metrics={"history": history, "final": history[-1]},
        extra_tensors=extras,
    )
    plot_history(history, run.out / LOSS_CURVE)
    if run.progress:
        v = record.get("val")
        text = f" val median rel {v['median_rel']:.3f} clean {v['clean_median']:.4f}" if v else ""
        print(f"epoch {record['epoch']}/{total_epochs}: loss {record['train_loss']:.4f}{text} ({record['seconds']:.0f} s)", file=sys.stderr)
