"""Robustness sweep of every ``nrdf`` command.

Each command, given a missing input, a malformed BVH, a pose set of another skeleton, NaN poses,
a corrupted or edited checkpoint, or an output path in a missing or a read-only folder, exits with
status 2 and one ``nrdf <cmd>: error: ...`` line on stderr, no traceback, and writes nothing: no
file at the output path and no temporary file (``.NAME.XXXX.tmp``, see
:func:`nrdf_manifolds.files.atomic_path`) beside it.

A killed ``nrdf train`` resumes to the weights of an uninterrupted run (below, with a real
SIGKILL, and for a kill between the weights' and ``config.json``'s renames). The same for
``nrdf make-training-set`` is ``tests/test_training_data.py::test_a_killed_build_resumes_to_the_same_file``.

Read-only folders are ``chmod 0o555``: the tests run as root, for whom writes would succeed, so
the commands judge a folder by its permission bits too (``nrdf_manifolds/cli/_paths.py``).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List, NamedTuple, Optional, Tuple

import numpy as np
import pytest
import torch

from nrdf_manifolds.cli import main
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.files import arrays_digest
from nrdf_manifolds.labels.training_set import BuildSettings, build_training_set
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.checkpoint import CONFIG, PREVIOUS, WEIGHTS, config_digest, pretrained_folder, read_config

pytestmark = pytest.mark.usefixtures("one_torch_thread")

REPO = Path(__file__).resolve().parents[2]
CLIPS = REPO / "tests" / "data" / "clips"
WALK = CLIPS / "dataset-1_walk_normal_001.bvh"
HAND_BVH = CLIPS / "cube_med2_rightHand_first200.bvh"
#: A tiny network: an epoch over 300 samples takes milliseconds.
TINY = ["--encoder-hidden", "8", "--encoder-out", "4", "--decoder", "16", "--batch-size", "64", "--quiet"]


# ---------------------------------------------------------------------------- input files
def _edit_json(path: Path, edit: Callable[[dict], None]) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def _npz_arrays(path: Path) -> Dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k].copy() for k in data.files}


def _rehashed(arrays: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
    """Edited arrays with their checksum recomputed (as a tool that knows the format would), so
    that what refuses them is the check of their content, not the checksum."""
    meta = json.loads(str(arrays["meta"]))
    meta["sha256"] = arrays_digest({k: v for k, v in arrays.items() if k != "meta"}, meta)
    return {**arrays, "meta": np.array(json.dumps(meta))}


def _nan_weights(folder: Path) -> None:
    """NaN in the weights, with weights_sha256 updated: a diverged run's checkpoint."""
    from safetensors.torch import load_file, save_file

    from nrdf_manifolds.files import file_sha256

    tensors = load_file(str(folder / WEIGHTS))
    tensors["decoder.0.weight"][0, 0] = float("nan")
    save_file(tensors, str(folder / WEIGHTS))
    _edit_json(folder / CONFIG, lambda c: c.update(weights_sha256=file_sha256(folder / WEIGHTS)))


def _rehash_config(folder: Path) -> None:
    _edit_json(folder / CONFIG, lambda c: c.update(config_sha256=config_digest(c)))


def _checkpoint_copy(src: Path, dst: Path, tamper: Callable[[Path], None]) -> Path:
    shutil.copytree(src, dst)
    tamper(dst)
    return dst


