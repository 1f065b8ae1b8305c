r"""Training an NRDF (paper Sec. 4.2 and supplementary C.2), on one process or under torchrun.

Loss per batch: :math:`\operatorname{mean}|f(\hat\theta) - y| + \lambda\,\operatorname{mean}
f(\theta)`, ``B`` noisy poses :math:`\hat\theta` with labels ``y`` (the distance to the nearest
data pose under the chosen norm) and ``B * clean_fraction`` clean data poses kept at 0
(the paper: 0.5 L1 + 0.1 on clean poses, i.e. :math:`\lambda = 0.2`). Optional terms on the
field's gradient: a gradient (Sobolev) term :math:`\mu\,\operatorname{mean}\lVert
\operatorname{grad} f(\hat\theta) - \operatorname{grad} d(\hat\theta)\rVert^2` against the exact
distance field's gradient, known from each sample's nearest data pose (``gradient_weight``), and an
eikonal term on its norm alone (``eikonal_weight``). Adam with a cosine learning-rate decay. An optional second stage fine-tunes on the normalised
:math:`\mathcal N(0, I)` poses (``--finetune``, the paper's second stage).

Every epoch: validation (prediction error on held-out noisy poses binned by their true
distance, predicted distance of held-out clean poses), a checkpoint with the optimiser and RNG
state (an interrupted run resumes to the same weights as an uninterrupted one), a loss curve PNG.
A run whose loss or weights stop being finite stops with an error, the last checkpoint (of the
last whole epoch) left as it was. While a run writes its output folder it holds a lock on it: a
second run on the same folder is refused at once instead of overwriting the first one's epochs.

From the command line: ``nrdf train`` (:mod:`nrdf_manifolds.cli.train`), under torchrun
``torchrun --nproc_per_node=2 -m nrdf_manifolds.cli train TRAIN.npz --out DIR ...``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Tuple

import numpy as np
import torch
from tqdm import tqdm

from ..checks import check_device
from ..errors import NRDFError
from ..files import output_lock
from ..math.distance import POSE_NORMS, pose_distance, pose_distance_gradient
from ..math.sphere import geodesic, project_tangent
from .checkpoint import CONFIG, PREVIOUS, WEIGHTS, CheckpointError, read_config, save_checkpoint
from .diagnostics import gradient_agreement
from .nrdf import NRDF, NRDFConfig, load_checkpoint, pose_features
from .settings import EIKONAL_NORM, FEATURE_STATS, TrainingError, TrainSettings  # noqa: F401 (re-exported)
from ..labels.training_set import ShardedTrainingSet, TrainingSet, joint_labels, load_training_set
from ..data.skeleton import Skeleton

__all__ = ["DISTANCE_BINS", "EIKONAL_NORM", "TrainSettings", "TrainingError", "evaluate", "train"]

#: Edges (radians of the label norm) of the validation bins.
DISTANCE_BINS = (0.0, 0.1, 0.25, 0.5, 1.0, 2.0, math.inf)
#: At most this many noisy samples measure the feature standardisation (``feature_stats="noisy"``;
#: their first rows; a sharded set's first shard).
FEATURE_STATS_ROWS = 200_000


def standardisation_poses(ts: Any, stats: str) -> torch.Tensor:
    """``(n, K, 4)`` poses of a training set (stored frame) whose features fix the network's
    standardisation: the data poses (``"clean"``) or the first noisy samples (``"noisy"``)."""
    if stats == "clean":
        return ts.clean
    if isinstance(ts, ShardedTrainingSet):
        return torch.from_numpy(np.array(ts.shards.column(0, "noisy")))[:FEATURE_STATS_ROWS]
    return ts.noisy[:FEATURE_STATS_ROWS]


def eikonal_penalty(net: torch.nn.Module, x: torch.Tensor, target: float) -> torch.Tensor:
    r"""Mean of :math:`(\lVert \operatorname{grad} f(x) \rVert - c)^2` over poses ``x (B, K, 4)``.

    ``grad f`` is the exact Riemannian gradient (the Euclidean gradient projected onto each
    joint's tangent space), its norm taken over the pose's K joints; ``c`` is the exact field's
    (:data:`EIKONAL_NORM`). Differentiable in the network's weights (double back-propagation).
    An exact field has this norm almost everywhere; a network fitted to labels only is free to be
    much steeper between the samples (the shipped prior before this term: median 1.24, 99th
    percentile 11.9 on noisy held-out poses), which is what makes Eq. 8's step overshoot.
    """
    x = x.detach().requires_grad_(True)
    (g,) = torch.autograd.grad(net(x).sum(), x, create_graph=True)
    rg = project_tangent(x, g)
    return (torch.linalg.vector_norm(rg, dim=(-2, -1)) - target).square().mean()


def gradient_penalty(
    net: torch.nn.Module, x: torch.Tensor, nearest: torch.Tensor, norm: str, min_distance: float = 0.0
) -> torch.Tensor:
    r"""Mean of :math:`\lVert \operatorname{grad} f(x) - \operatorname{grad} d(x)\rVert^2` over the
    poses ``x (B, K, 4)`` whose true distance is at least ``min_distance``.

    ``nearest (B, K, 4)`` is each pose's nearest data pose, whose direction gives the exact
    distance field's Riemannian gradient (:func:`~nrdf_manifolds.math.pose_distance_gradient`:
    unit norm for L2 labels). Matching the whole vector fixes both the norm (what the eikonal
    term asks) and the direction, which is what RDFGrad's step follows. Differentiable in the
    network's weights (double back-propagation).
    """
    x = x.detach().requires_grad_(True)
    (g,) = torch.autograd.grad(net(x).sum(), x, create_graph=True)
    with torch.no_grad():
        xd = x.detach()
        exact = pose_distance_gradient(xd, nearest, norm)
        keep = pose_distance(xd, nearest, norm) >= min_distance if min_distance > 0 else None
    sq = (project_tangent(xd, g) - exact).square().sum((-2, -1))
    if keep is not None:
        return (sq * keep).sum() / keep.sum().clamp_min(1)
    return sq.mean()


def segment_samples(
    x: torch.Tensor, labels: torch.Tensor, nearest: torch.Tensor, generator: torch.Generator
) -> "tuple[torch.Tensor, torch.Tensor]":
    r"""Points on the geodesics from noisy poses to their nearest data poses, labelled exactly.

    For :math:`\hat\theta` with nearest data pose :math:`\theta^\star` at L2 distance ``y``, the
    point :math:`\gamma(\tau)` a fraction :math:`\tau \sim U(0, 1)` of the way along the
    minimising geodesic has the same nearest pose and distance :math:`(1 - \tau) y` (any closer
    data pose would be closer to :math:`\hat\theta` too, by the triangle inequality). These
    free, exact samples show the network that the distance falls at unit rate along the direction
    RDFGrad steps in. Returns ``(points (B, K, 4), labels (B,))``.
    """
    tau = torch.rand(x.shape[0], generator=generator).to(x)
    return geodesic(x, nearest, tau[:, None, None]), (1 - tau) * labels


# ---------------------------------------------------------------------------- data
def _prior_parents(ts: TrainingSet) -> List[int]:
    skeleton = Skeleton.from_dict(ts.meta["poseset"]["skeleton"])
    return list(skeleton.select(ts.joint_names).parents)


# ---------------------------------------------------------------------------- evaluation
def evaluate(
    model: NRDF, noisy: torch.Tensor, labels: torch.Tensor, clean: torch.Tensor, batch: int = 8192, *,
    nearest: Optional[torch.Tensor] = None, norm: Optional[str] = "l2",
) -> Dict[str, Any]:
    """Validation metrics: per distance bin the count, median absolute and median relative error
    of the prediction on ``noisy`` (BVH-frame poses) against ``labels``; overall medians; the
    median prediction on ``clean`` poses; and, given each noisy pose's ``nearest`` data pose and a
    geodesic label ``norm``, the agreement of the field's gradient with the exact one
    (:func:`~nrdf_manifolds.model.diagnostics.gradient_agreement`, under ``"gradient"``)."""
    model.eval()
    out = _evaluate_values(model, noisy, labels, clean, batch)
    if nearest is not None and norm is not None:
        out["gradient"] = gradient_agreement(model, noisy, nearest, norm=norm, batch=batch).summary()
    return out


@torch.no_grad()
def _evaluate_values(model: NRDF, noisy: torch.Tensor, labels: torch.Tensor, clean: torch.Tensor, batch: int) -> Dict[str, Any]:

    def predict(x):
        return torch.cat([model(x[i : i + batch]) for i in range(0, x.shape[0], batch)]) if x.shape[0] else x.new_zeros(0)

    pred = predict(noisy)
    err = (pred - labels).abs()
    rel = err / labels.clamp_min(1e-6)
    bins = []
    for lo, hi in zip(DISTANCE_BINS[:-1], DISTANCE_BINS[1:]):
        mask = (labels >= lo) & (labels < hi)
        if mask.any():
            bins.append({"lo": lo, "hi": hi, "count": int(mask.sum()), "median_abs": float(err[mask].median()), "median_rel": float(rel[mask].median())})
    clean_pred = predict(clean)
    return {
        "median_abs": float(err.median()) if err.numel() else float("nan"),
        "median_rel": float(rel.median()) if rel.numel() else float("nan"),
        "mean_abs": float(err.mean()) if err.numel() else float("nan"),
        "median_label": float(labels.median()) if labels.numel() else float("nan"),
        "clean_median": float(clean_pred.median()) if clean_pred.numel() else float("nan"),
        "bins": bins,
    }


# ---------------------------------------------------------------------------- state
def _optimizer_tensors(opt: torch.optim.Optimizer) -> Dict[str, torch.Tensor]:
    out = {}
    for i, state in opt.state_dict()["state"].items():
        for k, v in state.items():
            out[f"opt/{i}/{k}"] = v if torch.is_tensor(v) else torch.tensor(v)
    return out


def _load_optimizer(opt: torch.optim.Optimizer, tensors: Dict[str, torch.Tensor]) -> None:
    sd = opt.state_dict()
    state: Dict[int, Dict[str, torch.Tensor]] = {}
    for key, v in tensors.items():
        if key.startswith("opt/"):
            _, i, k = key.split("/", 2)
            state.setdefault(int(i), {})[k] = v
    sd["state"] = state
    opt.load_state_dict(sd)


def _lr_at(step: int, total: int, s: TrainSettings) -> float:
    return s.min_lr + 0.5 * (s.lr - s.min_lr) * (1 + math.cos(math.pi * min(step, total) / max(total, 1)))


def _plot(history: List[Dict[str, Any]], path: Path) -> None:
    from ..viz import figure, save_figure

    fig = figure(figsize=(6, 3.5))
    ax = fig.subplots()
    epochs = [h["epoch"] for h in history]
    ax.semilogy(epochs, [h["train_loss"] for h in history], "o-", label="train loss")
    if history and "val" in history[0]:
        ax.semilogy(epochs, [h["val"]["mean_abs"] for h in history], "s-", label="val mean |error|")
        ax.semilogy(epochs, [max(h["val"]["clean_median"], 1e-6) for h in history], "^-", label="val clean median f")
    ax.set_xlabel("epoch")
    ax.set_ylabel("radians")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)


# ---------------------------------------------------------------------------- training
def _distributed(device: str):
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, None
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    return dist.get_rank(), dist.get_world_size(), dist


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
        check_device(device, "--device")
    except NRDFError as exc:
        raise TrainingError(str(exc)) from None
    rank, world, dist = _distributed(device)
    if world > 1 and settings.double_backward:
        # DDP's gradient hooks do not cover the double back-propagation of the gradient terms.
        raise TrainingError("the eikonal and gradient terms are single-process only; train without torchrun or with eikonal_weight and gradient_weight 0")
    if device == "cuda" and world > 1:
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", rank)))
    dev = torch.device(device)
    ts = load_training_set(train_set)
    vs = load_training_set(val_set) if val_set else None
    fs = load_training_set(finetune_set) if finetune_set else None
    for other, name, path in ((vs, "--val", val_set), (fs, "--finetune", finetune_set)):
        if other is not None and other.joint_names != ts.joint_names:
            raise TrainingError(
                f"{name} set {path} has other joints ({len(other.joint_names)}: {', '.join(other.joint_names[:3])}...) "
                f"than the training set {train_set} ({len(ts.joint_names)}: {', '.join(ts.joint_names[:3])}...)"
            )

    run_facts = {
        "settings": asdict(settings),
        "train_set": {"path": Path(train_set).name, "samples": len(ts), "build": ts.meta["settings"], "poseset": ts.meta["poseset"]["fingerprint"]},
        # What the validation numbers in the history mean: which poses the samples were drawn
        # around and which the labels refer to (a resumed run must not mix two validations).
        "val_set": None if vs is None else {
            "path": Path(val_set).name, "samples": len(vs), "labels_against": vs.meta["poseset"]["fingerprint"],
            "labels_split": vs.meta["poseset"].get("split"), "around": (vs.meta["poseset"].get("around") or {}).get("fingerprint"),
        },
        "finetune_set": Path(finetune_set).name if finetune_set else None,
        "world_size": world,
    }
    torch.manual_seed(settings.seed)
    feats = pose_features(standardisation_poses(ts, settings.feature_stats))  # the stored (re-centred) frame, what the model sees
    config = NRDFConfig(
        joint_names=tuple(ts.joint_names),
        parents=tuple(_prior_parents(ts)),
        encoder_hidden=settings.encoder_hidden,
        encoder_out=settings.encoder_out,
        decoder=tuple(settings.decoder),
        reference=tuple(tuple(r) for r in ts.reference.tolist()),
        feature_mean=feats.mean(0).tolist(),
        feature_scale=feats.std(0).clamp_min(1e-2).tolist(),
        output_scale=float(ts.labels(settings.label).median().clamp_min(1e-6)),
        output_beta=settings.output_beta,
    )
    eikonal_target = EIKONAL_NORM[settings.label](len(ts.joint_names)) if settings.eikonal_weight > 0 else 0.0
    model = NRDF(config).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=settings.lr)
    gen = torch.Generator().manual_seed(settings.seed + 1)
    with _locked(out) if rank == 0 else contextlib.nullcontext():
        return _train(out, ts, vs, fs, settings, run_facts, model, opt, gen, eikonal_target, rank, world, dist, dev, device, progress)


def _locked(out: Path):
    """The lock on the output folder while a run writes it (:func:`~nrdf_manifolds.files.output_lock`
    on the folder itself: no lock file is left behind, and a folder this created and left empty
    is removed again, so a run that failed before its first checkpoint leaves nothing)."""
    return output_lock(out, TrainingError, "nrdf train", folder=True)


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


#: One batch of a stage: (rows of the global batch, this rank's noisy poses (b, K, 4), labels (b,), nearest data poses or None).
_Batch = Tuple[int, torch.Tensor, torch.Tensor, Optional[torch.Tensor]]


@dataclass
class _Stage:
    """One stage's samples (BVH frame), labels, nearest data poses (for the gradient terms) and epochs, in memory."""

    noisy: torch.Tensor
    labels: torch.Tensor
    near: Optional[torch.Tensor]
    epochs: int

    def __len__(self) -> int:
        return int(self.noisy.shape[0])

    def batches(self, epoch: int, batch_size: int, rank: int, world: int, gen: torch.Generator) -> Iterator[_Batch]:
        """``(rows of the global batch, this rank's noisy poses, labels, nearest poses or None)``
        per batch: a permutation drawn from ``gen``, each rank its rows ``rank::world``."""
        perm = torch.randperm(self.noisy.shape[0], generator=gen)
        for b in range(0, max(1, len(self) // batch_size)):
            rows = perm[b * batch_size : (b + 1) * batch_size]
            n, rows = rows.numel(), rows[rank::world]
            yield n, self.noisy[rows], self.labels[rows], None if self.near is None else self.near[rows]


@dataclass
class _StreamStage:
    """A stage streamed from a sharded training set: epoch ``e`` reads the shards in the order
    fixed by ``(seed, e)`` (:meth:`ShardedTrainingSet.batches`), one batch in memory at a time."""

    data: ShardedTrainingSet
    label: str
    use_gradient: bool
    seed: int
    epochs: int

    def __len__(self) -> int:
        return len(self.data)

    def batches(self, epoch: int, batch_size: int, rank: int, world: int, gen: torch.Generator) -> Iterator[_Batch]:
        """As :meth:`_Stage.batches`; the order does not use ``gen``."""
        ts = self.data
        for n, got in ts.batches(seed=self.seed, epoch=epoch, batch_size=batch_size, rank=rank, world=world):
            near = ts.to_local(ts.clean[got["nearest"]]) if self.use_gradient else None
            yield n, ts.to_local(got["noisy"]), joint_labels(got["joint_distances"], self.label).float(), near


def _train(out, ts, vs, fs, settings, run_facts, model, opt, gen, eikonal_target, rank, world, dist, dev, device, progress) -> Optional[NRDF]:
    """The body of :func:`train` once its inputs are loaded and the output folder is locked."""
    run = _Run(out, settings, run_facts, model, opt, gen, eikonal_target, rank, world, dist, dev, device, progress)
    history, start_epoch = _resume(run) if (out / CONFIG).exists() else ([], 0)
    if rank == 0 and out.is_dir():
        _remove_stale(out)
    net = model
    if dist is not None:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[dev.index] if device == "cuda" else None)

    use_gradient = settings.gradient_weight > 0 or settings.segment_fraction > 0
    stages = _stages(ts, fs, settings, use_gradient)
    clean = ts.to_local(ts.clean)
    epochs = [stage for stage in stages for _ in range(stage.epochs)]
    # Full batches only (the remainder of an epoch's permutation is dropped), so every rank of a
    # torchrun job always has a share of each batch.
    steps_per_epoch = [max(1, len(stage) // settings.batch_size) for stage in epochs]
    validation = _validation(vs, settings) if vs is not None else None

    for epoch in range(start_epoch, len(epochs)):
        record = _train_epoch(run, net, epochs[epoch], clean, epoch, len(epochs), steps_per_epoch, use_gradient, history)
        if rank == 0:
            _finish_epoch(run, ts, record, validation, history, len(epochs))
        if dist is not None:
            dist.barrier()
    if rank != 0:
        return None
    return model.cpu().eval()


def _resume(run: _Run) -> Tuple[List[Dict[str, Any]], int]:
    """``(history, epochs done)`` of the checkpoint in ``run.out``, its weights, optimiser and RNG
    state loaded into the run; refuses a checkpoint of another run or an incomplete one."""
    out = run.out
    try:
        saved = read_config(out)
    except CheckpointError as exc:
        raise TrainingError(f"cannot resume {out}: {exc}; delete the folder to start over") from exc
    provenance = saved.get("provenance")
    facts = provenance.get("training") if isinstance(provenance, dict) else None
    if isinstance(facts, dict) and isinstance(facts.get("settings"), dict):
        # settings added since the checkpoint was written take their defaults
        facts = {**facts, "settings": {**json.loads(json.dumps(asdict(TrainSettings()))), **facts["settings"]}}
    if facts != json.loads(json.dumps(run.run_facts)):
        raise TrainingError(f"{out} holds a checkpoint of another training run; choose another --out or delete it")
    try:
        loaded, cfg, extras = load_checkpoint(out, with_extras=True)
    except CheckpointError as exc:
        raise TrainingError(f"cannot resume {out}: {exc}; delete the folder to start over") from exc
    try:
        run.model.load_state_dict(loaded.state_dict())
        _load_optimizer(run.opt, extras)
        run.gen.set_state(extras["rng"].to(torch.uint8))
        history = saved["metrics"]["history"]
        start_epoch = int(extras["epoch"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise TrainingError(f"cannot resume {out}: its training state is incomplete ({type(exc).__name__}: {exc}); delete the folder to start over") from exc
    if not (isinstance(history, list) and len(history) == start_epoch >= 1 and all(isinstance(h, dict) for h in history)):
        raise TrainingError(f"cannot resume {out}: its history does not match its epoch {start_epoch}; delete the folder to start over")
    if run.rank == 0 and run.progress:
        print(f"resuming {out} after epoch {start_epoch}", file=sys.stderr)
    return list(history), start_epoch


def _remove_stale(out: Path) -> None:
    """Temporary files of a run killed while writing (atomic_path's ".NAME.<random><suffix>")."""
    for name in (WEIGHTS, CONFIG, "loss.png"):
        for stale in out.glob(f".{name}.*"):
            if stale.name != PREVIOUS:  # the weights an interrupted save kept: needed to resume
                stale.unlink(missing_ok=True)


def _in_memory(ts: TrainingSet, settings: TrainSettings, use_gradient: bool, epochs: int) -> _Stage:
    """A stage of ``ts``'s samples and labels in the BVH frame, with each sample's nearest data
    pose (for the gradient term's exact direction) when ``use_gradient``."""
    near = ts.to_local(ts.clean[ts.nearest.long()]) if use_gradient else None
    return _Stage(ts.to_local(ts.noisy), ts.labels(settings.label).float(), near, epochs)


def _stage(ts: Any, settings: TrainSettings, use_gradient: bool, epochs: int) -> Any:
    """An in-memory stage of a :class:`TrainingSet`, a streamed one of a :class:`ShardedTrainingSet`."""
    if isinstance(ts, ShardedTrainingSet):
        return _StreamStage(ts, settings.label, use_gradient, settings.seed, epochs)
    return _in_memory(ts, settings, use_gradient, epochs)


def _stages(ts: Any, fs: Any, settings: TrainSettings, use_gradient: bool) -> List[Any]:
    """The main stage on ``ts`` and, given ``fs`` and fine-tuning epochs, the second stage."""
    main = _stage(ts, settings, use_gradient, settings.epochs)
    stages = [main]
    if fs is not None and settings.finetune_epochs:
        n_mix = min(int(round(settings.finetune_mix * len(fs))), len(ts))
        if isinstance(fs, ShardedTrainingSet):
            if n_mix:
                raise TrainingError("--finetune-mix needs a fine-tuning set in memory (.npz), not a sharded one")
            return stages + [_stage(fs, settings, use_gradient, settings.finetune_epochs)]
        ft = _in_memory(fs, settings, use_gradient, settings.finetune_epochs)
        if n_mix:
            # Main-stage samples alongside the N(0, I) ones, so the second stage does not forget
            # the distances near the data (a fixed subset, drawn from the seed: resumable).
            keep = torch.randperm(len(ts), generator=torch.Generator().manual_seed(settings.seed + 2))[:n_mix]
            if isinstance(main, _StreamStage):  # read just those rows from the shards
                main, keep = _in_memory(ts.subset(keep), settings, use_gradient, 0), torch.arange(n_mix)
            ft.noisy, ft.labels = torch.cat((ft.noisy, main.noisy[keep])), torch.cat((ft.labels, main.labels[keep]))
            ft.near = torch.cat((ft.near, main.near[keep])) if use_gradient else None
        stages.append(ft)
    return stages


def _validation(vs: Any, settings: TrainSettings) -> Dict[str, torch.Tensor]:
    """The fixed validation subset (noisy poses, labels, clean poses, nearest poses; BVH frame)."""
    n_val = min(settings.val_samples, len(vs))
    rows = torch.randperm(len(vs), generator=torch.Generator().manual_seed(12345))[:n_val]
    if isinstance(vs, ShardedTrainingSet):  # read just those rows
        vs, rows = vs.subset(rows), torch.arange(n_val)
    return {
        "noisy": vs.to_local(vs.noisy[rows]), "labels": vs.labels(settings.label)[rows].float(),
        "clean": vs.to_local(vs.around), "nearest": vs.to_local(vs.clean[vs.nearest[rows].long()]),
    }


def _batch_loss(run: _Run, net: torch.nn.Module, xb: torch.Tensor, yb: torch.Tensor, cb: torch.Tensor,
                nb: Optional[torch.Tensor], rows: int) -> torch.Tensor:
    """The loss of one batch: L1 to the labels, the clean-pose term, and the optional segment,
    gradient and eikonal terms (module docstring); ``rows`` is this rank's share of noisy poses."""
    s = run.settings
    n_seg = int(round(rows * s.segment_fraction))
    if n_seg:
        xs, ys = segment_samples(xb[:n_seg], yb[:n_seg], nb[:n_seg], run.gen)
        xb, yb, nb = torch.cat((xb, xs)), torch.cat((yb, ys)), torch.cat((nb, nb[:n_seg]))
    pred = net(torch.cat((xb, cb)))
    loss = (pred[: xb.shape[0]] - yb).abs().mean()
    if cb.shape[0]:
        loss = loss + s.clean_weight * pred[xb.shape[0] :].mean()
    if s.gradient_weight > 0:
        n_grad = max(1, int(round(rows * s.gradient_fraction)))
        loss = loss + s.gradient_weight * gradient_penalty(net, xb[:n_grad], nb[:n_grad], s.label, s.gradient_min_distance)
    if s.eikonal_weight > 0:
        n_eik = max(1, int(round(xb.shape[0] * s.eikonal_fraction)))
        loss = loss + s.eikonal_weight * eikonal_penalty(net, xb[:n_eik], run.eikonal_target)
    return loss


def _train_epoch(run: _Run, net: torch.nn.Module, stage: Any, clean: torch.Tensor, epoch: int, total_epochs: int,
                 steps_per_epoch: List[int], use_gradient: bool, history: List[Dict[str, Any]]) -> Dict[str, Any]:
    """One epoch over ``stage``'s samples; returns its record (loss, timing; no validation yet)."""
    s, model, opt, gen = run.settings, run.model, run.opt, run.gen
    model.train()
    batches = stage.batches(epoch, s.batch_size, run.rank, run.world, gen)
    step0 = sum(steps_per_epoch[:epoch])
    total_steps = sum(steps_per_epoch)
    losses = []
    started = time.perf_counter()
    bar = tqdm(range(steps_per_epoch[epoch]), desc=f"epoch {epoch + 1}/{total_epochs}", unit="batch",
               disable=not run.progress or run.rank != 0, leave=False)
    for b, (n_rows, xb, yb, nb) in zip(bar, batches):
        n_clean = int(round(n_rows * s.clean_fraction))
        clean_rows = torch.randint(clean.shape[0], (n_clean,), generator=gen)
        # Each rank takes its share of the global batch (the stage gave it its noisy rows); DDP averages the gradients.
        clean_rows = clean_rows[run.rank :: run.world]
        for group in opt.param_groups:
            group["lr"] = _lr_at(step0 + b, total_steps, s)
        xb, yb, cb = xb.to(run.dev), yb.to(run.dev), clean[clean_rows].to(run.dev)
        nb = nb.to(run.dev) if use_gradient else None
        loss = _batch_loss(run, net, xb, yb, cb, nb, xb.shape[0])
        if not bool(torch.isfinite(loss)):
            raise _diverged(run.out, f"epoch {epoch + 1}, batch {b + 1}: the loss is {float(loss.detach())}", history, s)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        try:
            opt.step()
        except RuntimeError as exc:  # torch's "value cannot be converted to type float without overflow"
            if "overflow" not in str(exc):
                raise
            raise _diverged(run.out, f"epoch {epoch + 1}, batch {b + 1}: the optimiser step overflowed ({exc})", history) from None
        losses.append(float(loss.detach()))
        if b % 20 == 0:
            bar.set_postfix(loss=f"{losses[-1]:.4f}")
    if not all(bool(torch.isfinite(p).all()) for p in model.parameters()):
        raise _diverged(run.out, f"epoch {epoch + 1}: the weights are no longer finite", history)
    seconds = time.perf_counter() - started
    return {
        "epoch": epoch + 1,
        "stage": "finetune" if epoch >= s.epochs else "main",
        "train_loss": float(np.mean(losses)),
        "seconds": seconds,
        "samples_per_second": len(stage) * (1 + s.clean_fraction) / max(seconds, 1e-9),
    }


def _finish_epoch(run: _Run, ts: TrainingSet, record: Dict[str, Any], validation: Optional[Dict[str, torch.Tensor]],
                  history: List[Dict[str, Any]], total_epochs: int) -> None:
    """Rank 0 after an epoch: validation, the checkpoint (with the state to resume), the loss curve."""
    s, dev = run.settings, run.dev
    if validation is not None:
        record["val"] = evaluate(run.model, validation["noisy"].to(dev), validation["labels"].to(dev), validation["clean"].to(dev),
                                 nearest=validation["nearest"].to(dev), norm=s.label if s.label in POSE_NORMS else None)
    history.append(record)
    extras = {"epoch": torch.tensor(record["epoch"]), "rng": run.gen.get_state(), **_optimizer_tensors(run.opt)}
    save_checkpoint(
        run.model, run.out,
        skeleton=ts.meta["poseset"]["skeleton"],
        provenance={"training": run.run_facts, "data": ts.meta["poseset"]["provenance"]},
        metrics={"history": history, "final": history[-1]},
        extra_tensors=extras,
    )
    _plot(history, run.out / "loss.png")
    if run.progress:
        val = record.get("val")
        text = f" val median rel {val['median_rel']:.3f} clean {val['clean_median']:.4f}" if val else ""
        print(f"epoch {record['epoch']}/{total_epochs}: loss {record['train_loss']:.4f}{text} ({record['seconds']:.0f} s)", file=sys.stderr)


def _diverged(out: Path, what: str, history: List[Dict[str, Any]], settings: Optional[TrainSettings] = None) -> TrainingError:
    kept = f"{out} keeps the checkpoint of epoch {len(history)}" if history else "no checkpoint was written"
    # the options to blame: --lr, and any loss weight far above what training uses (<= 10)
    weights = {"--clean-weight": "clean_weight", "--eikonal": "eikonal_weight", "--gradient-weight": "gradient_weight"}
    large = [f"{o} {getattr(settings, a):g}" for o, a in weights.items() if settings is not None and getattr(settings, a) > 1e3]
    return TrainingError(f"{what} (not finite): training stopped; {kept} (try a lower {', '.join(large) if large else '--lr'})")
