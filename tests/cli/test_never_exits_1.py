"""Property: no ``nrdf`` command ever ends in a traceback (exit status 1) on malformed
arguments or files. Hypothesis draws a command, at least one bad thing (an option value out of
range, NaN, infinite, not a number, huge; or an input that is garbage, empty, truncated, a folder,
a device, JSON nested too deeply, or well-formed with values no real file has) and maybe more options; the command must end with status 2 and,
for errors past argument parsing, one ``nrdf <command>: error:`` line, having written nothing."""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from pathlib import Path
from typing import Dict, List

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nrdf_manifolds.cli import main
from nrdf_manifolds.data import PoseSet

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CLIPS = Path(__file__).resolve().parents[1] / "data" / "clips"
WALK = CLIPS / "dataset-1_walk_normal_001.bvh"

INT, FLOAT = "int", "float"
#: Values to draw for an option of each type: mostly numbers argparse accepts, so that the
#: command's own checks are what is exercised, and a few it does not.
VALUES = {
    INT: ["-1", "0", "-0", "1", "1000000000000", "99999999999999999999", "-5", "abc", "", "1.5"],
    FLOAT: ["nan", "inf", "-inf", "-1", "0", "-0", "1e309", "1e-320", "1000000000000", "-7.5", "abc", "", "0x10"],
}
#: Values certainly refused: every drawn case holds one of these or a bad file, so no case does
#: real work.
REFUSED = {INT: ["-99999999999999999999", "abc"], FLOAT: ["nan", "inf", "-inf", "1e309", "abc"]}
#: Numeric options of each command, with their type.
OPTIONS: Dict[str, Dict[str, str]] = {
    "prepare": {"--fps": FLOAT},
    "show": {"--index": INT, "--columns": INT},
    "make-training-set": {"--samples": INT, "--sigma": FLOAT, "--candidates": INT, "--seed": INT, "--chunk": INT},
    "train": {
        "--lr": FLOAT,
        "--epochs": INT,
        "--batch-size": INT,
        "--clean-fraction": FLOAT,
        "--clean-weight": FLOAT,
        "--encoder-hidden": INT,
        "--encoder-out": INT,
        "--decoder": INT,
        "--eikonal": FLOAT,
        "--finetune-mix": FLOAT,
        "--finetune-epochs": INT,
        "--seed": INT,
    },
    "denoise": {"--alpha": FLOAT, "--max-steps": INT, "--tol": FLOAT, "--batch-size": INT},
    "generate": {"--n": INT, "--max-steps": INT, "--tol": FLOAT, "--png-count": INT, "--seed": INT, "--sigma": FLOAT},
    "ik": {"--hypotheses": INT, "--prior-weight": FLOAT, "--stop-cm": FLOAT, "--max-steps": INT, "--seed": INT, "--frame": INT},
    "demo": {"--poses": INT, "--sigma": FLOAT, "--generate": INT, "--hypotheses": INT, "--max-steps": INT, "--seed": INT},
    "fit": {"--sigma": FLOAT, "--prior-weight": FLOAT, "--temporal": FLOAT, "--max-steps": INT},
}
BAD_FILES = ["garbage", "empty", "truncated", "folder", "missing", "device", "deep-json", "text", "crafted"]


def _bad_file(kind: str, folder: Path, suffix: str) -> Path:
    path = folder / f"input-{kind}{suffix}"
    if kind == "garbage":
        path.write_bytes(bytes(range(256)) * 8)
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        good = PoseSet.from_asset("hand-val").subset(slice(0, 5)).save(folder / "good.npz")
        path.write_bytes(good.read_bytes()[:700])
        good.unlink()
    elif kind == "folder":
        path.mkdir()
    elif kind == "device":
        os.symlink("/dev/zero", path)
    elif kind == "deep-json":
        path.write_text("[" * 50_000 + "]" * 50_000)
    elif kind == "text":
        path.write_text("HIERARCHY\nROOT x\n{\n")
    elif kind == "crafted":  # well-formed, consistent checksums, values no real file has
        _crafted(path, suffix)
    return path


