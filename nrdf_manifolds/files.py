"""Atomic file writing: readers never see a half-written file, and a failed write leaves the old
file (if any) untouched."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import shutil
import stat
import tempfile
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Dict, Iterable, Iterator, Mapping, Optional, Type, Union

import numpy as np

from .errors import InputError

if TYPE_CHECKING:  # read_state's annotations; torch itself is imported where it is used
    import torch

__all__ = [
    "DIGEST_KEY",
    "arrays_digest",
    "atomic_path",
    "file_sha256",
    "previous_tensors",
    "tensor_file",
    "write_tensor_folder",
    "json_safe",
    "loads_json",
    "npz_shapes",
    "npz_sizes",
    "output_lock",
    "read_json_object",
    "read_npz",
    "read_npz_meta",
    "read_npz_members",
    "read_npy_member",
    "read_state",
    "read_text_bounded",
    "staged_paths",
    "write_json",
    "write_npz_members",
    "write_safetensors",
]

#: Largest JSON file read (a checkpoint's ``config.json`` with its history is tens of KB).
JSON_LIMIT = 16 << 20
#: Arrays of an ``.npz`` may decompress to at most this many bytes ...
NPZ_FLOOR = 256 << 20
#: ... or to this many times the file's size, whichever is more (real poses barely compress;
#: a file of zeros compresses 1000-fold and would otherwise be decompressed in full).
NPZ_RATIO = 64


def read_text_bounded(
    path: Union[str, os.PathLike],
    error: Type[Exception],
    limit: int = JSON_LIMIT,
    *,
    encoding: str = "utf-8",
    errors: str = "strict",
) -> str:
    """The text of the regular file ``path`` (decoded with ``encoding`` and ``errors``), refused
    (``error`` naming the file) when it is not a regular file (a folder, ``/dev/zero``, a FIFO)
    or larger than ``limit`` bytes: the size is checked before anything is read, and no more
    than ``limit + 1`` bytes are read whatever the file claims."""
    path = Path(path)
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):
            raise error(f"{path}: not a regular file")
        if info.st_size > limit:
            raise error(f"{path}: larger than {_mib(limit)}; not a file this library reads")
        with open(path, "rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror or exc})") from exc
    if len(data) > limit:
        raise error(f"{path}: larger than {_mib(limit)}; not a file this library reads")
    try:
        return data.decode(encoding, errors)
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text ({exc})") from exc


def _mib(limit: int) -> str:
    return f"{limit >> 20} MiB" if limit >= 1 << 20 else f"{limit >> 10} KiB" if limit >= 1 << 10 else f"{limit} bytes"


def loads_json(text: str, error: Type[Exception], where: str, what: str = "JSON") -> object:
    """``json.loads(text)``, its failures (bad syntax, nesting too deep for Python's stack) raised
    as ``error``: ``"{where}: corrupted {what} (...)"``, one line."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{where}: corrupted {what} ({exc})") from exc
    except RecursionError:
        raise error(f"{where}: corrupted {what} (nested too deeply)") from None


