"""Training: a small model learns real distances, resumes exactly, trains under torchrun, and streams a sharded set."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from nrdf_manifolds.cli import main
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.errors import TrainingError
from nrdf_manifolds.labels.training_set import BuildSettings, TrainingSet, build_training_set
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.checkpoint import read_config
from nrdf_manifolds.model.training import TrainSettings, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # small tensors; see conftest

CLIPS = Path(__file__).resolve().parents[1] / "data" / "clips"
SMALL = dict(encoder_hidden=16, encoder_out=8, decoder=(64, 32), batch_size=128, val_samples=2000)


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    """Real poses of two clips; validation on held-out noisy poses (another seed)."""
    root = tmp_path_factory.mktemp("train")
    poses = PoseSet.from_bvh([CLIPS / "dataset-1_walk_normal_001.bvh", CLIPS / "dataset-1_bow_normal_001.bvh"], recenter=True)
    build_training_set(poses, root / "train.npz", BuildSettings(samples=6000, chunk=3000, candidates=100), progress=False)
    build_training_set(poses, root / "val.npz", BuildSettings(samples=2000, chunk=2000, candidates=100, seed=1), progress=False)
    return root / "train.npz", root / "val.npz"


@pytest.mark.slow  # 5 s; the held-out variant below stays in the fast suite
def test_a_small_model_beats_a_constant_predictor(sets, tmp_path):
    train_set, val_set = sets
    model = train(train_set, tmp_path / "m", TrainSettings(epochs=6, **SMALL), val_set=val_set, progress=False)
    vs = TrainingSet.load(val_set)

    x = vs.to_local(vs.noisy)
    y = vs.labels("l2")
    with torch.no_grad():
        err = (model(x) - y).abs().mean()
    constant = (y - y.median()).abs().mean()  # the best constant under L1
    assert float(err) < 0.6 * float(constant), (float(err), float(constant))
    history = read_config(tmp_path / "m")["metrics"]["history"]
    assert len(history) == 6 and history[-1]["train_loss"] < history[0]["train_loss"]
    assert {"bins", "clean_median", "median_rel"} <= set(history[-1]["val"])
    assert (tmp_path / "m" / "loss.png").stat().st_size > 0


@pytest.mark.slow  # seconds (a training or a whole clip's fit): CI runs it with -m slow
def test_a_small_model_beats_a_constant_predictor_around_held_out_poses(tmp_path):
    """Noise around poses it never saw (the last quarter of each clip), labelled against all the
    data: the prior generalises instead of memorising its training frames."""
    poses = PoseSet.from_bvh([CLIPS / "dataset-1_walk_normal_001.bvh", CLIPS / "dataset-1_bow_normal_001.bvh"], recenter=True)
    frames = torch.from_numpy(poses.frame_ids).long()
    last = torch.zeros(len(poses), dtype=torch.bool)
    for c in range(len(poses.clips)):
        mine = torch.from_numpy(poses.clip_ids == c)
        last |= mine & (frames >= torch.quantile(frames[mine].double(), 0.75).long())
    train_poses, held_out = poses.subset(torch.nonzero(~last)[:, 0]), poses.subset(torch.nonzero(last)[:, 0])
    build_training_set(train_poses, tmp_path / "train.npz", BuildSettings(samples=6000, chunk=3000, candidates=100), progress=False)
    build_training_set(
        held_out,
        tmp_path / "val.npz",
        BuildSettings(samples=1500, candidates=100, seed=1),
        label_set=[train_poses, held_out],
        progress=False,
    )
    model = train(tmp_path / "train.npz", tmp_path / "m", TrainSettings(epochs=6, **SMALL), progress=False)
    vs = TrainingSet.load(tmp_path / "val.npz")

    y = vs.labels("l2")
    with torch.no_grad():
        err = (model(vs.to_local(vs.noisy)) - y).abs().mean()
        clean = model(vs.to_local(vs.around)).median()
    constant = (y - y.median()).abs().mean()
    assert float(err) < 0.3 * float(constant), (float(err), float(constant))  # measured 0.13
    assert float(clean) < 0.3 * float(y.median())  # unseen poses sit near the zero set (measured 0.15)


@pytest.mark.slow  # seconds (a training or a whole clip's fit): CI runs it with -m slow
def test_training_is_deterministic_and_resumes_to_the_same_weights(sets, tmp_path):
    train_set, _ = sets
    full = train(train_set, tmp_path / "full", TrainSettings(epochs=3, **SMALL), progress=False)
    # An "interrupted" run: stop after 1 epoch, then continue the same run to 3 epochs.
    first = TrainSettings(epochs=3, **SMALL)
    part = tmp_path / "part"
    train(train_set, part, TrainSettings(epochs=1, **SMALL), progress=False)
    with pytest.raises(TrainingError, match="another training run"):
        train(train_set, part, first, progress=False)  # other settings: refused, not mixed
    import shutil

    shutil.rmtree(part)
    _train_interrupted(train_set, part, first, stop_after=1)
    resumed = train(train_set, part, first, progress=False)
    x = TrainingSet.load(train_set).noisy[:500]
    assert torch.equal(resumed(x), full(x))
    assert torch.equal(NRDF.load(part)(x), full(x))


def test_resuming_with_another_validation_set_is_refused(sets, tmp_path):
    """The history's validation numbers must all mean the same thing: a run validated on one set
    does not resume against another, even one with the same file name."""
    train_set, val_set = sets
    out, settings = tmp_path / "m", TrainSettings(epochs=2, **SMALL)
    _train_interrupted(train_set, out, settings, stop_after=1, val_set=val_set)
    facts = read_config(out)["provenance"]["training"]["val_set"]
    assert facts["path"] == "val.npz" and facts["samples"] == 2000 and len(facts["labels_against"]) == 16
    (tmp_path / "v").mkdir()
    other = tmp_path / "v" / "val.npz"
    walk = PoseSet.from_bvh([CLIPS / "dataset-1_walk_normal_001.bvh"], recenter=True)
    build_training_set(walk, other, BuildSettings(samples=300, candidates=50, seed=4), progress=False)
    with pytest.raises(TrainingError, match="another training run"):
        train(train_set, out, settings, val_set=other, progress=False)
    train(train_set, out, settings, val_set=val_set, progress=False)
    assert len(read_config(out)["metrics"]["history"]) == 2


@pytest.mark.slow  # 5 s of training; resuming is also covered fast by the deterministic-resume test
def test_finetune_mix_resumes_exactly_and_keeps_the_main_set_in_the_second_stage(sets, tmp_path):
    train_set, val_set = sets
    poses = PoseSet.from_bvh([CLIPS / "dataset-1_walk_normal_001.bvh", CLIPS / "dataset-1_bow_normal_001.bvh"], recenter=True)
    gauss = tmp_path / "gauss.npz"
    build_training_set(poses, gauss, BuildSettings(samples=1500, sampler="gaussian", candidates=50), progress=False)
    mixed = TrainSettings(epochs=1, finetune_epochs=2, finetune_mix=1.0, **SMALL)
    full = train(train_set, tmp_path / "full", mixed, finetune_set=gauss, progress=False)
    # interrupted inside the second stage, then resumed: the mixed-in subset is the same
    _train_interrupted(train_set, tmp_path / "part", mixed, stop_after=2, finetune_set=gauss)
    resumed = train(train_set, tmp_path / "part", mixed, finetune_set=gauss, progress=False)
    x = TrainingSet.load(train_set).noisy[:300]
    assert torch.equal(resumed(x), full(x))
    plain = train(train_set, tmp_path / "plain", TrainSettings(epochs=1, finetune_epochs=2, **SMALL), finetune_set=gauss, progress=False)
    assert [h["stage"] for h in read_config(tmp_path / "full")["metrics"]["history"]] == ["main", "finetune", "finetune"]
    ts = TrainingSet.load(train_set)
    with torch.no_grad():
        near = ts.to_local(ts.noisy[:2000])
        err = {k: float((m(near) - ts.labels()[:2000]).abs().mean()) for k, m in (("mixed", full), ("plain", plain))}
    assert err["mixed"] < err["plain"], err  # the main set's distances are not forgotten
    with pytest.raises(TrainingError, match="finetune_mix"):
        TrainSettings(finetune_mix=-0.5)


def _train_interrupted(train_set, out, settings, stop_after, **kwargs):
    """Run ``train`` and stop it (as a kill would) right after ``stop_after`` checkpoints."""
    import nrdf_manifolds.model.training as T

    calls = {"n": 0}
    original = T.save_checkpoint

    def save_then_maybe_stop(*args, **kwargs):
        original(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == stop_after:
            raise KeyboardInterrupt

    T.save_checkpoint = save_then_maybe_stop
    try:
        with pytest.raises(KeyboardInterrupt):
            train(train_set, out, settings, progress=False, **kwargs)
    finally:
        T.save_checkpoint = original


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_torchrun_ddp_with_two_processes_saves_a_loadable_checkpoint(sets, tmp_path):
    train_set, val_set = sets
    out = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node=2",
        "--nnodes=1",
        f"--master_port={_free_port()}",
        "-m",
        "nrdf_manifolds.cli",
        "train",
        str(train_set),
        "--val",
        str(val_set),
        "--out",
        str(out),
        "--epochs",
        "2",
        "--batch-size",
        "128",
        "--encoder-hidden",
        "16",
        "--encoder-out",
        "8",
        "--decoder",
        "64",
        "32",
        "--quiet",
        "--gradient-weight",
        "0",  # the default recipe's gradient term is single-process only
    ]
    done = subprocess.run(cmd, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    model = NRDF.load(out)
    config = read_config(out)
    assert config["provenance"]["training"]["world_size"] == 2
    assert len(config["metrics"]["history"]) == 2
    x = TrainingSet.load(train_set).noisy[:10]
    assert torch.isfinite(model(x)).all()


def test_cli_errors(sets, tmp_path, capsys):
    train_set, _ = sets
    assert main(["train", str(tmp_path / "none.npz"), "--out", str(tmp_path / "m")]) == 2
    assert "no such training set" in capsys.readouterr().err
    assert main(["train", str(train_set), "--out", str(tmp_path / "m"), "--epochs", "0"]) == 2
    assert "--epochs must be an integer in [1, 100000], got 0" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()


def _scaled_distance_field(target: torch.Tensor, norm: str):
    """A module class ``Exact(scale)``: ``scale`` times the exact distance to ``target`` under
    ``norm``, whose gradient norm and direction are known in closed form."""
    from nrdf_manifolds.math import pose_distance

    class Exact(torch.nn.Module):
        def __init__(self, scale):
            super().__init__()
            self.scale = scale

        def forward(self, x):
            return self.scale * pose_distance(x, target, norm)

    return Exact


@pytest.mark.parametrize("norm", ["l2", "l1", "mean"])
def test_eikonal_penalty_vanishes_on_an_exact_field(norm, gen):
    from nrdf_manifolds.math import random_quaternion
    from nrdf_manifolds.model.training import EIKONAL_NORM, eikonal_penalty

    K = 6
    target = random_quaternion(K, generator=gen, dtype=torch.float64)

    Exact = _scaled_distance_field(target, norm)

    # away from the target and from every joint's antipode the exact field's gradient norm is c
    x = random_quaternion(64, K, generator=gen, dtype=torch.float64)
    c = EIKONAL_NORM[norm](K)
    assert float(eikonal_penalty(Exact(1.0), x, c).detach()) < 1e-12
    torch.testing.assert_close(eikonal_penalty(Exact(3.0), x, c), torch.tensor((2 * c) ** 2, dtype=torch.float64))


def test_eikonal_settings_are_checked():
    with pytest.raises(TrainingError, match="eikonal term needs a label norm"):
        TrainSettings(norm="chord", eikonal_weight=0.1)
    with pytest.raises(TrainingError, match=r"eikonal_weight must be a finite number >= 0, got -1.0"):
        TrainSettings(eikonal_weight=-1.0)


@pytest.mark.slow
def test_training_with_the_eikonal_term_keeps_the_gradient_norm_near_one(sets, tmp_path):
    from nrdf_manifolds.manifolds import ProductQuaternionExact

    train_set, val_set = sets

    vs = TrainingSet.load(val_set)
    x = vs.to_local(vs.noisy[:500])
    spread = {}
    for w in (0.0, 1.0):
        model = train(train_set, tmp_path / f"m{w}", TrainSettings(epochs=3, eikonal_weight=w, **SMALL), val_set=val_set, progress=False)
        f, g = model.distance_and_grad(x)
        n = ProductQuaternionExact(model.num_joints).egrad2rgrad(x, g).flatten(1).norm(dim=1)
        spread[w] = float((n - 1).abs().median())
    assert spread[1.0] < 0.5 * spread[0.0]


# ------------------------------------------------------------------ the gradient (Sobolev) term
def test_gradient_penalty_vanishes_on_the_exact_field_and_measures_a_scaled_one(gen):
    from nrdf_manifolds.math import pose_distance, random_quaternion
    from nrdf_manifolds.model.training import gradient_penalty

    K = 6
    target = random_quaternion(K, generator=gen, dtype=torch.float64)

    Exact = _scaled_distance_field(target, "l2")

    x = random_quaternion(64, K, generator=gen, dtype=torch.float64)
    nearest = target.expand(64, K, 4)
    assert float(gradient_penalty(Exact(1.0), x, nearest, "l2").detach()) < 1e-20
    # grad of 3 d is 3 grad d: the penalty is |2 grad d|^2 = 4 (unit-norm exact gradient)
    torch.testing.assert_close(gradient_penalty(Exact(3.0), x, nearest, "l2"), torch.tensor(4.0, dtype=torch.float64))
    # only the poses at least min_distance away count
    d = pose_distance(x, nearest)
    far = float(d.median())
    torch.testing.assert_close(gradient_penalty(Exact(3.0), x, nearest, "l2", min_distance=far), torch.tensor(4.0, dtype=torch.float64))


def test_batch_loss_without_the_nearest_poses_names_the_term_that_needs_them(gen):
    from nrdf_manifolds.errors import InputTypeError
    from nrdf_manifolds.math import random_quaternion
    from nrdf_manifolds.model.losses import batch_loss

    K = 6
    net = _scaled_distance_field(random_quaternion(K, generator=gen, dtype=torch.float64), "l2")(1.0)
    x = random_quaternion(16, K, generator=gen, dtype=torch.float64)
    y, clean = torch.ones(16, dtype=torch.float64), x[:0]
    assert TrainSettings().gradient_weight > 0  # the default has the gradient term
    with pytest.raises(InputTypeError, match="the gradient term .* needs the nearest data poses") as caught:
        batch_loss(net, TrainSettings(), gen, 1.0, x, y, clean, None, 16)
    assert isinstance(caught.value, TypeError)  # what indexing None raised before
    with pytest.raises(InputTypeError, match="the segment samples .* need the nearest data poses"):
        batch_loss(net, TrainSettings(gradient_weight=0.0, segment_fraction=0.5), gen, 1.0, x, y, clean, None, 16)
    no_terms = TrainSettings(gradient_weight=0.0, segment_fraction=0.0, eikonal_weight=0.0)
    assert torch.isfinite(batch_loss(net, no_terms, gen, 1.0, x, y, clean, None, 16))  # none needed: no error


def test_segment_samples_lie_on_the_geodesic_with_exact_labels(gen):
    from nrdf_manifolds.math import pose_distance, random_quaternion
    from nrdf_manifolds.model.training import segment_samples

    x = random_quaternion(50, 5, generator=gen, dtype=torch.float64)
    y = random_quaternion(50, 5, generator=gen, dtype=torch.float64)
    labels = pose_distance(x, y)
    points, new = segment_samples(x, labels, y, torch.Generator().manual_seed(0))
    torch.testing.assert_close(pose_distance(points, y), new)
    torch.testing.assert_close(pose_distance(x, points) + new, labels)


def test_gradient_and_shape_settings_are_checked():
    for bad in (
        dict(gradient_weight=-1.0),
        dict(gradient_weight=float("nan")),
        dict(gradient_fraction=0.0),
        dict(gradient_min_distance=float("inf")),
        dict(segment_fraction=2.0),
        dict(output_beta=0.0),
    ):
        with pytest.raises(TrainingError):
            TrainSettings(**bad)
    with pytest.raises(TrainingError, match="geodesic label norm"):
        TrainSettings(norm="chord", gradient_weight=1.0)
    with pytest.raises(TrainingError, match="L2 labels only"):
        TrainSettings(norm="l1", segment_fraction=0.5)
    with pytest.raises(TrainingError, match="unknown feature_stats 'raw'"):
        TrainSettings(feature_stats="raw")


@pytest.mark.parametrize("stats", ["clean", "noisy"])
def test_the_feature_standardisation_is_measured_on_the_poses_named(sets, tmp_path, stats):
    from nrdf_manifolds.model.nrdf import pose_features
    from nrdf_manifolds.model.training import standardisation_poses

    train_set, _ = sets
    ts = TrainingSet.load(train_set)
    model = train(train_set, tmp_path / stats, TrainSettings(epochs=1, feature_stats=stats, **SMALL), progress=False)
    poses = standardisation_poses(ts, stats)
    assert poses.shape[1:] == ts.clean.shape[1:] and poses.shape[0] == (len(ts.clean) if stats == "clean" else len(ts))
    feats = pose_features(poses)
    torch.testing.assert_close(model.feature_mean, feats.mean(0))
    torch.testing.assert_close(model.feature_scale, feats.std(0).clamp_min(1e-2))
    assert read_config(tmp_path / stats)["provenance"]["training"]["settings"]["feature_stats"] == stats
    # the data poses barely vary in some features; the noisy samples spread over all of them
    if stats == "noisy":
        assert float(model.feature_scale.min()) > float(pose_features(ts.clean).std(0).clamp_min(1e-2).min())


@pytest.mark.slow
def test_the_gradient_term_aligns_the_fields_gradient_with_the_exact_direction(sets, tmp_path):
    """Same model, data and seed, with and without the gradient term: the term turns the field's
    gradient towards the direction of each held-out noisy pose's nearest data pose."""
    from nrdf_manifolds.model.diagnostics import gradient_agreement

    train_set, val_set = sets
    vs = TrainingSet.load(val_set)
    x = vs.to_local(vs.noisy[:1000])
    near = vs.to_local(vs.clean[vs.nearest[:1000].long()])
    cosine, unit = {}, {}
    for w in (0.0, 1.0):
        model = train(train_set, tmp_path / f"g{w}", TrainSettings(epochs=3, gradient_weight=w, **SMALL), val_set=val_set, progress=False)
        summary = gradient_agreement(model, x, near).summary(min_distance=0.1)
        cosine[w], unit[w] = summary["median_cosine"], summary["unit_share"]
        assert "gradient" in read_config(tmp_path / f"g{w}")["metrics"]["final"]["val"]
    assert cosine[1.0] > cosine[0.0] + 0.05, cosine
    assert unit[1.0] > unit[0.0] + 0.2, unit


