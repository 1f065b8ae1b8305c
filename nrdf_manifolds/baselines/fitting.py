"""The training loop the network baselines share: seeded, cosine-decayed Adam over epochs.

:func:`fit_loop` runs ``epochs`` passes over ``n`` training rows in seeded random order, calls
``batch_loss(rows, generator)`` per batch (it returns a dict of scalar tensors; ``"loss"`` is the
one minimised, the others are logged), steps Adam with the learning rate decayed from ``lr`` to
``min_lr`` on a cosine (after an optional linear warm-up), clips the gradient norm if asked, and
keeps an exponential moving average of the weights if asked (copied into the module at the end,
as GFPose and score-SDE evaluate their EMA weights). It returns one row per epoch with the mean
of every logged value.
"""

from __future__ import annotations

import math
from typing import Callable, Dict, Iterable, List, Optional, TypeVar

import torch
from torch import nn
from tqdm import tqdm

__all__ = ["cosine_lr", "fit_loop", "seeded_init"]

BatchLoss = Callable[[torch.Tensor, torch.Generator], Dict[str, torch.Tensor]]
ModuleT = TypeVar("ModuleT", bound=nn.Module)


def cosine_lr(step: int, total: int, lr: float, min_lr: float, warmup: int = 0) -> float:
    """Learning rate at ``step`` of ``total``: linear warm-up over ``warmup`` steps, then a cosine
    from ``lr`` down to ``min_lr``."""
    if warmup and step < warmup:
        return lr * (step + 1) / warmup
    span = max(total - warmup, 1)
    return min_lr + 0.5 * (lr - min_lr) * (1 + math.cos(math.pi * min(step - warmup, span) / span))


def seeded_init(seed: int, build: Callable[[], ModuleT]) -> ModuleT:
    """``build()`` under a forked global RNG seeded with ``seed`` (weight initialisation is then
    reproducible and leaves the caller's RNG state alone)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build()


def fit_loop(
    module: nn.Module,
    parameters: Iterable[nn.Parameter],
    batch_loss: BatchLoss,
    n: int,
    *,
    epochs: int,
    batch_size: int,
    lr: float,
    min_lr: float,
    seed: int,
    desc: str,
    progress: bool = True,
    warmup: int = 0,
    grad_clip: Optional[float] = None,
    ema_decay: Optional[float] = None,
) -> List[Dict[str, float]]:
    """Train ``module`` (module docstring); returns the per-epoch means of ``batch_loss``'s values."""
    params = [p for p in parameters if p.requires_grad]
    opt = torch.optim.Adam(params, lr=lr)
    gen = torch.Generator().manual_seed(seed)
    steps_per_epoch = math.ceil(n / batch_size)
    total = epochs * steps_per_epoch
    ema = [p.detach().clone() for p in params] if ema_decay else None
    ema_weight = 1 - ema_decay if ema_decay else 0.0  # the new weights' share in each EMA step
    history: List[Dict[str, float]] = []
    module.train()
    step = 0
    with tqdm(range(epochs), desc=desc, unit="epoch", disable=not progress, leave=False) as bar:
        for epoch in bar:
            order = torch.randperm(n, generator=gen)
            sums: Dict[str, float] = {}
            for s in range(0, n, batch_size):
                for group in opt.param_groups:
                    group["lr"] = cosine_lr(step, total, lr, min_lr, warmup)
                rows = order[s : s + batch_size]
                values = batch_loss(rows, gen)
                opt.zero_grad()
                values["loss"].backward()
                if grad_clip:
                    torch.nn.utils.clip_grad_norm_(params, grad_clip)
                opt.step()
                if ema is not None:
                    with torch.no_grad():
                        for e, p in zip(ema, params):
                            e.lerp_(p.detach(), ema_weight)
                step += 1
                for k, v in values.items():
                    sums[k] = sums.get(k, 0.0) + float(v.detach()) * rows.numel()
            row = {k: v / n for k, v in sums.items()}
            row["epoch"] = epoch + 1
            history.append(row)
            bar.set_postfix(loss=f"{row['loss']:.4f}")
    if ema is not None:
        with torch.no_grad():
            for e, p in zip(ema, params):
                p.copy_(e)
    module.eval()
    return history