def json_safe(value: object) -> object:
    """``value`` with every NaN or infinite float replaced by ``None`` (JSON has no NaN: Python
    writes ``NaN``, which other JSON readers reject), tuples as lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def write_json(path: Union[str, os.PathLike], payload: object, *, indent: Optional[int] = 1) -> Path:
    """Write ``payload`` as strict JSON (NaN and infinities as ``null``) atomically, indented by
    ``indent`` spaces (``None``: one line)."""
    path = Path(path)
    text = json.dumps(json_safe(payload), allow_nan=False, indent=indent)
    with atomic_path(path, suffix=path.suffix or ".tmp") as tmp:
        tmp.write_text(text + "\n")
    return path


def read_json_object(folder: Union[str, os.PathLike], name: str, error: Type[Exception], what: str) -> Dict:
    """The JSON object in ``folder / name``, the descriptor of a saved ``what`` (a checkpoint, a
    prior). Raises ``error`` naming the problem: no such folder, no such file, unreadable or
    corrupted JSON, or JSON that is not an object."""
    folder = Path(folder)
    if not folder.is_dir():
        raise error(f"{folder}: no such {what} folder")
    path = folder / name
    if not path.exists():
        raise error(f"{folder}: not a {what} (no {name})")
    data = loads_json(read_text_bounded(path, error), error, str(path))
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


def arrays_digest(arrays: Mapping[str, np.ndarray], meta: Mapping[str, object], skip: str = "sha256") -> str:
    """Hex SHA-256 over named arrays (name, dtype, shape and bytes of each, in name order) and a
    JSON metadata object (canonical: sorted keys, no spaces; its ``skip`` key left out, which
    is where the digest itself is stored). The checksum of pose sets and training sets."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        digest.update(a.data.cast("B") if a.size else b"")
    text = json.dumps({k: v for k, v in meta.items() if k != skip}, sort_keys=True, separators=(",", ":"))
    digest.update(text.encode("utf-8"))
    return digest.hexdigest()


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
    except OSError as exc:
        tmp_path.unlink(missing_ok=True)
        if exc.filename in (None, str(tmp_path), tmp):  # a write's "No space left on device" names no file, or the hidden one
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def staged_paths(*paths: Union[None, str, os.PathLike]) -> Iterator[list]:
    """Temporary paths beside each of ``paths`` (``None`` entries stay ``None``), for a command
    that writes several outputs: all or none of them. The block writes every temporary path;
    when it succeeds each replaces its path (:func:`atomic_path`, renamed one after the other
    at the end, when all are written), on any exception none is renamed and every temporary file
    is removed, so a failed second output (a full disk, a figure that cannot be drawn) leaves
    no first one under its final name. Each temporary keeps its path's suffix (writers that
    choose the format by it still do)."""
    with contextlib.ExitStack() as stack:
        yield [None if p is None else stack.enter_context(atomic_path(p, suffix=Path(p).suffix or ".tmp")) for p in paths]


def write_safetensors(path: Union[str, os.PathLike], tensors: Mapping[str, "torch.Tensor"]) -> Path:
    """Write ``tensors`` as a safetensors file atomically (:func:`atomic_path`). The safetensors
    library reports a failed write (a full disk) as a ``SafetensorError`` quoting the OS error;
    it is raised as that ``OSError`` naming ``path``, as every other failed write is."""
    import re

    from safetensors import SafetensorError
    from safetensors.torch import save_file

    path = Path(path)
    with atomic_path(path) as tmp:
        try:
            save_file(dict(tensors), str(tmp))
        except SafetensorError as exc:
            code = re.search(r"code: (\d+)", str(exc))
            errno_ = int(code.group(1)) if code else None
            raise OSError(errno_, os.strerror(errno_) if errno_ else str(exc), str(path)) from exc
    return path


# ---------------------------------------------------------------------------- tensor folders
#: The key of a tensor folder's ``config.json`` that holds the SHA-256 of its tensor file.
DIGEST_KEY = "weights_sha256"
#: Keys that held it in files written before it had one name (baseline priors'); read, never written.
_OLD_DIGEST_KEYS = ("tensors_sha256",)


def previous_tensors(folder: Union[str, os.PathLike], tensors: str) -> Path:
    """``folder/.TENSORS.previous``: the tensor file of the folder being replaced, kept until its
    new ``config.json`` is in place (:func:`write_tensor_folder`)."""
    return Path(folder) / f".{tensors}.previous"


def _digest(config: Mapping[str, object]) -> object:
    for key in (DIGEST_KEY,) + _OLD_DIGEST_KEYS:
        if key in config:
            return config[key]
    return None