def _crafted(path: Path, suffix: str) -> None:
    """A BVH clip whose root is at 1e250 cm, a pose set of complex quaternions (its checksum
    recomputed), or observations with a 400-digit coordinate."""
    if suffix == ".bvh":
        lines = WALK.read_text().splitlines(keepends=True)
        first = next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 1
        values = lines[first].split()
        values[0] = "1e250"
        path.write_text("".join(lines[:first] + [" ".join(values) + "\n"] + lines[first + 1 :]))
    elif suffix == ".json":
        path.write_text('{"positions": {"WRIST": [1%s, 0, 0]}}' % ("0" * 400))
    else:
        import json

        import numpy as np

        from nrdf_manifolds.files import arrays_digest

        good = PoseSet.from_asset("hand-val").subset(slice(0, 5)).save(path.with_name("good.npz"))
        with np.load(good, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        good.unlink()
        arrays["quaternions"] = arrays["quaternions"] + 0.5j
        meta = json.loads(str(arrays["meta"]))
        meta["sha256"] = arrays_digest({k: v for k, v in arrays.items() if k != "meta"}, meta)
        np.savez(path, **{**arrays, "meta": np.array(json.dumps(meta))})


def _argv(command: str, folder: Path, bad_file: str, options: List[tuple]) -> List[str]:
    out = folder / "out"
    main_input = {"prepare": ".bvh", "show": ".npz", "make-training-set": ".npz", "train": ".npz", "denoise": ".bvh", "ik": ".json"}
    given = _bad_file(bad_file, folder, main_input.get(command, ".npz")) if bad_file else None
    if command == "prepare":
        argv = ["prepare", str(given or WALK), "--out", f"{out}.npz", "--quiet"]
    elif command == "show":
        argv = ["show", str(given or "hand-val"), "--out", f"{out}.png"]
    elif command == "make-training-set":
        argv = ["make-training-set", str(given or "hand-val"), "--samples", "5", "--candidates", "4", "--out", f"{out}.npz", "--quiet"]
    elif command == "train":
        argv = ["train", str(given or folder / "none.npz"), "--out", str(out), "--quiet"]
    elif command == "denoise":
        argv = ["denoise", str(given or WALK), "--out", f"{out}.bvh", "--quiet"]
    elif command == "generate":
        argv = ["generate", "--model", "hand", "--out", f"{out}.npz", "--quiet"] + (["--data", str(given)] if given else [])
    elif command == "ik":
        argv = ["ik", "--model", "hand", "--observed", str(given or WALK), "--out", f"{out}.npz", "--quiet"]
    elif command == "fit":
        argv = ["fit", str(given or folder / "no-keypoints.npz"), "--model", "hand", "--out", f"{out}.npz", "--quiet"]
    else:
        argv = ["demo", "--out", str(out), "--quiet"]
    for option, value in options:
        argv.append(f"{option}={value}")  # "--alpha=-inf": a value that looks like an option
    return argv


@st.composite
def cases(draw):
    command = draw(st.sampled_from(sorted(OPTIONS)))
    names = OPTIONS[command]
    has_file = command not in ("demo",)
    bad_file = draw(st.sampled_from(BAD_FILES)) if has_file and draw(st.booleans()) else None
    chosen = draw(st.lists(st.sampled_from(sorted(names)), max_size=3, unique=True))
    options = [(o, draw(st.sampled_from(VALUES[names[o]]))) for o in chosen]
    if bad_file is None or command == "train":
        # one certainly refused value (train's default input is missing anyway: cheap either way)
        o = draw(st.sampled_from(sorted(names)))
        options.append((o, draw(st.sampled_from(REFUSED[names[o]]))))
    return command, bad_file, options


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(cases())
def test_no_command_exits_1_on_malformed_arguments_or_files(case):
    command, bad_file, options = case
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        argv = _argv(command, folder, bad_file, options)
        before = sorted(p.name for p in folder.iterdir())
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = main(argv)
                parsed = True
            except SystemExit as exc:  # argparse: a value that is not a number, an unknown choice
                code, parsed = exc.code, False
        assert code == 2, (argv, err.getvalue())
        if parsed:
            lines = err.getvalue().strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith(f"nrdf {command}: error: "), (argv, err.getvalue())
        assert sorted(p.name for p in folder.iterdir()) == before, (argv, "wrote files")


@pytest.mark.parametrize("command", ["prepare", "show", "make-training-set", "denoise", "generate", "ik"])
def test_a_crafted_file_is_refused_with_one_line(command, tmp_path, capsys):
    """The "crafted" kind, for every command that reads one, whatever Hypothesis draws: a file
    every parser accepts, refused by the loader's check of its values (exit 2, one line)."""
    argv = _argv(command, tmp_path, "crafted", [])
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"nrdf {command}: error: "), lines
    assert any(word in lines[0] for word in ("must be real", "out-of-range", "should be three numbers")), lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == before
