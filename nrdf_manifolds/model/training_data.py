"""What an NRDF trains on: the stages (the main one and the optional fine-tuning one), in memory
or streamed from a sharded training set, their batches, the fixed validation subset, and the
poses that fix the network's feature standardisation. Poses are in the BVH frame."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Iterator, List, Optional, Tuple

import numpy as np
import torch

from ..data.skeleton import Skeleton
from ..labels.training_set import ShardedTrainingSet, TrainingSet, joint_labels
from .settings import TrainingError, TrainSettings

__all__ = [
    "FEATURE_STATS_ROWS",
    "Batch",
    "Stage",
    "StreamStage",
    "in_memory",
    "prior_parents",
    "stages",
    "standardisation_poses",
    "validation",
]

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


def prior_parents(ts: TrainingSet) -> List[int]:
    skeleton = Skeleton.from_dict(ts.meta["poseset"]["skeleton"])
    return list(skeleton.select(ts.joint_names).parents)


#: One batch of a stage: (rows of the global batch, this rank's noisy poses (b, K, 4), labels (b,), nearest data poses or None).
Batch = Tuple[int, torch.Tensor, torch.Tensor, Optional[torch.Tensor]]


@dataclass
class Stage:
    """One stage's samples (BVH frame), labels, nearest data poses (for the gradient terms) and epochs, in memory."""

    noisy: torch.Tensor
    labels: torch.Tensor
    near: Optional[torch.Tensor]
    epochs: int

    def __len__(self) -> int:
        return int(self.noisy.shape[0])

    def batches(self, epoch: int, batch_size: int, rank: int, world: int, gen: torch.Generator) -> Iterator[Batch]:
        """``(rows of the global batch, this rank's noisy poses, labels, nearest poses or None)``
        per batch: a permutation drawn from ``gen``, each rank its rows ``rank::world``."""
        perm = torch.randperm(self.noisy.shape[0], generator=gen)
        for b in range(0, max(1, len(self) // batch_size)):
            rows = perm[b * batch_size : (b + 1) * batch_size]
            n, rows = rows.numel(), rows[rank::world]
            yield n, self.noisy[rows], self.labels[rows], None if self.near is None else self.near[rows]


@dataclass
class StreamStage:
    """A stage streamed from a sharded training set: epoch ``e`` reads the shards in the order
    fixed by ``(seed, e)`` (:meth:`ShardedTrainingSet.batches`), one batch in memory at a time."""

    data: ShardedTrainingSet
    norm: str
    use_gradient: bool
    seed: int
    epochs: int

    def __len__(self) -> int:
        return len(self.data)

    def batches(self, epoch: int, batch_size: int, rank: int, world: int, gen: torch.Generator) -> Iterator[Batch]:
        """As :meth:`Stage.batches`; the order does not use ``gen``."""
        ts = self.data
        for n, got in ts.batches(seed=self.seed, epoch=epoch, batch_size=batch_size, rank=rank, world=world):
            near = ts.to_local(ts.clean[got["nearest"]]) if self.use_gradient else None
            yield n, ts.to_local(got["noisy"]), joint_labels(got["joint_distances"], self.norm).float(), near


def in_memory(ts: TrainingSet, settings: TrainSettings, use_gradient: bool, epochs: int) -> Stage:
    """A stage of ``ts``'s samples and labels in the BVH frame, with each sample's nearest data
    pose (for the gradient term's exact direction) when ``use_gradient``."""
    near = ts.to_local(ts.clean[ts.nearest.long()]) if use_gradient else None
    return Stage(ts.to_local(ts.noisy), ts.labels(settings.norm).float(), near, epochs)


def stage(ts: Any, settings: TrainSettings, use_gradient: bool, epochs: int) -> Any:
    """An in-memory stage of a :class:`TrainingSet`, a streamed one of a :class:`ShardedTrainingSet`."""
    if isinstance(ts, ShardedTrainingSet):
        return StreamStage(ts, settings.norm, use_gradient, settings.seed, epochs)
    return in_memory(ts, settings, use_gradient, epochs)


def stages(ts: Any, fs: Any, settings: TrainSettings, use_gradient: bool) -> List[Any]:
    """The main stage on ``ts`` and, given ``fs`` and fine-tuning epochs, the second stage."""
    main = stage(ts, settings, use_gradient, settings.epochs)
    out = [main]
    if fs is not None and settings.finetune_epochs:
        n_mix = min(int(round(settings.finetune_mix * len(fs))), len(ts))
        if isinstance(fs, ShardedTrainingSet):
            if n_mix:
                raise TrainingError("finetune_mix needs a fine-tuning set in memory (.npz), not a sharded one")
            return out + [stage(fs, settings, use_gradient, settings.finetune_epochs)]
        ft = in_memory(fs, settings, use_gradient, settings.finetune_epochs)
        if n_mix:
            # Main-stage samples alongside the N(0, I) ones, so the second stage does not forget
            # the distances near the data (a fixed subset, drawn from the seed: resumable).
            keep = torch.randperm(len(ts), generator=torch.Generator().manual_seed(settings.seed + 2))[:n_mix]
            if isinstance(main, StreamStage):  # read just those rows from the shards
                main, keep = in_memory(ts.subset(keep), settings, use_gradient, 0), torch.arange(n_mix)
            ft.noisy, ft.labels = torch.cat((ft.noisy, main.noisy[keep])), torch.cat((ft.labels, main.labels[keep]))
            # ft.near is not None exactly when use_gradient (in_memory)
            ft.near = torch.cat((ft.near, main.near[keep])) if ft.near is not None else None
        out.append(ft)
    return out


def validation(vs: Any, settings: TrainSettings) -> Dict[str, torch.Tensor]:
    """The fixed validation subset (noisy poses, labels, clean poses, nearest poses; BVH frame)."""
    n_val = min(settings.val_samples, len(vs))
    rows = torch.randperm(len(vs), generator=torch.Generator().manual_seed(12345))[:n_val]
    if isinstance(vs, ShardedTrainingSet):  # read just those rows
        vs, rows = vs.subset(rows), torch.arange(n_val)
    return {
        "noisy": vs.to_local(vs.noisy[rows]),
        "labels": vs.labels(settings.norm)[rows].float(),
        "clean": vs.to_local(vs.around),
        "nearest": vs.to_local(vs.clean[vs.nearest[rows].long()]),
    }