def write_tensor_folder(
    folder: Union[str, os.PathLike],
    tensors: str,
    arrays: Mapping[str, "torch.Tensor"],
    config: Mapping[str, object],
    *,
    config_name: str = "config.json",
) -> Path:
    """Write a tensor folder: ``folder/tensors`` (safetensors: never executes code) and
    ``folder/config_name`` (``config`` plus :data:`DIGEST_KEY`, the SHA-256 of the tensor file,
    so that a tensor file from another folder, a truncated or an edited one is refused). The one
    format of NRDF checkpoints and baseline priors. Returns the folder (created if needed).

    Both files are written atomically, the tensors first. While a folder is replaced, the tensor
    file matching the old ``config.json`` is kept (hard-linked) as :func:`previous_tensors` until
    the new ``config.json`` is in place, so a crash between the two renames (a killed training
    run) still leaves a whole folder: :func:`tensor_file` then returns the previous tensors.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _keep_previous(folder, tensors, config_name)
    write_safetensors(folder / tensors, {k: v.detach().contiguous().cpu() for k, v in arrays.items()})
    config = {**config, DIGEST_KEY: file_sha256(folder / tensors)}
    with atomic_path(folder / config_name) as tmp:
        tmp.write_text(json.dumps(config, indent=1))
    previous_tensors(folder, tensors).unlink(missing_ok=True)
    return folder


def _keep_previous(folder: Path, tensors: str, config_name: str) -> None:
    """Keep the tensor file that matches the folder's current ``config.json`` as :func:`previous_tensors`."""
    previous = previous_tensors(folder, tensors)
    try:
        expected = _digest(loads_json(read_text_bounded(folder / config_name, InputError), InputError, config_name))  # type: ignore[arg-type]
    except (InputError, AttributeError, TypeError):
        return  # no whole folder to keep
    if expected is None:
        return
    if previous.is_file() and file_sha256(previous) == expected:
        return  # the last save was interrupted before its config.json: these are the whole ones
    previous.unlink(missing_ok=True)
    current = folder / tensors
    if current.is_file() and file_sha256(current) == expected:
        try:
            os.link(current, previous)
        except OSError:  # a file system without hard links
            shutil.copyfile(current, previous)


def tensor_file(
    folder: Union[str, os.PathLike],
    tensors: str,
    config: Mapping[str, object],
    error: Type[Exception],
    what: str,
    *,
    config_name: str = "config.json",
) -> Path:
    """The tensor file of a tensor folder whose ``config.json`` is ``config``, checked against its
    digest (:data:`DIGEST_KEY`; the old ``tensors_sha256`` is read too): ``folder/tensors``, or the
    :func:`previous_tensors` a save interrupted between its two renames left. Raises ``error``
    when it is missing or matches no digest (truncated, edited, or from another ``what``)."""
    folder = Path(folder)
    path = folder / tensors
    if not path.is_file():
        raise error(f"{folder}: tensor file {tensors} is missing")
    expected = _digest(config)
    if file_sha256(path) == expected:
        return path
    previous = previous_tensors(folder, tensors)
    if previous.is_file() and file_sha256(previous) == expected:
        return previous  # a save was interrupted between the tensors and config.json
    raise error(f"{path}: does not match {config_name} (truncated, edited or from another {what})")


