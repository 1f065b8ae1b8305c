"""Nothing lost, nothing silently wrong: the cases a fuzz of bad inputs and a new user
found, each through the command line.

The cases where the exit status and the files on disk are the point run the real ``nrdf``
command in subprocesses (all started together: each spends seconds importing torch), with the
inputs' bytes and the folder compared before and after: an output that is an input,
the silent no-op ``--alpha nan``, a training on a folder another one holds.
The other cases run through :func:`nrdf_manifolds.cli.main` in-process, which is what the
console script calls (``sys.exit(main())``), with the same checks of the folder.
"""

from __future__ import annotations

import errno
import importlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Dict, List

import numpy as np
import pytest

from nrdf_manifolds.cli import main
from nrdf_manifolds.data import PoseSet, load_bvh
from nrdf_manifolds.labels.training_set import BuildSettings, TrainingSet, build_training_set
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.checkpoint import read_config

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CLIPS = Path(__file__).resolve().parents[1] / "data" / "clips"
WALK = CLIPS / "dataset-1_walk_normal_001.bvh"
TINY = ["--encoder-hidden", "8", "--encoder-out", "4", "--decoder", "16", "--batch-size", "64", "--quiet"]
NRDF_COMMAND = Path(sys.executable).with_name("nrdf")


def _nrdf(*args: str) -> List[str]:
    """The installed console script (``pip install -e .``), else the module it runs."""
    head = [str(NRDF_COMMAND)] if NRDF_COMMAND.is_file() else [sys.executable, "-m", "nrdf_manifolds.cli"]
    return [*head, *map(str, args)]


def _snapshot(folder: Path) -> Dict[str, bytes]:
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"<dir>") for p in sorted(folder.rglob("*"))}


def _run_together(commands: Dict[str, List[str]], timeout: float = 300) -> Dict[str, subprocess.CompletedProcess]:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    procs = {k: subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env) for k, c in commands.items()}
    done = {}
    for k, p in procs.items():
        out, err = p.communicate(timeout=timeout)
        done[k] = subprocess.CompletedProcess(p.args, p.returncode, out, err)
    return done


def _fill(argv: List[str], names: Dict[str, object]) -> List[str]:
    """``argv`` with each ``{name}`` replaced by ``str(names[name])``."""
    out = []
    for a in argv:
        for k, v in names.items():
            a = a.replace("{" + k + "}", str(v))
        out.append(a)
    return out


def _one_error_line(err: str, cmd: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"nrdf {cmd}: error: "), err
    return lines[0]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Dict[str, Path]:
    d = tmp_path_factory.mktemp("inputs")
    f = {"w1.bvh": d / "w1.bvh"}
    shutil.copy(WALK, f["w1.bvh"])
    f["s.npz"] = PoseSet.from_asset("body-val").subset(slice(0, 40)).save(d / "s.npz")
    body = NRDF.from_pretrained("body").skeleton
    f["o.npz"] = d / "o.npz"
    np.savez(f["o.npz"], positions=PoseSet.load(f["s.npz"]).positions(0)[0].numpy(), visible=np.ones(len(body), dtype=bool))
    f["train.npz"] = build_training_set(f["s.npz"], d / "train.npz", BuildSettings(samples=200, chunk=200, candidates=20), progress=False)
    lines = WALK.read_text().splitlines(keepends=True)
    motion = next(i for i, line in enumerate(lines) if line.startswith("MOTION"))
    f["frames0.bvh"] = d / "frames0.bvh"
    f["frames0.bvh"].write_text("".join(lines[: motion + 1]) + "Frames: 0\nFrame Time: 0.0333333\n")
    f["fast.bvh"] = d / "fast.bvh"  # a frame time of 1 ns: a billion frames per second
    f["fast.bvh"].write_text(WALK.read_text().replace("Frame Time:\t0.0333333", "Frame Time:\t0.000000001"))
    f["root-only.bvh"] = d / "root-only.bvh"
    f["root-only.bvh"].write_text(
        "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        "  End Site\n  {\n    OFFSET 0 10 0\n  }\n}\nMOTION\nFrames: 2\nFrame Time: 0.0333333\n0 90 0 0 0 0\n0 91 0 0 0 0\n"
    )
    # A clip whose Hand_L (a prior joint) has only its Zrotation channel: found before projecting.
    header, rest = WALK.read_text().split("Frame Time:")
    hand = header.index("JOINT Hand_L")
    column = 6 * (header[:hand].count("JOINT") + 1)  # every joint before Hand_L has 6 channels
    start = header.index("CHANNELS", hand)
    header = header[:start] + "CHANNELS 1 Zrotation" + header[header.index("\n", start) :]
    time_line, *rows = rest.splitlines()
    rows = [r.split() for r in rows if r.strip()]
    rows = [" ".join(r[:column] + [r[column + 3]] + r[column + 6 :]) for r in rows]
    f["one-channel.bvh"] = d / "one-channel.bvh"
    f["one-channel.bvh"].write_text(header + "Frame Time:" + time_line + "\n" + "\n".join(rows) + "\n")
    assert load_bvh(f["one-channel.bvh"]).channels[header[:hand].count("JOINT") + 1] == ("Zrotation",)
    return f


