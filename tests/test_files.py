"""Reading files this library did not write, within bounds: an ``.npz``
whose arrays would decompress to far more than the file (a "zip bomb" of zeros) is refused from its
headers before anything is decompressed; JSON nested deeper than Python's stack, a JSON "file"
that is a device, and strict JSON out (NaN as null)."""

from __future__ import annotations

import errno
import json
import math
import os
import zipfile
from pathlib import Path

import numpy as np
import pytest

import nrdf_manifolds.files as io_module
from nrdf_manifolds.cli import main
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.errors import PoseSetError
from nrdf_manifolds.files import (
    NPZ_FLOOR,
    atomic_path,
    json_safe,
    npz_sizes,
    output_lock,
    read_npz,
    read_text_bounded,
    staged_paths,
    write_json,
    write_safetensors,
)


def _npy_header(shape, dtype=np.float32) -> bytes:
    import io

    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buffer, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False, "shape": shape}
    )
    return buffer.getvalue()


def _bomb(path: Path, nbytes: int) -> Path:
    """A pose-set-looking ``.npz`` whose ``quaternions`` are ``nbytes`` of zeros, deflated to a few
    hundred KB (streamed: the test never holds the zeros in memory)."""
    count = nbytes // (20 * 4 * 4)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        with zf.open("quaternions.npy", "w", force_zip64=True) as fh:
            fh.write(_npy_header((count, 20, 4)))
            block = bytes(1 << 22)
            left = count * 20 * 4 * 4
            while left:
                fh.write(block[: min(left, len(block))])
                left -= min(left, len(block))
        zf.writestr("meta.npy", _npy_header((), "<U2") + "{}".encode("utf-32-le"))
    return path


def test_a_zip_bomb_is_refused_from_its_headers(tmp_path, monkeypatch):
    assert NPZ_FLOOR == 256 << 20
    monkeypatch.setattr(io_module, "NPZ_FLOOR", 1 << 20)  # a 16 MiB bomb stands for a 4.8 GB one
    bomb = _bomb(tmp_path / "bomb.npz", 16 << 20)
    assert bomb.stat().st_size < (16 << 20) / 64
    assert npz_sizes(bomb)["quaternions"] == (16 << 20) // 320 * 320
    with pytest.raises(PoseSetError, match=r"would decompress to 16 MiB from a 0\.\d MiB file \(more than \d MiB\)"):
        PoseSet.load(bomb)
    out = tmp_path / "x.png"
    assert main(["show", str(bomb), "--out", str(out)]) == 2 and not out.exists()


def test_a_header_that_does_not_match_its_member_is_refused(tmp_path):
    forged = tmp_path / "forged.npz"
    with zipfile.ZipFile(forged, "w") as zf:  # says 10**9 poses, holds 80 bytes
        zf.writestr("quaternions.npy", _npy_header((10**9, 20, 4)) + bytes(80))
    with pytest.raises(PoseSetError, match="its header says 320000000000 bytes, the archive holds 80"):
        read_npz(forged, PoseSetError, "pose set file")
    objects = tmp_path / "objects.npz"
    with zipfile.ZipFile(objects, "w") as zf:
        zf.writestr("quaternions.npy", _npy_header((1,), object) + bytes(8))
    with pytest.raises(PoseSetError, match="holds Python objects"):
        read_npz(objects, PoseSetError, "pose set file")


def test_bounded_text_reads(tmp_path):
    link = tmp_path / "config.json"
    os.symlink("/dev/zero", link)
    with pytest.raises(PoseSetError, match="not a regular file"):
        read_text_bounded(link, PoseSetError)
    big = tmp_path / "big.json"
    big.write_bytes(b" " * 2048)
    with pytest.raises(PoseSetError, match="larger than"):
        read_text_bounded(big, PoseSetError, limit=1024)
    assert read_text_bounded(big, PoseSetError, limit=4096) == " " * 2048


