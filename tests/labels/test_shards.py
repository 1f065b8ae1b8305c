"""Sharded training sets: the same samples as the .npz, refused when edited, and a streamed epoch
that yields every sample once in an order fixed by (seed, epoch), split disjointly across ranks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from nrdf_manifolds.cli import main
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.errors import TrainingSetError
from nrdf_manifolds.labels.shards import epoch_batches, rank_share
from nrdf_manifolds.labels.training_set import BuildSettings, ShardedTrainingSet, TrainingSet, build_training_set, load_training_set

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CLIPS = Path(__file__).resolve().parents[1] / "data" / "clips"
SETTINGS = BuildSettings(samples=700, chunk=100, candidates=50, seed=4)
COLUMNS = ("noisy", "nearest", "joint_distances", "source", "source_distance")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The same settings built as one .npz and as shards (7 shards of 100)."""
    root = tmp_path_factory.mktemp("shards")
    poses = PoseSet.from_bvh([CLIPS / "dataset-1_walk_normal_001.bvh"], recenter=True)
    build_training_set(poses, root / "train.npz", SETTINGS, progress=False)
    build_training_set(poses, root / "train.shards", SETTINGS, progress=False)
    return root / "train.npz", root / "train.shards"


def test_the_sharded_build_holds_the_single_files_samples_and_labels(built):
    npz, shards = built
    ts, ss = TrainingSet.load(npz), load_training_set(shards)
    assert isinstance(ss, ShardedTrainingSet) and shards.is_dir() and not shards.with_name("train.shards.parts").exists()
    assert len(ss) == len(ts) == 700 and list(ss.shards.rows) == [100] * 7
    assert ss.meta == {k: v for k, v in ts.meta.items() if k != "sha256"} and ss.settings == SETTINGS
    every = ss.subset(torch.arange(len(ss)))
    for key in COLUMNS + ("clean", "reference", "around"):
        assert torch.equal(getattr(every, key), getattr(ts, key)), key
    assert torch.equal(ss.labels("l2"), ts.labels("l2").float())
    # A shard is a memory map of plain .npy, no pickle
    mm = np.load(shards / "shard-00003.noisy.npy", mmap_mode="r", allow_pickle=False)
    assert isinstance(mm, np.memmap) and mm.shape == (100, 20, 4) and mm.dtype == np.float32


def test_an_edited_or_missing_shard_is_refused(built, tmp_path):
    import shutil

    _, shards = built
    copy = tmp_path / "copy.shards"
    shutil.copytree(shards, copy)
    a = np.load(copy / "shard-00002.joint_distances.npy")
    a[5, 3] += 0.01
    np.save(copy / "shard-00002.joint_distances.npy", a)
    with pytest.raises(TrainingSetError, match=r"shard-00002\.joint_distances\.npy: edited"):
        ShardedTrainingSet.open(copy)
    (copy / "shard-00002.joint_distances.npy").unlink()
    with pytest.raises(TrainingSetError, match="missing"):
        ShardedTrainingSet.open(copy)
    shutil.copy(shards / "shard-00001.joint_distances.npy", copy / "shard-00002.joint_distances.npy")
    with pytest.raises(TrainingSetError, match="edited"):  # same shape, another shard's content
        ShardedTrainingSet.open(copy)
    shutil.copy(shards / "shard-00002.joint_distances.npy", copy / "shard-00002.joint_distances.npy")
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["rows"][0] = 99
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(TrainingSetError, match="manifest was edited"):
        ShardedTrainingSet.open(copy)
    (copy / "manifest.json").unlink()
    with pytest.raises(TrainingSetError, match="no manifest.json"):
        ShardedTrainingSet.open(copy)
    with pytest.raises(TrainingSetError, match="exists; pass overwrite=True"):
        build_training_set(PoseSet.from_bvh([CLIPS / "dataset-1_walk_normal_001.bvh"], recenter=True), shards, SETTINGS, progress=False)


SIZES = [100, 100, 100, 37, 100, 100, 64]  # shards of unequal size, as the last chunk of a build


def _epoch(seed, epoch, batch=48, **kw):
    return [b.copy() for b in epoch_batches(SIZES, seed=seed, epoch=epoch, batch_size=batch, window=2, **kw)]