def _work(tmp_path: Path, inputs: Dict[str, Path], *names: str) -> Dict[str, Path]:
    """A fresh folder holding copies of the named inputs."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    out = {}
    for n in names:
        out[n] = tmp_path / n
        shutil.copy(inputs[n], out[n])
    return out


# ---------------------------------------------------------------------------- the real command
#: Cases run by the real `nrdf`, each in its own folder: (files copied in, argv, the message).
REAL = {
    # an output that is an input
    "prepare-bvh": (("w1.bvh",), ["prepare", "{w1.bvh}", "--out", "{w1.bvh}", "--quiet"], "a pose set is written, use a .npz name"),
    "denoise-bvh": (("w1.bvh",), ["denoise", "{w1.bvh}", "--out", "{w1.bvh}", "--quiet"], "is the input"),
    "denoise-npz": (("s.npz",), ["denoise", "{s.npz}", "--out", "{s.npz}", "--quiet"], "is the input"),
    "generate": (("s.npz",), ["generate", "--data", "{s.npz}", "--out", "{s.npz}", "--n", "2", "--quiet"], "is the input"),
    "ik": (("o.npz",), ["ik", "--observed", "{o.npz}", "--out", "{o.npz}", "--quiet"], "is the input"),
    # the silent no-op
    "denoise-alpha-nan": (
        ("s.npz",),
        ["denoise", "{s.npz}", "--method", "sgd-renorm", "--alpha", "nan", "--out", "{here}/d.npz"],
        "--lr (the step scale alpha) must be a finite number > 0, got nan",
    ),
    # a training on a folder another one is writing (the lock is held below)
    "train-locked": (
        ("train.npz",),
        ["train", "{train.npz}", "--out", "{here}/run", "--epochs", "1", *TINY],
        "is being written by another nrdf train",
    ),
    # the same policy for the other writing commands (their output's .NAME.lock is held below)
    "make-training-set-locked": (
        ("s.npz",),
        ["make-training-set", "{s.npz}", "--samples", "20", "--candidates", "10", "--out", "{here}/t.npz", "--quiet"],
        "is being written by another nrdf make-training-set",
    ),
    "prepare-locked": (
        ("w1.bvh",),
        ["prepare", "{w1.bvh}", "--out", "{here}/p.npz", "--quiet"],
        "is being written by another nrdf prepare",
    ),
    "denoise-locked": (("s.npz",), ["denoise", "{s.npz}", "--out", "{here}/d.npz", "--quiet"], "is being written by another nrdf denoise"),
    "demo-locked": ((), ["demo", "--out", "{here}/demo", "--quiet"], "is being written by another nrdf demo"),
}
#: What a running command holds, for the "-locked" cases (files.output_lock): a lock file beside
#: its output file, or its output folder itself.
HELD = {"make-training-set-locked": ".t.npz.lock", "prepare-locked": ".p.npz.lock", "denoise-locked": ".d.npz.lock", "demo-locked": "demo"}


@pytest.fixture(scope="module")
def real(inputs, tmp_path_factory):
    """Every REAL case, started at once (each spends seconds importing torch): their results
    and their folders before and after."""
    import fcntl

    root = tmp_path_factory.mktemp("real")
    folders, before, commands = {}, {}, {}
    for key, (names, argv, _) in REAL.items():
        folders[key] = root / key
        files = _work(folders[key], inputs, *names)
        commands[key] = _nrdf(*_fill(argv, {**files, "here": folders[key]}))
    run = folders["train-locked"] / "run"
    run.mkdir()
    (run / "epoch-1-of-the-other-run").write_text("kept")
    (folders["demo-locked"] / "demo").mkdir()
    held = [os.open(folders[key] / name, os.O_RDONLY if name == "demo" else os.O_RDWR | os.O_CREAT) for key, name in HELD.items()]
    for key in REAL:
        before[key] = _snapshot(folders[key])
    fd = os.open(run, os.O_RDONLY)  # what a running `nrdf train --out run` holds
    try:
        for lock in (fd, *held):
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        results = _run_together(commands)
    finally:
        for lock in (fd, *held):
            os.close(lock)
    return {k: (results[k], before[k], _snapshot(folders[k])) for k in REAL}


@pytest.mark.slow  # every real command started at once: about 11 s of imports on 2 cores; CI runs it
@pytest.mark.parametrize("key", list(REAL))
def test_the_real_command_refuses_with_one_line_and_changes_nothing(real, key):
    """Exit status 2, one error line, the inputs and the folder as they were."""
    done, before, after = real[key]
    assert done.returncode == 2 and done.stdout == "", done.stderr
    line = _one_error_line(done.stderr, REAL[key][1][0])
    message = REAL[key][2]
    assert message in line and (message != "is the input" or "--overwrite" in line), line
    assert after == before


def test_an_input_under_another_name_is_the_input_too_and_overwrite_replaces_it(inputs, tmp_path, capsys):
    files = _work(tmp_path, inputs, "s.npz", "w1.bvh")
    link = tmp_path / "link.npz"
    link.symlink_to(files["s.npz"])
    hard = tmp_path / "hard.npz"
    os.link(files["s.npz"], hard)
    before = _snapshot(tmp_path)
    for out in (link, hard):
        assert main(["denoise", str(files["s.npz"]), "--out", str(out), "--quiet", "--max-steps", "2"]) == 2
        assert "is the input" in capsys.readouterr().err
    assert main(["prepare", str(files["w1.bvh"]), "--reference", str(files["s.npz"]), "--out", str(link), "--quiet"]) == 2
    assert "is the input" in capsys.readouterr().err
    assert _snapshot(tmp_path) == before
    assert main(["denoise", str(files["s.npz"]), "--out", str(files["s.npz"]), "--overwrite", "--quiet", "--max-steps", "2"]) == 0
    assert len(PoseSet.load(files["s.npz"])) == 40


# ---------------------------------------------------------------------------- one training per folder
def test_a_running_training_holds_its_folder(inputs, tmp_path, capsys, monkeypatch):
    """A second `nrdf train` on the folder of one that is running (here: called from inside the
    first one's first checkpoint) is refused at once, and the first one goes on to the end."""
    import nrdf_manifolds.model.training as T

    run = tmp_path / "run"
    argv = ["train", str(inputs["train.npz"]), "--out", str(run), "--epochs", "2", *TINY]
    seen = []
    original = T.save_checkpoint

    def save_then_start_another(*args, **kwargs):
        original(*args, **kwargs)
        if not seen:
            seen.append(main(argv))
            seen.append(capsys.readouterr().err)

    monkeypatch.setattr(T, "save_checkpoint", save_then_start_another)
    assert main(argv) == 0
    assert seen[0] == 2 and "is being written by another nrdf train" in _one_error_line(seen[1], "train")
    assert len(read_config(run)["metrics"]["history"]) == 2


def test_a_failed_run_leaves_no_folder_and_releases_its_lock(inputs, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", str(inputs["s.npz"]), "--out", str(run), "--epochs", "1", *TINY]) == 2  # a pose set
    assert "not a training set" in capsys.readouterr().err and not run.exists()
    assert main(["train", str(inputs["train.npz"]), "--out", str(run), "--epochs", "1", *TINY]) == 0
    assert main(["train", str(inputs["train.npz"]), "--out", str(run), "--epochs", "1", *TINY]) == 0  # resumed: done


@pytest.mark.parametrize("kind", ["broken link", "file"])
def test_an_out_that_is_not_a_folder_is_named_and_left_as_it_was(kind, inputs, tmp_path, capsys):
    out = tmp_path / "run"
    if kind == "file":
        out.write_bytes(b"notes")
    else:
        out.symlink_to(tmp_path / "gone")
    assert main(["train", str(inputs["train.npz"]), "--out", str(out), "--epochs", "1", *TINY]) == 2
    line = _one_error_line(capsys.readouterr().err, "train")
    assert ("is a broken symbolic link" if kind == "broken link" else "exists and is not a folder") in line and str(out) in line
    assert out.read_bytes() == b"notes" if kind == "file" else (out.is_symlink() and not out.exists())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


# ---------------------------------------------------------------------------- a diverging run
def test_a_run_whose_loss_turns_nan_stops_and_keeps_its_last_checkpoint(inputs, tmp_path, capsys, monkeypatch):
    import nrdf_manifolds.model.training as T

    run = tmp_path / "run"
    original = T._lr_at
    # epoch 1 trains as usual; from epoch 2 on the step is absurd and the weights blow up
    monkeypatch.setattr(T, "_lr_at", lambda step, total, s: original(step, total, s) if step < 3 else 1e30)
    assert main(["train", str(inputs["train.npz"]), "--out", str(run), "--epochs", "3", *TINY]) == 2
    line = _one_error_line(capsys.readouterr().err, "train")
    assert "epoch 2" in line and "not finite" in line and f"{run} keeps the checkpoint of epoch 1" in line
    assert len(read_config(run)["metrics"]["history"]) == 1
    model = NRDF.load(run)  # whole and finite
    assert all(bool(p.isfinite().all()) for p in model.parameters())
    assert sorted(p.name for p in run.iterdir()) == ["config.json", "loss.png", "model.safetensors"]


# ---------------------------------------------------------------------------- bad settings
def _edit_train_set(inputs, tmp_path) -> Path:
    with np.load(inputs["train.npz"]) as data:
        arrays = {k: data[k] for k in data.files}
    for k in ("noisy", "nearest", "joint_distances", "source", "source_distance"):
        arrays[k] = arrays[k][:0]
    meta = json.loads(str(arrays["meta"]))
    meta.pop("sha256")  # a file as written before checksums: what refuses it is its emptiness
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "empty-train.npz", **arrays)
    return tmp_path / "empty-train.npz"


BAD = {
    # key: (argv with {inputs} and {out}, the message)
    "prepare --fps -30": (
        ["prepare", "{w1.bvh}", "--fps", "-30", "--out", "{out}.npz"],
        "--fps must be a finite number in (0, 10000], got -30.0",
    ),
    "prepare --fps nan": (
        ["prepare", "{w1.bvh}", "--fps", "nan", "--out", "{out}.npz"],
        "--fps must be a finite number in (0, 10000], got nan",
    ),
    "prepare --fps 1e9": (["prepare", "{w1.bvh}", "--fps", "1e9", "--out", "{out}.npz"], "got 1000000000.0"),
    "prepare --fps 0": (["prepare", "{w1.bvh}", "--fps", "0", "--out", "{out}.npz"], "got 0.0"),
    "prepare Frames: 0": (["prepare", "{frames0.bvh}", "--out", "{out}.npz", "--quiet"], "frames0.bvh: no frames (Frames: 0)"),
    "prepare a 1e9 fps clip": (
        ["prepare", "{fast.bvh}", "--out", "{out}.npz", "--quiet"],
        "fast.bvh: its frame rate must be in (0, 10000] frames per second, got 1e+09",
    ),
    "prepare ROOT only": (["prepare", "{root-only.bvh}", "--out", "{out}.npz", "--quiet"], "the skeleton has no joint below Hips"),
    "make-training-set --sigma inf": (
        ["make-training-set", "{s.npz}", "--samples", "10", "--sigma", "inf", "--out", "{out}.npz"],
        "--sigma must be a finite number",
    ),
    "make-training-set --samples 10**12": (
        ["make-training-set", "{s.npz}", "--samples", str(10**12), "--out", "{out}.npz"],
        "--samples must be an integer in [1, 100000000]",
    ),
    "train --lr nan": (["train", "{train.npz}", "--lr", "nan", "--out", "{out}"], "--lr must be a finite number in (0, 1000], got nan"),
    "train --lr inf": (["train", "{train.npz}", "--lr", "inf", "--out", "{out}"], "--lr must be a finite number in (0, 1000], got inf"),
    "train --lr 1e300": (
        ["train", "{train.npz}", "--lr", "1e300", "--out", "{out}"],
        "--lr must be a finite number in (0, 1000], got 1e+300",
    ),
    "train --clean-weight nan": (
        ["train", "{train.npz}", "--clean-weight", "nan", "--out", "{out}"],
        "--clean-weight must be a finite number >= 0, got nan",
    ),
    "train --encoder-hidden 0": (
        ["train", "{train.npz}", "--encoder-hidden", "0", "--out", "{out}"],
        "--encoder-hidden must be an integer in [1, 65536], got 0",
    ),
    "train --decoder 0": (
        ["train", "{train.npz}", "--decoder", "0", "--out", "{out}"],
        "--decoder must be an integer in [1, 65536], got 0",
    ),
    "train --finetune-mix nan": (
        ["train", "{train.npz}", "--finetune-mix", "nan", "--out", "{out}"],
        "--finetune-mix must be a finite number in [0, 1000], got nan",
    ),
    "train an empty set": (["train", "{empty-train.npz}", "--out", "{out}"], "empty: 0 samples"),
    "denoise --batch-size 0": (
        ["denoise", "{s.npz}", "--batch-size", "0", "--out", "{out}.npz"],
        "--batch-size must be an integer in [1, 1000000], got 0",
    ),
    "denoise --batch-size -1": (
        ["denoise", "{s.npz}", "--batch-size", "-1", "--out", "{out}.npz"],
        "--batch-size must be an integer in [1, 1000000], got -1",
    ),
    "denoise --max-steps -1": (
        ["denoise", "{s.npz}", "--max-steps", "-1", "--out", "{out}.npz"],
        "--max-steps must be an integer >= 0, got -1",
    ),
    "denoise --alpha 0": (
        ["denoise", "{s.npz}", "--alpha", "0", "--out", "{out}.npz"],
        "--lr (the step scale alpha) must be a finite number > 0, got 0.0",
    ),
    "denoise --alpha -1": (
        ["denoise", "{s.npz}", "--alpha", "-1", "--out", "{out}.npz"],
        "--lr (the step scale alpha) must be a finite number > 0, got -1.0",
    ),
    "denoise --alpha nan": (
        ["denoise", "{s.npz}", "--method", "sgd-renorm", "--alpha", "nan", "--out", "{out}.npz"],
        "--lr (the step scale alpha) must be a finite number > 0, got nan",
    ),
    "denoise --tol -1": (["denoise", "{s.npz}", "--tol", "-1", "--out", "{out}.npz"], "--tol must be a finite number >= 0, got -1.0"),
    "denoise one rotation channel": (["denoise", "{one-channel.bvh}", "--out", "{out}.bvh"], "joint 'Hand_L' has 1 rotation channels"),
    "denoise bvh to npz": (["denoise", "{w1.bvh}", "--out", "{out}.npz"], "a BVH clip is written, use a .bvh name"),
    "denoise npz to bvh": (["denoise", "{s.npz}", "--out", "{out}.bvh"], "a pose set is written, use a .npz name"),
    "generate --tol nan": (["generate", "--tol", "nan", "--out", "{out}.npz"], "--tol must be a finite number >= 0, got nan"),
    "generate --n 10**12": (["generate", "--n", str(10**12), "--out", "{out}.npz"], "--n must be an integer in [1, 10000000]"),
    "ik --prior-weight -1": (
        ["ik", "--observed", "{o.npz}", "--prior-weight", "-1", "--out", "{out}.npz"],
        "--prior-weight must be a finite number >= 0, got -1.0",
    ),
    "ik --prior-weight nan": (
        ["ik", "--observed", "{o.npz}", "--prior-weight", "nan", "--out", "{out}.npz"],
        "--prior-weight must be a finite number >= 0, got nan",
    ),
    "ik --max-steps 0": (
        ["ik", "--observed", "{o.npz}", "--max-steps", "0", "--out", "{out}.npz"],
        "--max-steps must be an integer in [1, 1000000], got 0",
    ),
    "ik --png x.jpg": (
        ["ik", "--observed", "{o.npz}", "--png", "{out}.jpg", "--out", "{out}.npz"],
        "a PNG image is written, use a .png name",
    ),
    "show --out s.xyz": (["show", "{s.npz}", "--out", "{out}.xyz"], "a PNG image is written, use a .png name"),
}


@pytest.mark.parametrize("key", list(BAD))
def test_a_bad_setting_is_one_error_line_and_writes_nothing(key, inputs, tmp_path, capsys, monkeypatch):
    def no_projection(*args, **kwargs):
        raise AssertionError("the bad setting should have been refused before any projection")

    for module in ("nrdf_manifolds.optim.projection", "nrdf_manifolds.tasks.denoising", "nrdf_manifolds.tasks.generation"):
        importlib.import_module(module)
        if hasattr(sys.modules[module], "project"):
            monkeypatch.setattr(sys.modules[module], "project", no_projection)
    argv, message = BAD[key]
    names = {**inputs, "empty-train.npz": _edit_train_set(inputs, tmp_path) if "empty" in key else None}
    work = tmp_path / "work"
    work.mkdir()
    before = {n: p.read_bytes() for n, p in inputs.items()}
    args = _fill(argv, {**{k: v for k, v in names.items() if v is not None}, "out": work / "out"})
    assert main(args) == 2
    line = _one_error_line(capsys.readouterr().err, args[0])
    assert message in line, line
    assert list(work.iterdir()) == [], "nothing written: no output, no .parts, no temporary file"
    assert {n: p.read_bytes() for n, p in inputs.items()} == before


# ---------------------------------------------------------------------------- a new user's first hour
def test_show_takes_a_shipped_set_by_name(tmp_path, capsys):
    out = tmp_path / "poses.png"
    assert main(["show", "body-train", "--index", "0", "5", "--out", str(out)]) == 0
    assert out.stat().st_size > 0 and "2 poses" in capsys.readouterr().out


def _help(command: str, capsys) -> str:
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("command", ["prepare", "show", "make-training-set", "train", "denoise", "generate", "ik", "demo"])
def test_help_shows_the_defaults(command, capsys):
    text = " ".join(_help(command, capsys).split())
    expected = {
        "prepare": [],
        "show": ["(default: 5)"],
        "make-training-set": ["(default: alg1)", "(default: 1000)", "(default: 8192)"],
        "train": [
            "(default: 0.001)",
            "(default: 512)",
            "(default: chosen by the data, 12 for a hand",
            "(default: 1000.0)",
            "(default: [512, 256, 128])",
        ],
        "denoise": [
            "(default: body)",
            "(default: rdfgrad)",
            "(default: polyak-secant)",
            "(default: 1)",
            "(default: 100)",
            "(default: 1e-05)",
            "(default: 1024)",
            "(default: exact)",
        ],
        "generate": ["(default: 500)", "(default: 100)", "(default: 1e-05)", "(default: data)"],
        "ik": ["(default: 8)", "(default: 3.0)", "(default: 1000)", "(default: nrdf)"],
        "demo": ["(default: 64)", "(default: nrdf-demo)", "(default: 0.785)"],
    }[command]
    for needle in expected:
        assert needle in text, (command, needle)
    assert "(default: None)" not in text and "(default: False)" not in text


def test_ik_help_names_its_required_options_and_input_formats(capsys):
    text = _help("ik", capsys)
    assert "--observed FILE --out HYPOTHESES.npz" in text and "required (unless --list-joints)" in text
    for needle in (".npz: 'positions' (J, 3)", '.json: {"positions": {"Hand_L"', ".bvh with --frame F"):
        assert needle in " ".join(text.split()), needle


def test_denoise_progress_counts_poses(inputs, tmp_path, capsys):
    out = tmp_path / "d.npz"
    small = PoseSet.load(inputs["s.npz"]).subset(slice(0, 10)).save(tmp_path / "small.npz")
    assert main(["denoise", str(small), "--method", "pymanopt-sd", "--max-steps", "1", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    # one bar over the 10 poses, counting poses (the batches of 8 are pinned in tests/tasks/test_denoising.py)
    assert re.search(r"\b(8|10)/10\b", err) and "pose" in err and "batch" not in err, err
    assert len(PoseSet.load(out)) == 10


def test_a_motion_whose_ground_marker_translates_is_observed_where_the_file_puts_it(inputs, tmp_path, capsys):
    """IK from a BVH frame takes every joint's translation channels: with Bandai's
    joint_Root walking 1.5 m away on its own, the observed joints are still the file's, and IK
    meets them."""
    motion = load_bvh(inputs["w1.bvh"])
    values = motion.values.copy()
    values[:, 2] = np.linspace(0, 150, motion.num_frames)  # joint_Root's Zposition
    from nrdf_manifolds.data import Motion, write_bvh

    moving = write_bvh(Motion(**{**motion.__dict__, "values": values}), tmp_path / "moving.bvh")
    frame = motion.num_frames - 1
    out = tmp_path / "hyps.npz"
    assert main(["ik", "--observed", str(moving), "--frame", str(frame), "--hypotheses", "2", "--out", str(out), "--quiet"]) == 0
    info = PoseSet.load(out).provenance["ik"]
    assert max(info["mpjpe_cm"]) < 3.0
    root = np.asarray(info["root_positions"])
    hips = load_bvh(moving).positions()[frame, 1].numpy()
    assert np.abs(root - hips).max() < 3.0 and hips[2] > 140
    capsys.readouterr()


# ---------------------------------------------------------------------------- a full disk
def _no_space(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # as a write or fsync on a full disk raises it: no file name


def _safetensors_no_space(*args, **kwargs):
    from safetensors import SafetensorError

    raise SafetensorError('Error while serializing: IoError(Os { code: 28, kind: StorageFull, message: "No space left on device" })')


#: Every writing command, with the output its message must name: (argv, the output's name).
WRITERS = {
    "prepare": (["prepare", "{w1.bvh}", "--out", "{out}/p.npz", "--quiet"], "p.npz"),
    "show": (["show", "{s.npz}", "--out", "{out}/s.png"], "s.png"),
    "make-training-set": (
        ["make-training-set", "{s.npz}", "--samples", "20", "--candidates", "10", "--out", "{out}/t.npz", "--quiet"],
        "t.npz",
    ),
    "make-training-set (shards)": (
        ["make-training-set", "{s.npz}", "--samples", "20", "--candidates", "10", "--out", "{out}/t.shards", "--quiet"],
        "t.shards",
    ),
    "train": (["train", "{train.npz}", "--out", "{out}/run", "--epochs", "1", *TINY], "run/model.safetensors"),
    "denoise": (["denoise", "{s.npz}", "--out", "{out}/d.npz", "--max-steps", "2", "--quiet"], "d.npz"),
    "generate": (["generate", "--n", "2", "--max-steps", "2", "--out", "{out}/g.npz", "--quiet"], "g.npz"),
    "ik": (["ik", "--observed", "{o.npz}", "--hypotheses", "1", "--max-steps", "2", "--out", "{out}/h.npz", "--quiet"], "h.npz"),
}


@pytest.mark.parametrize("command, where", [(c, "fsync") for c in WRITERS] + [("train", "safetensors")])
def test_a_full_disk_is_one_line_naming_the_output_and_leaves_nothing(command, where, inputs, tmp_path, capsys, monkeypatch):
    """No space left: exit 2, one line naming the file that could not be written (the output,
    or the build's state beside it; not a traceback, not a bare "[Errno 28]"), and no output,
    temporary file or empty folder left."""
    work = tmp_path / "work"
    work.mkdir()
    argv, name = WRITERS[command]
    if where == "fsync":
        monkeypatch.setattr(os, "fsync", _no_space)  # every output is written through files.atomic_path, which syncs it
    else:
        monkeypatch.setattr("safetensors.torch.save_file", _safetensors_no_space)
    assert main(_fill(argv, {**inputs, "out": work})) == 2
    line = _one_error_line(capsys.readouterr().err, argv[0])
    assert re.search(re.escape(str(work / name)) + r"(\.parts/[\w.-]+)?: No space left on device", line), line
    assert list(work.iterdir()) == []


@pytest.mark.parametrize("command", ["ik", "generate"])
def test_a_command_writing_several_outputs_writes_all_or_none(command, inputs, tmp_path, capsys, monkeypatch):
    """--out and --png: a PNG that cannot be written leaves no pose set under its final name."""
    import matplotlib.figure

    work = tmp_path / "work"
    work.mkdir()
    argv = _fill(WRITERS[command][0], {**inputs, "out": work}) + ["--png", str(work / "y.png")]
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", _no_space)
    assert main(argv) == 2
    assert f"{work / 'y.png'}: No space left on device" in _one_error_line(capsys.readouterr().err, command)
    assert list(work.iterdir()) == []
    monkeypatch.undo()
    assert main(argv) == 0
    assert sorted(p.name for p in work.iterdir()) == sorted([Path(argv[argv.index("--out") + 1]).name, "y.png"])


# ---------------------------------------------------------------------------- one lock policy
#: Where each command is re-entered from inside its own run (the second run on the same --out).
REENTRY = {
    "prepare": ("nrdf_manifolds.data.poseset.PoseSet.save", "p.npz"),
    "denoise": ("nrdf_manifolds.data.poseset.PoseSet.save", "d.npz"),
    "make-training-set": ("nrdf_manifolds.labels.training_set._label_chunks", "t.npz"),
}


@pytest.mark.parametrize("command", list(REENTRY))
def test_a_second_run_on_the_same_output_is_refused_and_the_first_finishes(command, inputs, tmp_path, capsys, monkeypatch):
    """The policy of `nrdf train` (test_a_running_training_holds_its_folder) for every command
    writing an output: the second run, started while the first writes, is refused with one
    line; the first one's output is whole."""
    work = tmp_path / "work"
    work.mkdir()
    argv = _fill(WRITERS[command][0], {**inputs, "out": work})
    target, name = REENTRY[command]
    module, attr = target.rsplit(".", 1)
    owner = importlib.import_module(module.rsplit(".", 1)[0]) if attr == "save" else importlib.import_module(module)
    owner = getattr(owner, "PoseSet") if attr == "save" else owner
    original = getattr(owner, attr)
    seen: List = []

    def start_another_then_go_on(*args, **kwargs):
        if not seen:
            seen.append(main(argv))
            seen.append(capsys.readouterr().err)
        return original(*args, **kwargs)

    monkeypatch.setattr(owner, attr, start_another_then_go_on)
    assert main(argv) == 0
    assert seen[0] == 2 and f"is being written by another nrdf {command}" in _one_error_line(seen[1], command)
    loaded = (PoseSet.load if command != "make-training-set" else TrainingSet.load)(work / name)
    assert len(loaded) > 0
    left = sorted(p.name for p in work.iterdir())
    # make-training-set also writes its second-stage and validation sets beside --out (t.finetune.npz, t.val.npz)
    companions = [n for n in left if command == "make-training-set" and n in ("t.finetune.npz", "t.val.npz")]
    assert left == sorted([name, *companions]), "no lock file or temporary file left"
