"""A training run's output folder: the lock a run holds on it, resuming from the checkpoint it
holds (weights, optimiser and RNG state, history), the temporary files a killed run leaves, the
error of a run that diverged, and the loss curve drawn into it.

The folder is a checkpoint (:mod:`~nrdf_manifolds.model.checkpoint`) whose ``"train/"`` tensors
hold the state to resume: an interrupted run resumes to the same weights as an uninterrupted one.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any, ContextManager, Dict, List, Optional, Tuple

import torch

from ..files import output_lock
from .checkpoint import CONFIG, PREVIOUS, WEIGHTS, CheckpointError, read_config
from .nrdf import load_checkpoint
from .settings import TrainingError, TrainSettings

__all__ = ["LOSS_CURVE", "diverged", "load_optimizer", "locked", "optimizer_tensors", "plot_history", "remove_stale", "resume"]

#: The loss curve's file in the run folder.
LOSS_CURVE = "loss.png"


def locked(out: Path) -> ContextManager[None]:
    """The lock on the output folder while a run writes it (:func:`~nrdf_manifolds.files.output_lock`
    on the folder itself: no lock file is left behind, and a folder this created and left empty
    is removed again, so a run that failed before its first checkpoint leaves nothing)."""
    return output_lock(out, TrainingError, "nrdf train", folder=True)


def optimizer_tensors(opt: torch.optim.Optimizer) -> Dict[str, torch.Tensor]:
    """The optimiser's per-parameter state as tensors ``"opt/{param}/{name}"`` (saved with the checkpoint)."""
    out = {}
    for i, state in opt.state_dict()["state"].items():
        for k, v in state.items():
            out[f"opt/{i}/{k}"] = v if torch.is_tensor(v) else torch.tensor(v)
    return out


def load_optimizer(opt: torch.optim.Optimizer, tensors: Dict[str, torch.Tensor]) -> None:
    """Load the state :func:`optimizer_tensors` saved into ``opt``."""
    sd = opt.state_dict()
    state: Dict[int, Dict[str, torch.Tensor]] = {}
    for key, v in tensors.items():
        if key.startswith("opt/"):
            _, i, k = key.split("/", 2)
            state.setdefault(int(i), {})[k] = v
    sd["state"] = state
    opt.load_state_dict(sd)


def _same_run(out: Path, saved: Dict[str, Any], run_facts: Dict[str, Any]) -> None:
    """Refuse a checkpoint whose run facts (settings, data) are not ``run_facts``."""
    provenance = saved.get("provenance")
    facts = provenance.get("training") if isinstance(provenance, dict) else None
    if isinstance(facts, dict) and isinstance(facts.get("settings"), dict):
        # settings added since the checkpoint was written take their defaults
        facts = {**facts, "settings": {**json.loads(json.dumps(asdict(TrainSettings()))), **facts["settings"]}}
    if facts != json.loads(json.dumps(run_facts)):
        raise TrainingError(f"{out} holds a checkpoint of another training run; choose another out= folder or delete it")


def resume(
    out: Path, run_facts: Dict[str, Any], model: torch.nn.Module, opt: torch.optim.Optimizer, gen: torch.Generator, announce: bool
) -> Tuple[List[Dict[str, Any]], int]:
    """``(history, epochs done)`` of the checkpoint in ``out``, its weights, optimiser and RNG
    state loaded into ``model``, ``opt`` and ``gen``; refuses a checkpoint of another run (other
    ``run_facts``) or an incomplete one. ``announce``: say on stderr that the run resumes."""
    try:
        saved = read_config(out)
    except CheckpointError as exc:
        raise TrainingError(f"cannot resume {out}: {exc}; delete the folder to start over") from exc
    _same_run(out, saved, run_facts)
    try:
        loaded, _, extras = load_checkpoint(out, with_extras=True)
    except CheckpointError as exc:
        raise TrainingError(f"cannot resume {out}: {exc}; delete the folder to start over") from exc
    try:
        model.load_state_dict(loaded.state_dict())
        load_optimizer(opt, extras)
        gen.set_state(extras["rng"].to(torch.uint8))
        history = saved["metrics"]["history"]
        start_epoch = int(extras["epoch"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise TrainingError(
            f"cannot resume {out}: its training state is incomplete ({type(exc).__name__}: {exc}); delete the folder to start over"
        ) from exc
    if not (isinstance(history, list) and len(history) == start_epoch >= 1 and all(isinstance(h, dict) for h in history)):
        raise TrainingError(f"cannot resume {out}: its history does not match its epoch {start_epoch}; delete the folder to start over")
    if announce:
        print(f"resuming {out} after epoch {start_epoch}", file=sys.stderr)
    return list(history), start_epoch


def remove_stale(out: Path) -> None:
    """Temporary files of a run killed while writing (atomic_path's ".NAME.<random><suffix>")."""
    for name in (WEIGHTS, CONFIG, LOSS_CURVE):
        for stale in out.glob(f".{name}.*"):
            if stale.name != PREVIOUS:  # the weights an interrupted save kept: needed to resume
                stale.unlink(missing_ok=True)


def diverged(out: Path, what: str, history: List[Dict[str, Any]], settings: Optional[TrainSettings] = None) -> TrainingError:
    """The error of a run whose loss or weights stopped being finite (``what``: where), naming the
    checkpoint kept and the settings to lower."""
    kept = f"{out} keeps the checkpoint of epoch {len(history)}" if history else "no checkpoint was written"
    # the settings to blame: lr, and any loss weight far above what training uses (<= 10)
    weights = ("clean_weight", "eikonal_weight", "gradient_weight")
    large = [f"{a} {getattr(settings, a):g}" for a in weights if settings is not None and getattr(settings, a) > 1e3]
    return TrainingError(f"{what} (not finite): training stopped; {kept} (try a lower {', '.join(large) if large else 'lr'})")


def plot_history(history: List[Dict[str, Any]], path: Path) -> None:
    """The loss curve: training loss, and with validation its mean error and clean-pose median, per epoch."""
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