# ---------------------------------------------------------------------------- sharded (streamed) training sets
TINY = dict(encoder_hidden=16, encoder_out=8, decoder=(32,), batch_size=128, val_samples=500)


@pytest.fixture(scope="module")
def sharded(tmp_path_factory):
    root = tmp_path_factory.mktemp("stream")
    poses = PoseSet.from_bvh([CLIPS / "dataset-1_walk_normal_001.bvh", CLIPS / "dataset-1_bow_normal_001.bvh"], recenter=True)
    build_training_set(poses, root / "train.shards", BuildSettings(samples=3000, chunk=400, candidates=100), progress=False)
    build_training_set(poses, root / "val.shards", BuildSettings(samples=600, chunk=300, candidates=100, seed=1), progress=False)
    build_training_set(poses, root / "val.npz", BuildSettings(samples=600, chunk=300, candidates=100, seed=1), progress=False)
    return root


def test_training_on_a_sharded_set_lowers_the_loss_and_saves_a_loadable_checkpoint(sharded, tmp_path):
    model = train(sharded / "train.shards", tmp_path / "m", TrainSettings(epochs=4, **TINY), val_set=sharded / "val.shards", progress=False)
    history = read_config(tmp_path / "m")["metrics"]["history"]
    assert len(history) == 4 and history[-1]["train_loss"] < 0.8 * history[0]["train_loss"], [h["train_loss"] for h in history]
    vs = TrainingSet.load(sharded / "val.npz")
    x = vs.to_local(vs.noisy)
    with torch.no_grad():
        assert torch.equal(NRDF.load(tmp_path / "m")(x), model(x))
        err = (model(x) - vs.labels("l2")).abs().mean()
    constant = (vs.labels("l2") - vs.labels("l2").median()).abs().mean()
    assert float(err) < float(constant)
    # the sharded validation set gives the .npz's validation poses and labels
    from nrdf_manifolds.labels.training_set import ShardedTrainingSet
    from nrdf_manifolds.model.training_data import validation as _validation

    a, b = _validation(ShardedTrainingSet.open(sharded / "val.shards"), settings := TrainSettings(**TINY)), _validation(vs, settings)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow  # 4 s of training; the deterministic-resume test covers the .npz path fast