def test_deep_json_in_pose_set_metadata_or_ik_observations_is_one_line(tmp_path, capsys):
    good = PoseSet.from_asset("hand-val").subset(slice(0, 3)).save(tmp_path / "good.npz")
    with np.load(good) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["meta"] = np.array("[" * 100_000 + "]" * 100_000)
    np.savez(tmp_path / "deep.npz", **arrays)
    with pytest.raises(PoseSetError, match="corrupted metadata .nested too deeply."):
        PoseSet.load(tmp_path / "deep.npz")
    observed = tmp_path / "deep.json"
    observed.write_text('{"positions": ' + "[" * 100_000 + "]" * 100_000 + "}")
    out = tmp_path / "hyps.npz"
    assert main(["ik", "--model", "hand", "--observed", str(observed), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nested too deeply" in err and not out.exists()


def test_strict_json_out(tmp_path):
    payload = {"a": math.nan, "b": [1.0, math.inf, (2.0, -math.inf)], "c": {"d": 0.5}}
    assert json_safe(payload) == {"a": None, "b": [1.0, None, [2.0, None]], "c": {"d": 0.5}}
    path = write_json(tmp_path / "r.json", payload)
    assert "NaN" not in path.read_text() and "Infinity" not in path.read_text()
    assert json.loads(path.read_text(), parse_constant=pytest.fail)["a"] is None


def test_a_file_too_large_is_refused_from_its_size_before_reading(tmp_path, monkeypatch):
    """The size is checked before a byte is read (a sparse 20 MiB file costs nothing here)."""
    big = tmp_path / "splits.tsv"
    with open(big, "wb") as fh:
        fh.truncate(20 << 20)
    monkeypatch.setattr("builtins.open", lambda *a, **k: pytest.fail("read a file larger than the limit"))
    with pytest.raises(PoseSetError, match=r"splits.tsv: larger than 16 MiB"):
        read_text_bounded(big, PoseSetError)


def test_a_write_that_runs_out_of_space_names_the_final_path(tmp_path, monkeypatch):
    """A write's ENOSPC names no file (or the hidden temporary one): atomic_path names the output."""
    out = tmp_path / "out.npz"

    def no_space(*args):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", no_space)
    with pytest.raises(OSError) as info:
        with atomic_path(out) as tmp:
            tmp.write_bytes(b"x")
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(out)
    assert list(tmp_path.iterdir()) == []


def test_a_full_disk_in_safetensors_is_an_os_error_naming_the_file(tmp_path, monkeypatch):
    import torch
    from safetensors import SafetensorError

    def no_space(*args, **kwargs):
        raise SafetensorError('Error while serializing: IoError(Os { code: 28, kind: StorageFull, message: "No space left on device" })')

    monkeypatch.setattr("safetensors.torch.save_file", no_space)
    with pytest.raises(OSError) as info:
        write_safetensors(tmp_path / "model.safetensors", {"w": torch.zeros(2)})
    assert (info.value.errno, info.value.filename) == (errno.ENOSPC, str(tmp_path / "model.safetensors"))
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    write_safetensors(tmp_path / "model.safetensors", {"w": torch.zeros(2)})
    assert [p.name for p in tmp_path.iterdir()] == ["model.safetensors"]


def test_staged_paths_write_all_or_none(tmp_path):
    a, b = tmp_path / "a.npz", tmp_path / "b.png"
    a.write_text("old a")
    with pytest.raises(RuntimeError):
        with staged_paths(a, None, b) as (ta, none, tb):
            assert none is None and ta.suffix == ".npz" and tb.suffix == ".png"
            ta.write_text("new a")
            raise RuntimeError("the figure failed")
    assert a.read_text() == "old a" and not b.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["a.npz"]
    with staged_paths(a, b) as (ta, tb):
        ta.write_text("new a")
        tb.write_text("b")
        assert a.read_text() == "old a" and not b.exists()  # nothing under a final name before the end
    assert (a.read_text(), b.read_text()) == ("new a", "b")


@pytest.mark.parametrize("folder", [False, True])
def test_output_lock_refuses_a_second_holder_and_leaves_nothing(tmp_path, folder):
    out = tmp_path / ("run" if folder else "out.npz")
    with output_lock(out, PoseSetError, "nrdf x", folder=folder):
        with pytest.raises(PoseSetError, match=r"out.npz is being written by another nrdf x|run is being written by another nrdf x"):
            with output_lock(out, PoseSetError, "nrdf x", folder=folder):
                pass
        if folder:
            (out / "done").write_text("1")
    with output_lock(out, PoseSetError, "nrdf x", folder=folder):  # released: taken again
        pass
    assert sorted(p.name for p in tmp_path.iterdir()) == (["run"] if folder else [])
    if folder:
        assert [p.name for p in out.iterdir()] == ["done"]


# ---------------------------------------------------------------------------- tensor folders
def test_one_tensor_folder_format_digest_and_crash_recovery(tmp_path):
    """Write, verify, and survive a kill between the tensor and config.json renames."""
    import torch

    from nrdf_manifolds.errors import FileFormatError
    from nrdf_manifolds.files import DIGEST_KEY, file_sha256, previous_tensors, tensor_file, write_tensor_folder

    folder = tmp_path / "f"
    write_tensor_folder(folder, "t.safetensors", {"a": torch.arange(3.0)}, {"format": "x"})
    config = json.loads((folder / "config.json").read_text())
    assert config == {"format": "x", DIGEST_KEY: file_sha256(folder / "t.safetensors")} and DIGEST_KEY == "weights_sha256"
    assert tensor_file(folder, "t.safetensors", config, FileFormatError, "thing") == folder / "t.safetensors"
    # the old key name of the baseline priors is read too
    old = {"format": "x", "tensors_sha256": config[DIGEST_KEY]}
    assert tensor_file(folder, "t.safetensors", old, FileFormatError, "thing") == folder / "t.safetensors"
    # a second save killed after its tensors: the first one's tensors were kept and are found
    original = io_module.atomic_path
    calls = []

    def killed_at_the_config(path, *args, **kwargs):
        calls.append(Path(path).name)
        if Path(path).name == "config.json":
            raise KeyboardInterrupt
        return original(path, *args, **kwargs)

    io_module.atomic_path = killed_at_the_config
    try:
        with pytest.raises(KeyboardInterrupt):
            write_tensor_folder(folder, "t.safetensors", {"a": torch.ones(3)}, {"format": "x"})
    finally:
        io_module.atomic_path = original
    assert calls == ["t.safetensors", "config.json"]
    assert tensor_file(folder, "t.safetensors", config, FileFormatError, "thing") == previous_tensors(folder, "t.safetensors")
    # the next whole save removes the kept file; a mismatch names the file and the folder's kind
    write_tensor_folder(folder, "t.safetensors", {"a": torch.ones(3)}, {"format": "x"})
    assert not previous_tensors(folder, "t.safetensors").exists()
    with pytest.raises(FileFormatError, match=r"t.safetensors: does not match config.json \(truncated, edited or from another thing\)"):
        tensor_file(folder, "t.safetensors", config, FileFormatError, "thing")
