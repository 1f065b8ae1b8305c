"""Atomic file writing: readers never see a half-written file, and a failed write leaves the old
file (if any) untouched."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Dict, Iterable, Iterator, Mapping, Optional, Type, Union

import numpy as np

__all__ = ["atomic_path", "file_sha256", "read_json_object", "read_npz", "read_npz_meta", "read_state"]


def read_json_object(folder: Union[str, os.PathLike], name: str, error: Type[Exception], what: str) -> Dict:
    """The JSON object in ``folder / name``, the descriptor of a saved ``what`` (a checkpoint, a
    prior). Raises ``error`` naming the problem: no such folder, no such file, unreadable or
    corrupted JSON, or JSON that is not an object."""
    folder = Path(folder)
    if not folder.is_dir():
        raise error(f"{folder}: no such {what} folder")
    path = folder / name
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{folder}: not a {what} (no {name})") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{path}: unreadable or corrupted ({exc})") from exc
    if not isinstance(data, dict):
        raise error(f"{path}: not a {what} (not a JSON object)")
    return data


def read_state(
    path: Union[str, os.PathLike],
    expected: Mapping[str, "torch.Tensor"],
    error: Type[Exception],
    *,
    skip_prefix: Optional[str] = None,
) -> Dict[str, "torch.Tensor"]:
    """The tensors of a safetensors file, checked to fit ``expected`` (a module's
    ``state_dict()``): the same names and shapes; ``skip_prefix`` names extra tensors (e.g.
    training state) left out of the check but returned. Never unpickles. Raises ``error`` with the
    file and the first problem."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError) as exc:
        raise error(f"{path}: unreadable tensors ({exc})") from exc
    state = {k: v for k, v in tensors.items() if not (skip_prefix and k.startswith(skip_prefix))}
    missing, unexpected = set(expected) - set(state), set(state) - set(expected)
    if missing or unexpected:
        raise error(f"{path}: tensors do not fit the configuration (missing {sorted(missing)}, unexpected {sorted(unexpected)})")
    for k, v in state.items():
        if v.shape != expected[k].shape:
            raise error(f"{path}: {k} has shape {tuple(v.shape)}, the configuration needs {tuple(expected[k].shape)}")
    return tensors


def file_sha256(path: Union[str, os.PathLike]) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB blocks (checkpoint and prior integrity)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: Union[str, os.PathLike], suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    The temporary file is created in the destination folder (``os.replace`` is atomic only within
    one file system), flushed to disk before the rename, and given the permissions of the file it
    replaces (or those a plain ``open`` would give); on any exception it is removed and ``path``
    is left as it was. A missing destination folder is created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = path.stat().st_mode & 0o777 if path.exists() else 0o666 & ~_umask()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp_path, mode)
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def read_npz_meta(arrays: Dict[str, np.ndarray], path: Union[str, os.PathLike], error: Type[Exception]) -> Dict:
    """The JSON object stored as the string array ``meta`` of an ``.npz`` read by
    :func:`read_npz`; ``error`` names the file when it is not valid JSON or not an object."""
    try:
        meta = json.loads(str(arrays["meta"]))
    except json.JSONDecodeError as exc:
        raise error(f"{path}: corrupted metadata ({exc})") from exc
    if not isinstance(meta, dict):
        raise error(f"{path}: corrupted metadata (not a JSON object)")
    return meta


def read_npz(
    path: Union[str, os.PathLike], error: Type[Exception], what: str, required: Iterable[str] = ()
) -> Dict[str, np.ndarray]:
    """All arrays of an ``.npz`` file, read with ``allow_pickle=False`` (object arrays refused).

    A missing file, an unreadable one (truncated, not a zip) or one without the ``required``
    arrays raises ``error`` with a one-line message naming the file and ``what`` it should be.
    """
    path = Path(path)
    article = "an" if what[:1].lower() in "aeiou" else "a"
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder, not {article} {what}") from None
    except Exception as exc:  # zipfile, zlib, format and pickle refusals all mean "unreadable"
        raise error(f"{path}: not a readable {what} (.npz): {exc}") from exc
    missing = set(required) - set(arrays)
    if missing:
        raise error(f"{path}: not {article} {what}, missing arrays {sorted(missing)}")
    return arrays