@contextlib.contextmanager
def output_lock(path: Union[str, os.PathLike], error: Type[Exception], holder: str, *, folder: bool = False) -> Iterator[None]:
    """Hold an exclusive lock on the output ``path`` while a command writes it: the one lock
    policy of every writing command (``nrdf train``, ``make-training-set``, ``prepare``,
    ``denoise``...). A second run on the same output is refused at once with ``error``
    (``"{path} is being written by another {holder} ..."``) instead of racing the first one;
    the first finishes as if alone. ``flock``, so a killed run's lock goes with it.

    ``folder=True`` (an output folder written in place, a training run's): the lock is on the
    folder itself, created if missing and removed again if it was created and is left empty (a
    run that failed before writing anything leaves nothing). Otherwise (an output file, or a
    folder replaced by a rename): on a hidden ``.NAME.lock`` beside it, removed when released
    (a killed run's is reused by the next one). Without ``flock`` (Windows): no lock.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - no flock (Windows): no lock
        yield
        return
    path = Path(path)
    refused = f"{path} is being written by another {holder} (it holds the lock); wait for it or choose another output"
    if folder:
        created = not path.exists()
        path.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDONLY)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise error(refused) from None
            yield
        finally:
            os.close(fd)
            if created and path.is_dir() and not any(path.iterdir()):
                path.rmdir()
        return
    lock = path.parent / f".{path.name}.lock"
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise error(refused) from None
        try:  # the file locked must still be the one under the name (a finishing run unlinks it)
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)  # unlinked before the lock is released: a waiting run retries on a fresh file
        os.close(fd)


def read_npz_meta(arrays: Dict[str, np.ndarray], path: Union[str, os.PathLike], error: Type[Exception]) -> Dict:
    """The JSON object stored as the string array ``meta`` of an ``.npz`` read by
    :func:`read_npz`; ``error`` names the file when it is not valid JSON or not an object."""
    meta = arrays["meta"]
    if meta.dtype.kind != "U" or meta.shape != ():
        raise error(f"{path}: corrupted metadata (not a JSON string)")
    obj = loads_json(str(meta), error, str(path), "metadata")
    if not isinstance(obj, dict):
        raise error(f"{path}: corrupted metadata (not a JSON object)")
    return obj


def read_npz(path: Union[str, os.PathLike], error: Type[Exception], what: str, required: Iterable[str] = ()) -> Dict[str, np.ndarray]:
    """All arrays of an ``.npz`` file, read with ``allow_pickle=False`` (object arrays refused).

    A missing file, an unreadable one (truncated, not a zip), one whose arrays would decompress
    to more than a sane size (:func:`npz_sizes`, checked from the headers before anything is
    decompressed) or one without the ``required`` arrays raises ``error`` with a one-line message
    naming the file and ``what`` it should be.
    """
    path = Path(path)
    article = "an" if what[:1].lower() in "aeiou" else "a"
    try:
        if path.is_file():
            _check_npz_sizes(path, error, what)
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except error:
        raise
    except IsADirectoryError:
        raise error(f"{path}: is a folder, not {article} {what}") from None
    except Exception as exc:  # zipfile, zlib, format and pickle refusals all mean "unreadable"
        raise error(f"{path}: not a readable {what} (.npz): {exc}") from exc
    missing = set(required) - set(arrays)
    if missing:
        raise error(f"{path}: not {article} {what}, missing arrays {sorted(missing)}")
    return arrays


def _npz_headers(path: Union[str, os.PathLike]) -> Dict[str, "tuple[tuple[int, ...], np.dtype, int]"]:
    """``{array name: (shape, dtype, bytes after its header in the archive)}`` of an ``.npz``,
    from each member's ``.npy`` header alone; ``InputError`` for a member whose header this library
    does not write (an unsupported version)."""
    headers: Dict[str, "tuple[tuple[int, ...], np.dtype, int]"] = {}
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            with zf.open(info) as fh:
                version = np.lib.format.read_magic(fh)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
                elif version == (2, 0):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
                else:
                    raise InputError(f"array {name!r} has an unsupported .npy version {version}")
                headers[name] = (tuple(shape), dtype, info.file_size - fh.tell())
    return headers


def npz_shapes(path: Union[str, os.PathLike]) -> Dict[str, "tuple[int, ...]"]:
    """The shape of each array of an ``.npz`` file, from its ``.npy`` headers alone (nothing is
    decompressed beyond them)."""
    return {name: shape for name, (shape, _, _) in _npz_headers(path).items()}


def npz_sizes(path: Union[str, os.PathLike]) -> Dict[str, int]:
    """Bytes each array of an ``.npz`` holds, from its ``.npy`` headers alone (each member's first
    bytes are decompressed, nothing more). Raises ``ValueError`` for a member that is not an
    array this library writes (no ``.npy`` header, object dtype, or a header that does not match
    the member's size) and the zip module's errors for a file that is not a zip."""
    sizes: Dict[str, int] = {}
    for name, (shape, dtype, stored) in _npz_headers(path).items():
        if dtype.hasobject:
            raise InputError(f"array {name!r} holds Python objects (pickles are never loaded)")
        nbytes = math.prod(shape) * dtype.itemsize
        if nbytes != stored:
            raise InputError(f"array {name!r}: its header says {nbytes} bytes, the archive holds {stored}")
        sizes[name] = nbytes
    return sizes


def _check_npz_sizes(path: Path, error: Type[Exception], what: str) -> None:
    total = sum(npz_sizes(path).values())
    limit = max(NPZ_FLOOR, NPZ_RATIO * path.stat().st_size)
    if total > limit:
        raise error(
            f"{path}: its arrays would decompress to {total / 2**20:.0f} MiB from a {path.stat().st_size / 2**20:.1f} MiB file "
            f"(more than {limit / 2**20:.0f} MiB); not {'an' if what[:1].lower() in 'aeiou' else 'a'} {what} this library wrote"
        )


def read_npz_members(path: Union[str, os.PathLike], error: Type[Exception], what: str) -> Dict[str, "tuple[bytes, int]"]:
    """The raw members of an ``.npz`` file, ``{member name: (its bytes, zip compression)}`` in
    archive order (member names are array names plus ``.npy``, as ``np.savez`` writes them), without decoding any (:func:`read_npy_member` decodes one, never unpickling).

    For files of other programs (AMASS clips, body models) that may hold arrays this library does
    not need, pickled ones included: those are kept as bytes, so a copy can carry them over
    bit for bit. The decompressed total is bounded like :func:`read_npz` (``NPZ_FLOOR`` or
    ``NPZ_RATIO`` times the file size), counted while reading, so a lying zip header cannot
    get past it. A missing file, a folder, a non-regular file or one that is not a zip raises
    ``error`` naming the file and ``what`` it should be.
    """
    path = Path(path)
    article = "an" if what[:1].lower() in "aeiou" else "a"
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror or exc})") from exc
    if stat.S_ISDIR(info.st_mode):
        raise error(f"{path}: is a folder, not {article} {what}")
    if not stat.S_ISREG(info.st_mode):
        raise error(f"{path}: not a regular file")
    left = max(NPZ_FLOOR, NPZ_RATIO * info.st_size)
    members: Dict[str, tuple] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for item in zf.infolist():
                with zf.open(item) as fh:
                    data = fh.read(left + 1)
                left -= len(data)
                if left < 0:
                    raise error(
                        f"{path}: its arrays decompress to more than {max(NPZ_FLOOR, NPZ_RATIO * info.st_size) >> 20} MiB "
                        f"from a {info.st_size / 2**20:.1f} MiB file; not {article} {what}"
                    )
                members[item.filename] = (data, item.compress_type)
    except error:
        raise
    except Exception as exc:  # zipfile, zlib: a pickle or a truncated file named .npz lands here
        raise error(f"{path}: not a readable {what} (.npz): {exc}") from exc
    return members


def read_npy_member(
    members: Mapping[str, "tuple[bytes, int]"], name: str, path: Union[str, os.PathLike], error: Type[Exception], what: str
) -> np.ndarray:
    """Decode the array ``name`` of :func:`read_npz_members`'s result with ``allow_pickle=False``;
    ``error`` names the file and the array when it is missing, holds Python objects (a pickle,
    never loaded) or is not a readable ``.npy``."""
    if f"{name}.npy" not in members:
        article = "an" if what[:1].lower() in "aeiou" else "a"
        has = sorted(m[:-4] if m.endswith(".npy") else m for m in members)
        raise error(f"{path}: not {article} {what}, it has no array {name!r} (it has {has})")
    try:
        return np.lib.format.read_array(io.BytesIO(members[f"{name}.npy"][0]), allow_pickle=False)
    except ValueError as exc:
        if "pickle" in str(exc).lower() or "object" in str(exc).lower():
            raise error(f"{path}: array {name!r} holds Python objects (a pickle); pickles are never loaded") from None
        raise error(f"{path}: array {name!r} is not a readable .npy array ({exc})") from exc
    except Exception as exc:
        raise error(f"{path}: array {name!r} is not a readable .npy array ({exc})") from exc


def write_npz_members(path: Union[str, os.PathLike], members: Mapping[str, "tuple[bytes, int]"]) -> Path:
    """Write raw ``.npy`` members (as :func:`read_npz_members` returns them, each with its zip
    compression) as an ``.npz`` atomically (:func:`atomic_path`); ``np.load`` reads it back."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", allowZip64=True) as zf:
            for name, (data, compression) in members.items():
                zf.writestr(zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0)), data, compress_type=compression)
    return path
