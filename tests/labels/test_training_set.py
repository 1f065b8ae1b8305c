"""The training-set builder: labels, resumption after a kill, and torchrun sharding."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from nrdf_manifolds.cli import main
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.errors import TrainingSetError
from nrdf_manifolds.labels.training_set import BuildSettings, TrainingSet, build_training_set
from nrdf_manifolds.math import pose_distance

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # small tensors; see conftest

CLIPS = Path(__file__).resolve().parents[1] / "data" / "clips"
BODY_CLIPS = [CLIPS / "dataset-1_walk_normal_001.bvh", CLIPS / "dataset-1_bow_normal_001.bvh"]


@pytest.fixture(scope="module")
def poseset_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sets") / "body.npz"
    PoseSet.from_bvh(BODY_CLIPS, split="train", recenter=True).save(path)
    return path


def _arrays(path: Path):
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _assert_same_file(a: Path, b: Path):
    x, y = _arrays(a), _arrays(b)
    assert x.keys() == y.keys()
    for key in x:
        np.testing.assert_array_equal(x[key], y[key], err_msg=key)


@pytest.mark.parametrize("metric", ["l2", "l1"])
def test_labels_match_an_exhaustive_search(poseset_file, tmp_path, metric):
    out = tmp_path / "train.npz"
    settings = BuildSettings(samples=1500, chunk=400, candidates=200, norm=metric, seed=3)
    build_training_set(poseset_file, out, settings, progress=False)
    ts = TrainingSet.load(out)
    assert len(ts) == 1500 and ts.noisy.shape[1:] == (20, 4) and ts.settings == settings
    assert not _parts(out).exists()
    # Exhaustive recomputation on a sample of the queries.
    rows = torch.arange(0, 1500, 7)
    d_all = pose_distance(ts.noisy[rows, None], ts.clean[None], metric)
    best = d_all.min(dim=1).values
    torch.testing.assert_close(ts.labels(metric)[rows], best, atol=1e-5, rtol=1e-5)
    # The label is at most the distance to the pose the sample came from (same metric, l2).
    if metric == "l2":
        assert bool((ts.labels("l2") <= ts.source_distance + 1e-5).all())


@pytest.mark.parametrize("index", ["large", "large-flat"])
def test_the_large_index_gives_the_exact_labels(poseset_file, tmp_path, index):
    # A few thousand label poses: the inverted file has few enough lists that 64 probes read them
    # all, and the 200 re-ranked candidates hold the nearest pose whatever the key quantisation.
    exact, large = tmp_path / "exact.npz", tmp_path / f"{index}.npz"
    build_training_set(poseset_file, exact, BuildSettings(samples=600, chunk=300, candidates=200, seed=4), progress=False)
    settings = BuildSettings(samples=600, chunk=300, candidates=200, seed=4, index=index)
    build_training_set(poseset_file, large, settings, progress=False)
    a, b = TrainingSet.load(exact), TrainingSet.load(large)
    assert b.settings == settings and b.settings.index == index
    assert torch.equal(a.noisy, b.noisy) and torch.equal(a.nearest, b.nearest)
    torch.testing.assert_close(a.joint_distances, b.joint_distances, atol=0, rtol=0)
    with pytest.raises(TrainingSetError, match=r"unknown index='hnsw'; expected one of \('exact', 'large'"):
        BuildSettings(samples=10, index="hnsw")


def _parts(out: Path) -> Path:
    return out.with_name(out.name + ".parts")


def test_existing_output_and_foreign_parts_are_refused(poseset_file, tmp_path):
    out = tmp_path / "train.npz"
    settings = BuildSettings(samples=300, chunk=100, candidates=50)
    build_training_set(poseset_file, out, settings, progress=False)
    with pytest.raises(TrainingSetError, match="exists; pass overwrite=True"):
        build_training_set(poseset_file, out, settings, progress=False)
    other = tmp_path / "other.npz"
    _parts(other).mkdir()
    (_parts(other) / "settings.json").write_text('{"format": "something else"}')
    (_parts(other) / "part-00000.npz").write_bytes(b"a part of that other build")
    with pytest.raises(TrainingSetError, match="other settings"):
        build_training_set(poseset_file, other, settings, progress=False)
    assert (_parts(other) / "part-00000.npz").read_bytes() == b"a part of that other build"


def test_a_parts_folder_without_parts_does_not_block_a_corrected_rerun(poseset_file, tmp_path):
    """A build that fails before its first chunk leaves nothing behind, and a settings.json with
    no part beside it (nothing built yet) gives way to the new settings."""
    out = tmp_path / "train.npz"
    _parts(out).mkdir()
    (_parts(out) / "settings.json").write_text('{"format": "something else"}')
    settings = BuildSettings(samples=50, chunk=50, candidates=10)
    assert build_training_set(poseset_file, out, settings, progress=False) == out
    assert not _parts(out).exists() and len(TrainingSet.load(out)) == 50


def _cli(*args: str) -> list:
    return [sys.executable, "-m", "nrdf_manifolds.cli", "make-training-set", *args]


@pytest.mark.slow
def test_a_killed_build_resumes_to_the_same_file(poseset_file, tmp_path):
    args = [str(poseset_file), "--samples", "16000", "--chunk", "400", "--candidates", "64", "--seed", "5", "--quiet"]
    reference = tmp_path / "reference.npz"
    assert main(["make-training-set", *args, "--out", str(reference)]) == 0

    out = tmp_path / "resumed.npz"
    proc = subprocess.Popen(_cli(*args, "--out", str(out)), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(_parts(out).glob("part-*.npz"))) < 3:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = len(list(_parts(out).glob("part-*.npz")))
    assert not out.exists() and 3 <= done_before < 40, "the run should have been killed halfway"
    assert main(["make-training-set", *args, "--out", str(out)]) == 0
    _assert_same_file(out, reference)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_torchrun_with_two_processes_gives_the_single_process_file(poseset_file, tmp_path):
    args = [str(poseset_file), "--samples", "5000", "--chunk", "700", "--candidates", "200", "--seed", "9", "--quiet"]
    single = tmp_path / "single.npz"
    assert main(["make-training-set", *args, "--out", str(single)]) == 0
    sharded = tmp_path / "sharded.npz"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node=2",
        "--nnodes=1",
        f"--master_port={_free_port()}",
        "-m",
        "nrdf_manifolds.cli",
        "make-training-set",
        *args,
        "--out",
        str(sharded),
    ]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    _assert_same_file(sharded, single)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--samples", "0"], "--samples must be an integer in [1, 100000000], got 0"),
        (["--samples", "10", "--sigma", "-1"], "--sigma must be a finite number in (0, 1000000], got -1.0"),
        (["--samples", "10", "--sigma", "inf"], "--sigma must be a finite number in (0, 1000000], got inf"),
        (["--samples", str(10**12)], "--samples must be an integer in [1, 100000000]"),
        (["--samples", str(10**7), "--chunk", "10"], "1000000 chunks, more than 100000; use a larger --chunk"),
    ],
)
def test_bad_arguments_are_one_line_errors(poseset_file, tmp_path, capsys, extra, message):
    assert main(["make-training-set", str(poseset_file), "--out", str(tmp_path / "x.npz"), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists() and not (tmp_path / "x.npz.parts").exists()


def _without_checksum(arrays):
    """The arrays as a file written before training sets carried a checksum."""
    meta = json.loads(str(arrays["meta"]))
    meta.pop("sha256")
    return {**arrays, "meta": np.array(json.dumps(meta))}


def test_load_rejects_tampered_files(poseset_file, tmp_path):
    out = tmp_path / "train.npz"
    build_training_set(poseset_file, out, BuildSettings(samples=200, chunk=100, candidates=50), progress=False)
    assert "sha256" in json.loads(str(_arrays(out)["meta"]))
    # Any edit of a checksummed file: arrays or metadata.
    for key, edit in (
        ("noisy", lambda a: a.__setitem__("noisy", a["noisy"] * 5)),
        ("joint_distances", lambda a: a.__setitem__("joint_distances", -a["joint_distances"])),
        ("meta", lambda a: a.__setitem__("meta", np.array(str(a["meta"]).replace('"sigma": 0.78', '"sigma": 0.88')))),
    ):
        arrays = _arrays(out)
        edit(arrays)
        np.savez(tmp_path / f"edited-{key}.npz", **arrays)
        with pytest.raises(TrainingSetError, match="edited .checksum does not match"):
            TrainingSet.load(tmp_path / f"edited-{key}.npz")
    # A file without a checksum (written before there was one) loads when its invariants hold ...
    np.savez(tmp_path / "legacy.npz", **_without_checksum(_arrays(out)))
    assert torch.equal(TrainingSet.load(tmp_path / "legacy.npz").labels(), TrainingSet.load(out).labels())
    # ... and each broken invariant is named.
    cases = {
        "nearest": (lambda a: a["nearest"] + 10**6, "nearest indices out of range"),
        "joint_distances": (lambda a: a["joint_distances"][:, :3], "joint_distances should have shape"),
        "noisy": (lambda a: a["noisy"] * 5, "noisy are not unit quaternions"),
    }
    for key, (edit, message) in cases.items():
        arrays = _without_checksum(_arrays(out))
        arrays[key] = edit(arrays)
        np.savez(tmp_path / "bad.npz", **arrays)
        with pytest.raises(TrainingSetError, match=message):
            TrainingSet.load(tmp_path / "bad.npz")
    arrays = _without_checksum(_arrays(out))
    for key in ("noisy", "nearest", "joint_distances", "source", "source_distance"):
        arrays[key] = arrays[key][:0]
    np.savez(tmp_path / "empty.npz", **arrays)
    with pytest.raises(TrainingSetError, match="empty: 0 samples"):
        TrainingSet.load(tmp_path / "empty.npz")
    for edit, message in ((lambda d: -d, "outside .0, pi/2."), (lambda d: d * 0.5, "not the distances from the noisy poses")):
        arrays = _without_checksum(_arrays(out))
        arrays["joint_distances"] = edit(arrays["joint_distances"])
        np.savez(tmp_path / "bad.npz", **arrays)
        with pytest.raises(TrainingSetError, match=message):
            TrainingSet.load(tmp_path / "bad.npz")
    with pytest.raises(TrainingSetError, match="no such training set"):
        TrainingSet.load(tmp_path / "none.npz")


def test_shipped_set_by_name_and_gaussian_sampler(tmp_path):
    out = tmp_path / "g.npz"
    build_training_set("hand-val", out, BuildSettings(samples=300, sampler="gaussian", chunk=150, candidates=100), progress=False)
    ts = TrainingSet.load(out)
    assert ts.joint_names[0].startswith("THUMB") and bool((ts.source == -1).all())
    assert bool(torch.isnan(ts.source_distance).all()) and float(ts.labels().min()) > 0


def test_chord_labels_are_the_euclidean_quaternion_distance(poseset_file, tmp_path):
    out = tmp_path / "t.npz"
    build_training_set(poseset_file, out, BuildSettings(samples=300, chunk=300, candidates=50), progress=False)
    ts = TrainingSet.load(out)
    near = ts.clean[ts.nearest]
    aligned = torch.where((near * ts.noisy).sum(-1, keepdim=True) < 0, -near, near)
    torch.testing.assert_close(ts.labels("chord"), (ts.noisy - aligned).flatten(1).norm(dim=-1), atol=1e-5, rtol=1e-5)
    assert bool((ts.labels("chord") <= ts.labels("l2") + 1e-6).all())


def test_labels_against_several_sets_are_the_distance_to_their_union(tmp_path):
    train = PoseSet.from_bvh(BODY_CLIPS[:1], split="train", recenter=True)
    val = PoseSet.from_bvh(BODY_CLIPS[1:], split="val").recenter(train.reference)
    settings = BuildSettings(samples=400, chunk=200, candidates=300, seed=1)
    build_training_set(val, tmp_path / "strict.npz", settings, label_set=train, progress=False)
    build_training_set(val, tmp_path / "union.npz", settings, label_set=[train, val], progress=False)
    strict, union = TrainingSet.load(tmp_path / "strict.npz"), TrainingSet.load(tmp_path / "union.npz")
    torch.testing.assert_close(union.noisy, strict.noisy, rtol=0, atol=0)  # same samples, other labels
    assert union.clean.shape[0] == len(train) + len(val) and union.meta["poseset"]["split"] == "train+val"
    exhaustive = pose_distance(union.noisy[:, None], torch.cat([train.quaternions, val.quaternions])[None]).min(dim=1).values
    torch.testing.assert_close(union.labels(), exhaustive, atol=1e-5, rtol=1e-5)
    assert bool((union.labels() <= strict.labels() + 1e-6).all())
    # the held-out poses are 0.1+ rad from the other clip's poses, so the union labels are clearly smaller
    assert float(union.labels().median()) < 0.9 * float(strict.labels().median())
    torch.testing.assert_close(union.around, val.quaternions, rtol=0, atol=0)


def test_repeated_label_set_option_and_mismatched_label_sets(poseset_file, tmp_path, capsys):
    out = tmp_path / "u.npz"
    args = [
        "make-training-set",
        "body-val",
        "--label-set",
        "body-train",
        "--label-set",
        "body-val",
        "--out",
        str(out),
        "--samples",
        "200",
        "--candidates",
        "100",
        "--quiet",
    ]
    assert main(args) == 0
    ts = TrainingSet.load(out)
    assert ts.meta["poseset"]["split"] == "train+val" and ts.clean.shape[0] == len(PoseSet.from_asset("body-train")) + len(
        PoseSet.from_asset("body-val")
    )
    bad = [
        "make-training-set",
        "body-val",
        "--label-set",
        "body-train",
        "--label-set",
        "hand-val",
        "--out",
        str(tmp_path / "x.npz"),
        "--samples",
        "10",
        "--quiet",
    ]
    assert main(bad) == 2
    assert "label sets: cannot concatenate pose sets with different joints" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()


def test_mirror_adds_the_mirror_images_to_the_poses_and_the_labels(poseset_file, tmp_path, capsys):
    """--mirror: samples around the poses and their mirror images, labelled against both."""
    from nrdf_manifolds.data.mirror import mirror_pose_set

    poses = PoseSet.load(poseset_file)
    out = tmp_path / "m.npz"
    assert (
        main(
            [
                "make-training-set",
                str(poseset_file),
                "--mirror",
                "--out",
                str(out),
                "--samples",
                "400",
                "--candidates",
                "300",
                "--samples-only",
                "--quiet",
            ]
        )
        == 0
    )
    ts = TrainingSet.load(out)
    mirrored = mirror_pose_set(poses).quaternions
    assert ts.meta["settings"]["mirror"] is True and ts.clean.shape[0] == 2 * len(poses)
    torch.testing.assert_close(ts.clean, torch.cat([poses.quaternions, mirrored]), rtol=0, atol=0)
    exhaustive = pose_distance(ts.noisy[:, None], ts.clean[None]).min(dim=1).values
    torch.testing.assert_close(ts.labels(), exhaustive, atol=1e-5, rtol=1e-5)
    # about half the samples are drawn around the mirror images, which are other poses
    assert 0.3 < float((ts.source >= len(poses)).float().mean()) < 0.7
    # a skeleton without sides is refused in one line, nothing written
    bad = tmp_path / "h.npz"
    assert main(["make-training-set", "hand-val", "--mirror", "--out", str(bad), "--samples", "10", "--quiet"]) == 2
    assert "--mirror: the pose set: cannot mirror this skeleton" in capsys.readouterr().err
    assert not bad.exists()