def test_an_interrupted_streamed_run_resumes_to_the_same_weights(sharded, tmp_path):
    settings = TrainSettings(epochs=3, **TINY)
    full = train(sharded / "train.shards", tmp_path / "full", settings, progress=False)
    _train_interrupted(sharded / "train.shards", tmp_path / "part", settings, stop_after=1)
    resumed = train(sharded / "train.shards", tmp_path / "part", settings, progress=False)
    x = TrainingSet.load(sharded / "val.npz").noisy[:200]
    assert torch.equal(resumed(x), full(x))


@pytest.mark.slow
def test_torchrun_ddp_on_a_sharded_set(sharded, tmp_path):
    out = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node=2",
        "--nnodes=1",
        f"--master_port={_free_port()}",
        "-m",
        "nrdf_manifolds.cli",
        "train",
        str(sharded / "train.shards"),
        "--out",
        str(out),
        "--epochs",
        "2",
        "--batch-size",
        "128",
        "--encoder-hidden",
        "16",
        "--encoder-out",
        "8",
        "--decoder",
        "32",
        "--quiet",
        "--gradient-weight",
        "0",  # the default recipe's gradient term is single-process only
    ]
    done = subprocess.run(cmd, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    config = read_config(out)
    assert config["provenance"]["training"]["world_size"] == 2 and len(config["metrics"]["history"]) == 2
    x = TrainingSet.load(sharded / "val.npz").noisy[:10]
    assert torch.isfinite(NRDF.load(out)(x)).all()


def test_fine_tuning_after_a_streamed_stage_mixes_rows_read_from_the_shards(sharded, tmp_path):
    poses = PoseSet.from_bvh([CLIPS / "dataset-1_walk_normal_001.bvh", CLIPS / "dataset-1_bow_normal_001.bvh"], recenter=True)
    build_training_set(
        poses, tmp_path / "gauss.npz", BuildSettings(samples=500, chunk=500, candidates=50, sampler="gaussian", seed=2), progress=False
    )
    build_training_set(
        poses, tmp_path / "gauss.shards", BuildSettings(samples=500, chunk=500, candidates=50, sampler="gaussian", seed=2), progress=False
    )
    settings = TrainSettings(epochs=1, finetune_epochs=1, finetune_mix=0.5, **TINY)
    train(sharded / "train.shards", tmp_path / "m", settings, finetune_set=tmp_path / "gauss.npz", progress=False)
    history = read_config(tmp_path / "m")["metrics"]["history"]
    assert [h["stage"] for h in history] == ["main", "finetune"]
    assert history[1]["samples_per_second"] > 0
    with pytest.raises(TrainingError, match="finetune_mix needs a fine-tuning set in memory"):
        train(sharded / "train.shards", tmp_path / "m2", settings, finetune_set=tmp_path / "gauss.shards", progress=False)
    assert not (tmp_path / "m2").exists()