def _truncate_weights(folder: Path) -> None:
    w = folder / WEIGHTS
    w.write_bytes(w.read_bytes()[: w.stat().st_size // 2])


def _break_config(folder: Path) -> None:
    c = folder / CONFIG
    c.write_text(c.read_text()[:300])


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Dict[str, Path]:
    """Real inputs, good and broken, shared by the cases (they only read them)."""
    d = tmp_path_factory.mktemp("inputs")
    f: Dict[str, Path] = {}
    lines = WALK.read_text().splitlines(keepends=True)
    f["trunc.bvh"] = d / "trunc.bvh"
    f["trunc.bvh"].write_text("".join(lines[: len(lines) // 2]))  # ends mid-motion
    first = next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 1
    values = lines[first].split()
    values[7] = "nan"
    f["nan.bvh"] = d / "nan.bvh"
    f["nan.bvh"].write_text("".join(lines[:first] + [" ".join(values) + "\n"] + lines[first + 1 :]))

    f["body.npz"] = PoseSet.from_asset("body-val").subset(slice(0, 60)).save(d / "body.npz")
    f["hand.npz"] = PoseSet.from_asset("hand-val").subset(slice(0, 60)).save(d / "hand.npz")
    # PoseSet.save refuses NaN: write the same archive by hand with one NaN quaternion.
    arrays = _npz_arrays(f["body.npz"])
    arrays["quaternions"][5, 3] = np.nan
    f["nan.npz"] = d / "nan.npz"
    np.savez_compressed(f["nan.npz"], **_rehashed(arrays))
    f["trunc.npz"] = d / "trunc.npz"
    f["trunc.npz"].write_bytes(f["body.npz"].read_bytes()[:2000])

    body = NRDF.from_pretrained("body").skeleton
    positions = PoseSet.load(f["body.npz"]).positions(0)[0].numpy()
    positions[body.index("Hand_L")] = np.nan  # a visible joint at NaN
    f["nan-observed.npz"] = d / "nan-observed.npz"
    np.savez(f["nan-observed.npz"], positions=positions, visible=np.ones(len(body), dtype=bool))

    small = BuildSettings(samples=300, chunk=300, candidates=20)
    f["train.npz"] = build_training_set(f["body.npz"], d / "train.npz", small, progress=False)
    f["hand-train.npz"] = build_training_set(f["hand.npz"], d / "hand-train.npz", small, progress=False)
    for key, target in (("noisy", "nan-train.npz"), ("clean", "nan-clean-train.npz")):
        arrays = _npz_arrays(f["train.npz"])
        arrays[key][0, 0, 0] = np.nan
        f[target] = d / target
        np.savez(f[target], **_rehashed(arrays))
    # edited data files
    arrays = _npz_arrays(f["body.npz"])
    arrays["meta"] = np.array(str(arrays["meta"]).replace('"recentered": true', '"recentered": false'))
    f["flipped.npz"] = d / "flipped.npz"
    np.savez_compressed(f["flipped.npz"], **arrays)
    arrays = _npz_arrays(f["train.npz"])
    arrays["noisy"] = arrays["noisy"] * 5
    f["scaled-train.npz"] = d / "scaled-train.npz"
    np.savez(f["scaled-train.npz"], **arrays)
    arrays = _npz_arrays(f["train.npz"])
    arrays["joint_distances"] = -arrays["joint_distances"]
    meta = json.loads(str(arrays["meta"]))
    meta.pop("sha256")  # as written before training sets had checksums: the invariants refuse it
    arrays["meta"] = np.array(json.dumps(meta))
    f["negative-train.npz"] = d / "negative-train.npz"
    np.savez(f["negative-train.npz"], **arrays)
    f["trunc-train.npz"] = d / "trunc-train.npz"
    f["trunc-train.npz"].write_bytes(f["train.npz"].read_bytes()[:3000])

    prior = pretrained_folder("body")
    f["model-truncated"] = _checkpoint_copy(prior, d / "model-truncated", _truncate_weights)
    f["model-bad-json"] = _checkpoint_copy(prior, d / "model-bad-json", _break_config)
    f["model-other-widths"] = _checkpoint_copy(
        prior, d / "model-other-widths", lambda m: _edit_json(m / CONFIG, lambda c: c["model"].update(decoder=[64, 32]))
    )
    f["model-other-widths-rehashed"] = _checkpoint_copy(f["model-other-widths"], d / "model-other-widths-rehashed", _rehash_config)
    # edits that change what the model computes without changing any shape
    f["model-output-scale"] = _checkpoint_copy(
        prior,
        d / "model-output-scale",
        lambda m: _edit_json(m / CONFIG, lambda c: c["model"].update(output_scale=c["model"]["output_scale"] * 1000)),
    )
    f["model-nan-weights"] = _checkpoint_copy(prior, d / "model-nan-weights", _nan_weights)
    f["model-dev-zero"] = _checkpoint_copy(
        prior, d / "model-dev-zero", lambda m: ((m / CONFIG).unlink(), os.symlink("/dev/zero", m / CONFIG))
    )
    f["model-other-joints"] = _checkpoint_copy(
        prior, d / "model-other-joints", lambda m: _edit_json(m / CONFIG, lambda c: c["model"]["joint_names"].pop())
    )
    f["model-edited-reference"] = _checkpoint_copy(
        prior,
        d / "model-edited-reference",
        lambda m: _edit_json(m / CONFIG, lambda c: c["model"]["reference"][0].__setitem__(0, 0.5)),
    )

    # Crafted files whose checksums agree with their content: what refuses them is the loader's
    # check of each array (real, finite, in its range) and of the skeleton description.
    def crafted(src: Path, name: str, edit_arrays=None, edit_meta=None) -> Path:
        arrays = _npz_arrays(src)
        if edit_arrays:
            edit_arrays(arrays)
        if edit_meta:
            meta = json.loads(str(arrays["meta"]))
            edit_meta(meta)
            arrays["meta"] = np.array(json.dumps(meta))
        f[name] = d / name
        np.savez(f[name], **_rehashed(arrays))
        return f[name]

    def offsets(value):
        return lambda m: m["skeleton"].update(offsets=[[value] * 3 for _ in m["skeleton"]["offsets"]])

    crafted(f["body.npz"], "complex.npz", lambda a: a.update(quaternions=a["quaternions"] * (1 + 0j) + 0.5j))
    crafted(f["body.npz"], "nan-display.npz", lambda a: a.update(display_rotation=np.full(4, np.nan, np.float32)))
    crafted(
        f["body.npz"],
        "float-clip-ids.npz",
        lambda a: a.update(clip_ids=np.where(np.arange(len(a["clip_ids"])) == 0, np.nan, a["clip_ids"])),
    )
    crafted(f["body.npz"], "nan-offsets.npz", edit_meta=offsets(float("nan")))
    crafted(f["body.npz"], "huge-offsets.npz", edit_meta=offsets(1e300))
    crafted(
        f["train.npz"],
        "float-nearest-train.npz",
        lambda a: a.update(nearest=np.where(np.arange(len(a["nearest"])) == 0, np.nan, a["nearest"])),
    )
    crafted(f["train.npz"], "complex-train.npz", lambda a: a.update(joint_distances=a["joint_distances"].astype(np.complex64)))
    crafted(
        f["train.npz"],
        "bad-skeleton-train.npz",
        edit_meta=lambda m: m["poseset"]["skeleton"].update(parents=[3] * len(m["poseset"]["skeleton"]["parents"])),
    )
    values = lines[first].split()
    values[0] = "1e250"  # the root's x position: parsed as float64, written back as float32 inf
    f["huge.bvh"] = d / "huge.bvh"
    f["huge.bvh"].write_text("".join(lines[:first] + [" ".join(values) + "\n"] + lines[first + 1 :]))
    f["amass-huge.npz"] = d / "amass-huge.npz"
    np.savez(f["amass-huge.npz"], poses=np.full((3, 156), 1e308), trans=np.zeros((3, 3)), mocap_framerate=np.array(30.0))
    f["complex-observed.npz"] = d / "complex-observed.npz"
    np.savez(f["complex-observed.npz"], positions=positions.astype(np.complex128), visible=np.ones(len(body), dtype=bool))
    f["huge-observed.npz"] = d / "huge-observed.npz"
    np.savez(f["huge-observed.npz"], positions=np.full(positions.shape, 1e200), visible=np.ones(len(body), dtype=bool))
    f["bigint-observed.json"] = d / "bigint-observed.json"
    f["bigint-observed.json"].write_text('{"positions": {"Hips": [1%s, 0, 0]}}' % ("0" * 400))
    f["long-field.tsv"] = d / "long-field.tsv"
    f["long-field.tsv"].write_text("file\tsplit\n" + "x" * 200_000 + "\ttrain\n")
    for name, edit in (
        ("feature-scale-0", lambda c: c.update(feature_scale=[[0.0] * 10 for _ in c["feature_scale"]])),
        ("output-scale-1e308", lambda c: c.update(output_scale=1e308)),
        ("output-beta-1e308", lambda c: c.update(output_beta=1e308)),
        ("zero-reference", lambda c: c.update(reference=[[0.0] * 4 for _ in c["reference"]])),
    ):
        f[f"model-{name}"] = _checkpoint_copy(
            prior, d / f"model-{name}", lambda m, e=edit: (_edit_json(m / CONFIG, lambda c: e(c["model"])), _rehash_config(m))
        )

    # A checkpoint of `nrdf train`, resumed over after tampering with it.
    run = d / "run"
    assert main(["train", str(f["train.npz"]), "--out", str(run), "--epochs", "1", *TINY]) == 0
    f["run"] = run
    f["run-truncated"] = _checkpoint_copy(run, d / "run-truncated", _truncate_weights)
    f["run-bad-json"] = _checkpoint_copy(run, d / "run-bad-json", _break_config)
    f["run-no-history"] = _checkpoint_copy(
        run, d / "run-no-history", lambda m: _edit_json(m / CONFIG, lambda c: c["metrics"].pop("history"))
    )
    f["run-short-history"] = _checkpoint_copy(
        run, d / "run-short-history", lambda m: _edit_json(m / CONFIG, lambda c: c["metrics"].update(history=[]))
    )
    f["run-other-sha"] = _checkpoint_copy(
        run, d / "run-other-sha", lambda m: _edit_json(m / CONFIG, lambda c: c.update(weights_sha256="0" * 64))
    )
    f["run-other-settings"] = _checkpoint_copy(
        run,
        d / "run-other-settings",
        lambda m: _edit_json(m / CONFIG, lambda c: c["provenance"]["training"]["settings"].update(lr=0.5)),
    )
    return f


# ---------------------------------------------------------------------------- cases
class Case(NamedTuple):
    cmd: str
    #: (files, output path) -> the arguments after the command name ("{read-only}" stands for a
    #: read-only folder)
    argv: Callable[[Dict[str, Path], Path], List[str]]
    #: where the output goes: "file" (default name), "missing" (a folder that does not exist),
    #: "read-only" (inside a read-only folder), "read-only-itself" (the read-only folder itself),
    #: or a files key: an existing checkpoint folder that must be left as it was
    out: str = "file"
    suffix: str = ".npz"
    #: a word the message must contain
    expect: str = ""


def _quiet_denoise(f, out):
    return ["--out", str(out), "--quiet", "--max-steps", "2"]


def _sample(f, out, *more):
    return ["--n", "2", "--max-steps", "2", "--quiet", "--out", str(out), *more]


def _ik(f, out, observed, *more):
    return ["--observed", str(observed), "--frame", "0", "--hypotheses", "1", "--max-steps", "2", "--quiet", "--out", str(out), *more]


def _ik_npz(f, out, observed, *more):
    return ["--observed", str(observed), "--hypotheses", "1", "--max-steps", "2", "--quiet", "--out", str(out), *more]


def _mts(f, out, poses, *more):
    return [str(poses), "--samples", "20", "--candidates", "10", "--quiet", "--out", str(out), *more]


def _train(f, out, train_set, *more):
    return [str(train_set), "--out", str(out), "--epochs", "1", *TINY, *more]


def _demo(f, out):
    return ["--out", str(out), "--poses", "2", "--generate", "1", "--hypotheses", "1", "--max-steps", "2", "--quiet"]


MODELS = [
    ("model-missing", lambda f: f["body.npz"].parent / "no-such-model", "no such checkpoint"),
    ("model-truncated", lambda f: f["model-truncated"], "does not match"),
    ("model-bad-json", lambda f: f["model-bad-json"], "corrupted"),
    ("model-other-widths", lambda f: f["model-other-widths"], "configuration or skeleton was edited"),
    ("model-other-widths-rehashed", lambda f: f["model-other-widths-rehashed"], "do not fit"),
    ("model-other-joints", lambda f: f["model-other-joints"], "configuration or skeleton was edited"),
    ("model-edited-reference", lambda f: f["model-edited-reference"], "configuration or skeleton was edited"),
    ("model-output-scale", lambda f: f["model-output-scale"], "configuration or skeleton was edited"),
    ("model-nan-weights", lambda f: f["model-nan-weights"], "NaN or infinite weights"),
    ("model-dev-zero", lambda f: f["model-dev-zero"], "not a regular file"),
    # finite but absurd, the checksums consistent: refused at load, not at run time
    ("model-feature-scale-0", lambda f: f["model-feature-scale-0"], "feature_scale must be within"),
    ("model-output-scale-1e308", lambda f: f["model-output-scale-1e308"], "output_scale must be a finite number in (0, 10000]"),
    ("model-output-beta-1e308", lambda f: f["model-output-beta-1e308"], "output_beta must be a finite number in (0, 1000000]"),
    ("model-zero-reference", lambda f: f["model-zero-reference"], "reference must hold unit quaternions"),
]

CASES: Dict[Tuple[str, str], Case] = {
    # prepare: BVH clips -> pose set
    ("prepare", "missing-input"): Case(
        "prepare",
        lambda f, o: [str(f["body.npz"].parent / "none.bvh"), "--quiet", "--out", str(o)],
        expect="none.bvh: cannot read (No such file or directory)",
    ),
    ("prepare", "malformed-bvh"): Case("prepare", lambda f, o: [str(f["trunc.bvh"]), "--quiet", "--out", str(o)], expect="line"),
    ("prepare", "nan-bvh"): Case("prepare", lambda f, o: [str(f["nan.bvh"]), "--quiet", "--out", str(o)], expect="non-finite"),
    ("prepare", "other-skeleton-clips"): Case(
        "prepare", lambda f, o: [str(WALK), str(HAND_BVH), "--quiet", "--out", str(o)], expect="skeleton differs"
    ),
    ("prepare", "other-skeleton-reference"): Case(
        "prepare", lambda f, o: [str(WALK), "--reference", str(f["hand.npz"]), "--quiet", "--out", str(o)], expect="joints differ"
    ),
    ("prepare", "nan-reference"): Case(
        "prepare", lambda f, o: [str(WALK), "--reference", str(f["nan.npz"]), "--quiet", "--out", str(o)], expect="NaN"
    ),
    ("prepare", "out-missing-folder"): Case(
        "prepare", lambda f, o: [str(WALK), "--quiet", "--out", str(o)], out="missing", expect="does not exist"
    ),
    ("prepare", "out-read-only"): Case(
        "prepare", lambda f, o: [str(WALK), "--quiet", "--out", str(o)], out="read-only", expect="read-only"
    ),
    # show: pose set -> PNG
    ("show", "missing-input"): Case(
        "show", lambda f, o: [str(f["body.npz"].parent / "none.npz"), "--out", str(o)], suffix=".png", expect="no such pose set"
    ),
    ("show", "truncated-input"): Case("show", lambda f, o: [str(f["trunc.npz"]), "--out", str(o)], suffix=".png", expect="not a readable"),
    ("show", "nan-poses"): Case("show", lambda f, o: [str(f["nan.npz"]), "--out", str(o)], suffix=".png", expect="NaN"),
    ("show", "flipped-recentered"): Case(
        "show", lambda f, o: [str(f["flipped.npz"]), "--out", str(o)], suffix=".png", expect="checksum does not match"
    ),
    ("generate", "flipped-recentered"): Case(
        "generate", lambda f, o: _sample(f, o, "--data", str(f["flipped.npz"])), expect="checksum does not match"
    ),
    ("train", "scaled-noisy"): Case("train", lambda f, o: _train(f, o, f["scaled-train.npz"]), suffix="", expect="checksum does not match"),
    ("train", "negative-distances"): Case(
        "train", lambda f, o: _train(f, o, f["negative-train.npz"]), suffix="", expect="joint_distances outside [0, pi/2]"
    ),
    ("show", "not-a-pose-set"): Case("show", lambda f, o: [str(f["train.npz"]), "--out", str(o)], suffix=".png", expect="not a pose set"),
    ("show", "out-missing-folder"): Case(
        "show", lambda f, o: [str(f["body.npz"]), "--out", str(o)], out="missing", suffix=".png", expect="does not exist"
    ),
    ("show", "out-read-only"): Case(
        "show", lambda f, o: [str(f["body.npz"]), "--out", str(o)], out="read-only", suffix=".png", expect="read-only"
    ),
    # make-training-set: pose set -> training set (and OUT.parts/ while it runs)
    ("make-training-set", "missing-input"): Case(
        "make-training-set", lambda f, o: _mts(f, o, f["body.npz"].parent / "none.npz"), expect="no such pose set"
    ),
    ("make-training-set", "missing-label-set"): Case(
        "make-training-set",
        lambda f, o: _mts(f, o, f["body.npz"], "--label-set", str(f["body.npz"].parent / "none.npz")),
        expect="no such pose set",
    ),
    ("make-training-set", "nan-poses"): Case("make-training-set", lambda f, o: _mts(f, o, f["nan.npz"]), expect="NaN"),
    ("make-training-set", "nan-label-set"): Case(
        "make-training-set", lambda f, o: _mts(f, o, f["body.npz"], "--label-set", str(f["nan.npz"])), expect="NaN"
    ),
    ("make-training-set", "other-skeleton-label-set"): Case(
        "make-training-set", lambda f, o: _mts(f, o, f["body.npz"], "--label-set", "hand-val"), expect="different joints"
    ),
    ("make-training-set", "not-a-pose-set"): Case("make-training-set", lambda f, o: _mts(f, o, f["train.npz"]), expect="not a pose set"),
    ("make-training-set", "out-missing-folder"): Case(
        "make-training-set", lambda f, o: _mts(f, o, f["body.npz"]), out="missing", expect="does not exist"
    ),
    ("make-training-set", "out-read-only"): Case(
        "make-training-set", lambda f, o: _mts(f, o, f["body.npz"]), out="read-only", expect="read-only"
    ),
    # train: training set -> checkpoint folder
    ("train", "missing-input"): Case(
        "train", lambda f, o: _train(f, o, f["body.npz"].parent / "none.npz"), suffix="", expect="no such training set"
    ),
    ("train", "truncated-input"): Case("train", lambda f, o: _train(f, o, f["trunc-train.npz"]), suffix="", expect="not a readable"),
    ("train", "nan-samples"): Case("train", lambda f, o: _train(f, o, f["nan-train.npz"]), suffix="", expect="NaN"),
    ("train", "nan-data-poses"): Case("train", lambda f, o: _train(f, o, f["nan-clean-train.npz"]), suffix="", expect="NaN"),
    ("train", "pose-set-not-training-set"): Case("train", lambda f, o: _train(f, o, f["body.npz"]), suffix="", expect="not a training set"),
    ("train", "other-skeleton-val"): Case(
        "train", lambda f, o: _train(f, o, f["train.npz"], "--val", str(f["hand-train.npz"])), suffix="", expect="other joints"
    ),
    ("train", "other-skeleton-finetune"): Case(
        "train",
        lambda f, o: _train(f, o, f["train.npz"], "--finetune", str(f["hand-train.npz"]), "--finetune-epochs", "1"),
        suffix="",
        expect="other joints",
    ),
    ("train", "missing-val"): Case(
        "train",
        lambda f, o: _train(f, o, f["train.npz"], "--val", str(f["body.npz"].parent / "none.npz")),
        suffix="",
        expect="no such training set",
    ),
    ("train", "resume-truncated-weights"): Case(
        "train", lambda f, o: _train(f, o, f["train.npz"]), out="run-truncated", expect="does not match"
    ),
    ("train", "resume-corrupted-config"): Case("train", lambda f, o: _train(f, o, f["train.npz"]), out="run-bad-json", expect="corrupted"),
    ("train", "resume-other-weights-sha"): Case(
        "train", lambda f, o: _train(f, o, f["train.npz"]), out="run-other-sha", expect="does not match"
    ),
    ("train", "resume-no-history"): Case("train", lambda f, o: _train(f, o, f["train.npz"]), out="run-no-history", expect="incomplete"),
    ("train", "resume-short-history"): Case("train", lambda f, o: _train(f, o, f["train.npz"]), out="run-short-history", expect="history"),
    ("train", "resume-other-settings"): Case(
        "train", lambda f, o: _train(f, o, f["train.npz"]), out="run-other-settings", expect="another training run"
    ),
    ("train", "out-missing-folder"): Case(
        "train", lambda f, o: _train(f, o, f["train.npz"]), out="missing", suffix="", expect="does not exist"
    ),
    ("train", "out-read-only"): Case("train", lambda f, o: _train(f, o, f["train.npz"]), out="read-only", suffix="", expect="read-only"),
    ("train", "out-is-read-only"): Case(
        "train", lambda f, o: _train(f, o, f["train.npz"]), out="read-only-itself", suffix="", expect="read-only"
    ),
    # denoise: BVH or pose set -> same kind
    ("denoise", "missing-input"): Case(
        "denoise", lambda f, o: [str(f["body.npz"].parent / "none.bvh"), *_quiet_denoise(f, o)], suffix=".bvh", expect="no such input"
    ),
    ("denoise", "malformed-bvh"): Case("denoise", lambda f, o: [str(f["trunc.bvh"]), *_quiet_denoise(f, o)], suffix=".bvh", expect="line"),
    ("denoise", "nan-bvh"): Case("denoise", lambda f, o: [str(f["nan.bvh"]), *_quiet_denoise(f, o)], suffix=".bvh", expect="non-finite"),
    ("denoise", "nan-poses"): Case("denoise", lambda f, o: [str(f["nan.npz"]), *_quiet_denoise(f, o)], expect="NaN"),
    ("denoise", "truncated-pose-set"): Case("denoise", lambda f, o: [str(f["trunc.npz"]), *_quiet_denoise(f, o)], expect="not a readable"),
    ("denoise", "other-skeleton-pose-set"): Case(
        "denoise", lambda f, o: [str(f["hand.npz"]), *_quiet_denoise(f, o)], expect="the model takes 20"
    ),
    ("denoise", "other-skeleton-bvh"): Case(
        "denoise", lambda f, o: [str(HAND_BVH), *_quiet_denoise(f, o)], suffix=".bvh", expect="lacks 20 of the prior's 20 joints: "
    ),
    ("denoise", "out-missing-folder"): Case(
        "denoise", lambda f, o: [str(f["body.npz"]), *_quiet_denoise(f, o)], out="missing", expect="does not exist"
    ),
    ("denoise", "out-read-only"): Case(
        "denoise", lambda f, o: [str(f["body.npz"]), *_quiet_denoise(f, o)], out="read-only", expect="read-only"
    ),
    ("denoise", "out-read-only-bvh"): Case(
        "denoise", lambda f, o: [str(WALK), *_quiet_denoise(f, o)], out="read-only", suffix=".bvh", expect="read-only"
    ),
    # sample: prior -> pose set (+ PNG)
    ("generate", "missing-data"): Case(
        "generate", lambda f, o: _sample(f, o, "--data", str(f["body.npz"].parent / "none.npz")), expect="no such pose set"
    ),
    ("generate", "nan-data"): Case("generate", lambda f, o: _sample(f, o, "--data", str(f["nan.npz"])), expect="NaN"),
    ("generate", "other-skeleton-data"): Case(
        "generate", lambda f, o: _sample(f, o, "--data", "hand-val"), expect="hand-val: pose set has 16 joints"
    ),
    ("generate", "out-missing-folder"): Case("generate", lambda f, o: _sample(f, o), out="missing", expect="does not exist"),
    ("generate", "out-read-only"): Case("generate", lambda f, o: _sample(f, o), out="read-only", expect="read-only"),
    ("generate", "png-missing-folder"): Case(
        "generate", lambda f, o: _sample(f, o, "--png", str(o.parent / "missing" / "x.png")), expect="--png"
    ),
    # ik: observations -> pose set of hypotheses (+ PNG)
    ("ik", "missing-input"): Case("ik", lambda f, o: _ik(f, o, f["body.npz"].parent / "none.bvh"), expect="no such observation"),
    ("ik", "malformed-bvh"): Case("ik", lambda f, o: _ik(f, o, f["trunc.bvh"]), expect="line"),
    ("ik", "nan-bvh"): Case("ik", lambda f, o: _ik(f, o, f["nan.bvh"]), expect="non-finite"),
    ("ik", "other-skeleton-bvh"): Case(
        "ik", lambda f, o: _ik(f, o, HAND_BVH), expect="lacks 21 of the model skeleton's 21 joints: Hips, Spine"
    ),
    ("ik", "nan-observations"): Case("ik", lambda f, o: _ik_npz(f, o, f["nan-observed.npz"]), expect="NaN"),
    ("ik", "pose-set-not-observations"): Case("ik", lambda f, o: _ik_npz(f, o, f["body.npz"]), expect="not an observation file"),
    ("ik", "out-missing-folder"): Case("ik", lambda f, o: _ik(f, o, WALK), out="missing", expect="does not exist"),
    ("ik", "out-read-only"): Case("ik", lambda f, o: _ik(f, o, WALK), out="read-only", expect="read-only"),
    ("ik", "png-read-only"): Case("ik", lambda f, o: _ik(f, o, WALK, "--png", "{read-only}/x.png"), expect="--png"),
    # every file a command reads is bounded: a device or an oversized field ends in one line
    ("prepare", "splits-dev-zero"): Case(
        "prepare",
        lambda f, o: [str(WALK), "--splits", "/dev/zero", "--split", "train", "--quiet", "--out", str(o)],
        expect="/dev/zero: not a regular file",
    ),
    ("prepare", "splits-long-field"): Case(
        "prepare",
        lambda f, o: [str(WALK), "--splits", str(f["long-field.tsv"]), "--split", "train", "--quiet", "--out", str(o)],
        expect="field larger than field limit",
    ),
    # every array a loader reads is real, finite and in its range; a skeleton description is one
    ("denoise", "complex-poses"): Case(
        "denoise", lambda f, o: [str(f["complex.npz"]), *_quiet_denoise(f, o)], expect="quaternions must be real"
    ),
    ("make-training-set", "complex-poses"): Case(
        "make-training-set", lambda f, o: _mts(f, o, f["complex.npz"]), expect="quaternions must be real"
    ),
    ("show", "nan-display-rotation"): Case(
        "show",
        lambda f, o: [str(f["nan-display.npz"]), "--out", str(o)],
        suffix=".png",
        expect="display_rotation should be one finite unit quaternion",
    ),
    ("show", "float-clip-ids"): Case(
        "show", lambda f, o: [str(f["float-clip-ids.npz"]), "--out", str(o)], suffix=".png", expect="clip_ids must be integers"
    ),
    ("show", "nan-offsets"): Case(
        "show", lambda f, o: [str(f["nan-offsets.npz"]), "--out", str(o)], suffix=".png", expect="offsets must be finite"
    ),
    ("denoise", "nan-offsets"): Case(
        "denoise", lambda f, o: [str(f["nan-offsets.npz"]), *_quiet_denoise(f, o)], expect="offsets must be finite"
    ),
    ("show", "huge-offsets"): Case(
        "show", lambda f, o: [str(f["huge-offsets.npz"]), "--out", str(o)], suffix=".png", expect="offsets must be at most 1e+06"
    ),
    ("train", "float-nearest"): Case(
        "train", lambda f, o: _train(f, o, f["float-nearest-train.npz"]), suffix="", expect="nearest must be integers"
    ),
    ("train", "complex-distances"): Case(
        "train", lambda f, o: _train(f, o, f["complex-train.npz"]), suffix="", expect="joint_distances must be real"
    ),
    ("train", "malformed-skeleton"): Case(
        "train", lambda f, o: _train(f, o, f["bad-skeleton-train.npz"]), suffix="", expect="poseset skeleton"
    ),
    ("prepare", "amass-huge-axis-angles"): Case(
        "prepare", lambda f, o: [str(f["amass-huge.npz"]), "--quiet", "--out", str(o)], expect="'poses' has a value of magnitude 1e+308"
    ),
    ("prepare", "bvh-huge-root"): Case("prepare", lambda f, o: [str(f["huge.bvh"]), "--quiet", "--out", str(o)], expect="out-of-range"),
    ("denoise", "bvh-huge-root"): Case(
        "denoise", lambda f, o: [str(f["huge.bvh"]), *_quiet_denoise(f, o)], suffix=".bvh", expect="out-of-range"
    ),
    ("ik", "bvh-huge-root"): Case("ik", lambda f, o: _ik(f, o, f["huge.bvh"]), expect="out-of-range"),
    ("ik", "complex-observations"): Case("ik", lambda f, o: _ik_npz(f, o, f["complex-observed.npz"]), expect="positions must be real"),
    ("ik", "huge-observations"): Case("ik", lambda f, o: _ik_npz(f, o, f["huge-observed.npz"]), expect="beyond any real one"),
    ("ik", "400-digit-observation"): Case("ik", lambda f, o: _ik_npz(f, o, f["bigint-observed.json"]), expect="should be three numbers"),
    # values only judged at run time: a step that overflows names the option to blame
    ("denoise", "lr-overflows"): Case(
        "denoise", lambda f, o: [str(f["body.npz"]), "--out", str(o), "--quiet", "--lr", "1e300"], expect="--lr"
    ),
    ("generate", "lr-overflows"): Case("generate", lambda f, o: _sample(f, o, "--lr", "1e300"), expect="--lr"),
    ("ik", "prior-weight-overflows"): Case("ik", lambda f, o: _ik(f, o, WALK, "--prior-weight", "1e300"), expect="--prior-weight"),
    ("train", "lr-overflows"): Case("train", lambda f, o: _train(f, o, f["train.npz"], "--lr", "1e300"), suffix="", expect="--lr"),
    ("train", "clean-weight-overflows"): Case(
        "train", lambda f, o: _train(f, o, f["train.npz"], "--clean-weight", "1e300"), suffix="", expect="try a lower clean_weight"
    ),
    # demo: shipped data -> folder of PNGs
    ("demo", "out-missing-folder"): Case("demo", _demo, out="missing", suffix="", expect="does not exist"),
    ("demo", "out-read-only"): Case("demo", _demo, out="read-only", suffix="", expect="read-only"),
    ("demo", "out-is-read-only"): Case("demo", _demo, out="read-only-itself", suffix="", expect="read-only"),
}
for _cmd, _argv in (
    ("denoise", lambda f, o, m: [str(f["body.npz"]), "--model", str(m), *_quiet_denoise(f, o)]),
    ("generate", lambda f, o, m: _sample(f, o, "--model", str(m), "--data", str(f["body.npz"]))),
    ("ik", lambda f, o, m: _ik(f, o, WALK, "--model", str(m))),
):
    for _name, _model, _expect in MODELS:
        CASES[(_cmd, _name)] = Case(_cmd, lambda f, o, a=_argv, m=_model: a(f, o, m(f)), expect=_expect)


def _temp_files(folder: Path) -> List[str]:
    """Hidden files: atomic_path's temporary files are ``.NAME.XXXX.tmp`` (``.NAME.XXXX.png`` for figures)."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".")) if folder.is_dir() else []


def _snapshot(folder: Path) -> Dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir()}


@pytest.fixture
def read_only(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    yield folder
    folder.chmod(0o755)


@pytest.mark.parametrize("key", list(CASES), ids=[f"{c}-{k}" for c, k in CASES])
def test_bad_input_or_output_is_one_error_line_and_writes_nothing(key, files, tmp_path, read_only, capsys):
    case = CASES[key]
    work = tmp_path / "work"
    work.mkdir()
    before: Optional[Dict[str, bytes]] = None
    if case.out == "file":
        out = work / f"out{case.suffix}"
    elif case.out == "missing":
        out = work / "missing" / f"out{case.suffix}"
    elif case.out == "read-only":
        out = read_only / f"out{case.suffix}"
    elif case.out == "read-only-itself":
        out = read_only
    else:  # an existing checkpoint folder, resumed over: must be left as it was
        out = work / "checkpoint"
        shutil.copytree(files[case.out], out)
        before = _snapshot(out)
    argv = [case.cmd, *(a.replace("{read-only}", str(read_only)) for a in case.argv(files, out))]

    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"nrdf {case.cmd}: error: "), err
    assert "Traceback" not in err and case.expect in lines[0], err

    if before is not None:
        assert _snapshot(out) == before, "a tampered checkpoint must be left as it was"
    elif case.out == "read-only-itself":
        assert list(out.iterdir()) == []
    else:
        assert not out.exists()
        assert not out.with_name(out.name + ".parts").exists()
    for folder in {out.parent, out, work, read_only}:
        assert _temp_files(folder) == []
    assert not (work / "missing").exists()
    assert list(read_only.iterdir()) == []


@pytest.mark.slow  # a real subprocess per command (seconds of imports); the in-process checks stay fast
def test_errors_are_printed_on_one_line_by_the_command_line(files, tmp_path):
    """The console entry point itself, in a fresh process: no warning or progress text around it."""
    out = tmp_path / "x.bvh"
    argv = [sys.executable, "-m", "nrdf_manifolds.cli", "denoise", str(files["nan.bvh"]), "--out", str(out)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("nrdf denoise: error: "), done.stderr
    assert not out.exists() and _temp_files(tmp_path) == []


# ---------------------------------------------------------------------------- killed training
def _state(folder: Path) -> Dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    return load_file(str(folder / WEIGHTS))  # the weights plus the optimiser and RNG state


def _assert_same_run(a: Path, b: Path) -> None:
    x, y = _state(a), _state(b)
    assert x.keys() == y.keys()
    for k in x:
        assert torch.equal(x[k], y[k]), k
    ha, hb = (read_config(p)["metrics"]["history"] for p in (a, b))
    assert [h["train_loss"] for h in ha] == [h["train_loss"] for h in hb]
    assert not (a / PREVIOUS).exists() and _temp_files(a) == []


@pytest.mark.slow
def test_a_killed_training_run_resumes_to_the_uninterrupted_weights(files, tmp_path):
    args = [str(files["train.npz"]), "--epochs", "6", *TINY]
    reference = tmp_path / "reference"
    assert main(["train", *args, "--out", str(reference)]) == 0

    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "nrdf_manifolds.cli", "train", *args, "--out", str(out)]
    proc = subprocess.Popen(cmd, env=dict(os.environ, OMP_NUM_THREADS="1"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / CONFIG).exists() and proc.poll() is None:
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(read_config(out)["metrics"]["history"])
    assert 1 <= done < 6, f"the run should have been killed after its first epoch, not after {done}"
    assert main(["train", *args, "--out", str(out)]) == 0
    _assert_same_run(out, reference)
    poses = PoseSet.load(files["body.npz"]).local_quaternions()
    assert torch.equal(NRDF.load(out)(poses), NRDF.load(reference)(poses))


def test_a_kill_between_the_weights_and_config_renames_loses_nothing(files, tmp_path, monkeypatch):
    """The state a kill leaves between the renames of ``model.safetensors`` and ``config.json``:
    epoch 2's weights beside epoch 1's config, epoch 1's weights kept as
    ``.model.safetensors.previous`` (as ``save_checkpoint`` keeps them). Loading reads the kept
    weights, and training resumes from them to the uninterrupted run's."""
    import nrdf_manifolds.model.training as T

    args = [str(files["train.npz"]), "--epochs", "3", "--gradient-weight", "0.03", "--finetune-mix", "0.25", *TINY]
    reference = tmp_path / "reference"
    assert main(["train", *args, "--out", str(reference)]) == 0

    # The same run (the settings of `args`; no second-stage set beside the training set: no second stage),
    # stopped after its first and after its second epoch.
    settings = T.TrainSettings(epochs=3, finetune_epochs=0, encoder_hidden=8, encoder_out=4, decoder=(16,), batch_size=64)
    one, two = tmp_path / "one", tmp_path / "two"
    _stop_after_one_checkpoint(monkeypatch, files["train.npz"], one, settings)
    shutil.copytree(one, two)
    _stop_after_one_checkpoint(monkeypatch, files["train.npz"], two, settings)
    assert [len(read_config(p)["metrics"]["history"]) for p in (one, two)] == [1, 2]

    crashed = tmp_path / "crashed"
    crashed.mkdir()
    shutil.copy(one / CONFIG, crashed / CONFIG)
    shutil.copy(one / WEIGHTS, crashed / PREVIOUS)
    shutil.copy(two / WEIGHTS, crashed / WEIGHTS)
    (crashed / f".{WEIGHTS}.k1ll3d.tmp").write_bytes((two / WEIGHTS).read_bytes()[:100])  # a kill mid-write
    x = PoseSet.load(files["body.npz"]).local_quaternions()
    assert torch.equal(NRDF.load(crashed)(x), NRDF.load(one)(x))
    assert main(["train", *args, "--out", str(crashed)]) == 0
    _assert_same_run(crashed, reference)


def _stop_after_one_checkpoint(monkeypatch, train_set: Path, out: Path, settings) -> None:
    """Train (or resume) ``settings``' run in ``out`` and stop it right after its next checkpoint."""
    import nrdf_manifolds.model.training as T

    class Stop(Exception):
        pass

    original = T.save_checkpoint

    def save_then_stop(*args, **kwargs):
        original(*args, **kwargs)
        raise Stop

    with monkeypatch.context() as m:
        m.setattr(T, "save_checkpoint", save_then_stop)
        with pytest.raises(Stop):
            T.train(train_set, out, settings, progress=False)