def test_an_epoch_yields_every_sample_once_in_an_order_fixed_by_seed_and_epoch():
    n = sum(SIZES)
    first = _epoch(3, 0)
    order = np.concatenate(first)
    assert np.array_equal(np.sort(order), np.arange(n))  # every sample exactly once
    assert [len(b) for b in first[:-1]] == [48] * (n // 48) and len(first[-1]) == n % 48
    assert np.array_equal(np.concatenate(_epoch(3, 0)), order)  # same seed, same order
    assert not np.array_equal(np.concatenate(_epoch(4, 0)), order)  # other seed, other order
    second = np.concatenate(_epoch(3, 1))
    assert not np.array_equal(second, order) and np.array_equal(np.sort(second), np.arange(n))
    # epoch 1's order does not depend on having read epoch 0 (a resumed run)
    assert np.array_equal(np.concatenate(_epoch(3, 1)), second)
    assert sum(len(b) for b in _epoch(3, 0, drop_last=True)) == (n // 48) * 48
    # shuffled across shards: the first batch mixes rows of two shards, in no sorted order
    shard_of = np.searchsorted(np.cumsum(SIZES), first[0], side="right")
    assert len(set(shard_of.tolist())) == 2 and not np.array_equal(first[0], np.sort(first[0]))


def test_ranks_read_disjoint_rows_that_together_cover_each_batch():
    for world in (2, 3):
        for batch in _epoch(5, 2):
            shares = [rank_share(batch, r, world) for r in range(world)]
            together = np.concatenate(shares)
            assert len(together) == len(batch) and np.array_equal(np.sort(together), np.sort(batch))
    n = sum(SIZES)
    per_rank = [np.concatenate([rank_share(b, r, 2) for b in _epoch(5, 2)]) for r in range(2)]
    assert not set(per_rank[0].tolist()) & set(per_rank[1].tolist())
    assert np.array_equal(np.sort(np.concatenate(per_rank)), np.arange(n))


def test_streamed_batches_gather_the_samples_of_their_rows(built):
    npz, shards = built
    ts, ss = TrainingSet.load(npz), ShardedTrainingSet.open(shards, verify=False)
    ids = np.concatenate(list(epoch_batches(ss.shards.rows, seed=1, epoch=0, batch_size=64)))
    seen = []
    for rank in range(2):
        rows = [rank_share(b, rank, 2) for b in epoch_batches(ss.shards.rows, seed=1, epoch=0, batch_size=64)]
        for (n_global, got), r in zip(ss.batches(seed=1, epoch=0, batch_size=64, rank=rank, world=2), rows):
            assert n_global in (64, 700 % 64)
            assert torch.equal(got["noisy"], ts.noisy[r]) and torch.equal(got["joint_distances"], ts.joint_distances[r])
            assert torch.equal(got["nearest"], ts.nearest[r])
            seen.append(r)
    assert np.array_equal(np.sort(np.concatenate(seen)), np.sort(ids)) and len(ids) == 700


def test_cli_writes_the_sharded_layout(tmp_path, capsys):
    poses = tmp_path / "walk.npz"
    PoseSet.from_bvh([CLIPS / "dataset-1_walk_normal_001.bvh"], recenter=True).save(poses)
    assert (
        main(
            [
                "make-training-set",
                str(poses),
                "--out",
                str(tmp_path / "t.shards"),
                "--samples",
                "120",
                "--chunk",
                "50",
                "--candidates",
                "20",
                "--quiet",
            ]
        )
        == 0
    )
    assert list(ShardedTrainingSet.open(tmp_path / "t.shards").shards.rows) == [50, 50, 20]
    assert (
        main(
            [
                "make-training-set",
                str(poses),
                "--out",
                str(tmp_path / "t2"),
                "--sharded",
                "--samples",
                "60",
                "--candidates",
                "20",
                "--quiet",
            ]
        )
        == 0
    )
    assert len(load_training_set(tmp_path / "t2")) == 60
    assert main(["make-training-set", str(poses), "--out", str(tmp_path / "t.txt"), "--samples", "60", "--quiet"]) == 2
    assert ".shards" in capsys.readouterr().err
