"""The sets make-training-set writes beside a training set: names, sizes and the held-out split."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nrdf_manifolds.labels.companions import MIN_HELD_OUT, companion_paths, finetune_samples, split_held_out, val_samples


def test_names_and_sizes():
    assert companion_paths(Path("a/train.npz")) == {"finetune": Path("a/train.finetune.npz"), "val": Path("a/train.val.npz")}
    assert companion_paths(Path("a/big.shards"))["finetune"] == Path("a/big.finetune.npz")
    assert (finetune_samples(100_000), finetune_samples(200_000), finetune_samples(2000)) == (100_000, 100_000, 2000)
    assert (val_samples(100_000), val_samples(200_000), val_samples(2000), val_samples(3)) == (20_000, 20_000, 400, 1)


def test_whole_clips_are_held_out_when_there_are_enough():
    clip_ids = np.repeat(np.arange(30), 50)  # 30 clips of 50 frames
    train, held = split_held_out(clip_ids)
    assert len(held) == 150 and set(np.unique(clip_ids[held])) == {9, 19, 29}
    assert not set(clip_ids[train]) & set(clip_ids[held]) and len(train) + len(held) == len(clip_ids)


def test_few_clips_give_the_last_frames_of_each_and_too_few_poses_none():
    clip_ids = np.repeat(np.arange(3), [100, 100, 5])
    train, held = split_held_out(clip_ids)
    assert len(held) == 20 == MIN_HELD_OUT  # the last 10% of 100, 100 and 5 frames
    for c, n in ((0, 100), (1, 100)):
        rows = np.flatnonzero(clip_ids == c)
        assert set(rows[-10:]) <= set(held) and not set(rows[:-10]) & set(held)
    train, held = split_held_out(np.zeros(300, dtype=int))  # one clip: its last 30 frames
    assert held.tolist() == list(range(270, 300)) and train.tolist() == list(range(270))
    assert split_held_out(np.zeros(150, dtype=int), 0.0) is None
    assert split_held_out(np.zeros(30, dtype=int)) is None  # 3 held-out poses: fewer than MIN_HELD_OUT
