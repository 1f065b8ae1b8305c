r"""Sharded, memory-mapped arrays: the on-disk layout of training sets too large for memory, and
the seeded, streamed order an epoch reads them in.

A sharded store is a folder of plain ``.npy`` files and a JSON manifest::

    OUT/
      manifest.json                 format, metadata, rows per shard, SHA-256 of every file
      clean.npy, reference.npy ...  whole arrays (small: the data poses), read into memory
      shard-00000.noisy.npy         row-aligned columns, one file per column and shard,
      shard-00000.nearest.npy       memory-mapped (``np.load(mmap_mode="r", allow_pickle=False)``)
      ...

It is written into a staging folder beside ``OUT`` (``.OUT.<random>.tmp``), every file flushed, the
manifest last, and renamed to ``OUT`` in one step: a reader sees the whole store or none. Opening
one checks every file against the manifest (size, ``.npy`` header, SHA-256) and refuses an edited,
missing or truncated file naming it.

An epoch's order (:func:`epoch_batches`) is a pure function of ``(seed, epoch)``: a seeded
permutation of the shards, cut into windows of ``window`` shards, the rows of each window
permuted (a shuffle buffer of ``window`` shards), the concatenation cut into batches. Every row
comes exactly once per epoch; only one window's row indices are in memory at a time. Under DDP
every rank computes the same global batches and takes the rows ``rank::world`` of each
(:func:`rank_share`): disjoint rows that together are the batch, as the in-memory trainer splits
its batches.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections import OrderedDict
from pathlib import Path
from typing import Dict, Iterable, Iterator, List, Mapping, Optional, Sequence, Tuple, Type, Union

import numpy as np

from ..errors import InputError
from ..files import arrays_digest, file_sha256, loads_json, read_text_bounded

__all__ = ["MANIFEST", "Shards", "epoch_batches", "rank_share", "write_shards"]

MANIFEST = "manifest.json"
_FORMAT = "nrdf_manifolds.Shards"
_FORMAT_VERSION = 1


def _shard_file(shard: int, column: str) -> str:
    return f"shard-{shard:05d}.{column}.npy"


def _save_npy(path: Path, array: np.ndarray) -> str:
    """Write ``array`` as ``.npy`` (no pickle), flushed to disk; its SHA-256."""
    with open(path, "wb") as fh:
        np.save(fh, np.ascontiguousarray(array), allow_pickle=False)
        fh.flush()
        os.fsync(fh.fileno())
    return file_sha256(path)


def write_shards(
    out: Union[str, os.PathLike],
    shards: Iterable[Mapping[str, np.ndarray]],
    *,
    arrays: Mapping[str, np.ndarray],
    meta: Mapping[str, object],
    error: Type[Exception],
    overwrite: bool = False,
) -> Path:
    """Write a sharded store to the folder ``out`` atomically (module docstring).

    Args:
        shards: the shards in order, each a mapping of column name to an array whose first axis
            is the shard's rows (every shard has the same columns, dtypes and trailing shapes;
            shards are consumed one at a time, so only one is in memory).
        arrays: whole arrays stored once (e.g. ``clean (N, K, 4)``).
        meta: a JSON object stored in the manifest (the caller's format and settings).
        error: the exception type raised for inconsistent shards or an existing ``out``.
        overwrite: replace an existing ``out`` (it is replaced only once the new store is whole).
    Returns:
        ``out``.
    """
    out = Path(out)
    if out.exists() and not overwrite:
        raise error(f"{out} exists; pass overwrite=True to rebuild it")
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        files: Dict[str, str] = {}
        whole: Dict[str, Dict[str, object]] = {}
        for name, a in arrays.items():
            files[f"{name}.npy"] = _save_npy(staging / f"{name}.npy", a)
            whole[name] = {"dtype": np.asarray(a).dtype.str, "shape": list(np.shape(a))}
        rows: List[int] = []
        columns: Optional[Dict[str, Dict[str, object]]] = None
        for s, shard in enumerate(shards):
            kinds: Dict[str, Dict[str, object]] = {
                k: {"dtype": np.asarray(v).dtype.str, "shape": list(np.shape(v)[1:])} for k, v in shard.items()
            }
            lengths = {len(v) for v in shard.values()}
            if columns is None:
                columns = kinds
            if kinds != columns or len(lengths) != 1:
                raise error(f"shard {s}: columns {kinds} with rows {sorted(lengths)} do not match the first shard's {columns}")
            for k, v in shard.items():
                files[_shard_file(s, k)] = _save_npy(staging / _shard_file(s, k), v)
            rows.append(lengths.pop())
        if columns is None:
            raise error(f"{out}: no shards to write")
        manifest = {
            "format": _FORMAT,
            "version": _FORMAT_VERSION,
            "rows": rows,
            "columns": columns,
            "arrays": whole,
            "files": files,
            "meta": dict(meta),
        }
        manifest["sha256"] = arrays_digest({}, manifest)
        with open(staging / MANIFEST, "w", encoding="utf-8") as fh:
            fh.write(json.dumps(manifest, indent=1, sort_keys=True))
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(staging, 0o777 & ~_umask())
        _fsync_dir(staging)
        old = None
        if out.exists():
            old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".old"))
            os.replace(out, old / "store")
        os.replace(staging, out)
        _fsync_dir(out.parent)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except OSError as exc:
        shutil.rmtree(staging, ignore_errors=True)
        if exc.filename is None or str(staging) in str(exc.filename):  # a full disk names no file, or the hidden staging one
            raise OSError(exc.errno, exc.strerror or str(exc), str(out)) from exc
        raise
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return out


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class Shards:
    """A sharded store opened for reading (:meth:`open`); columns are memory-mapped on demand.

    Attributes:
        path: the store's folder.
        meta: the JSON object given to :func:`write_shards`.
        rows: ``(S,)`` int64 rows of each shard; ``offsets (S + 1,)`` their cumulative sums, so
            the global row ``i`` is row ``i - offsets[s]`` of the shard ``s`` with
            ``offsets[s] <= i < offsets[s + 1]``.
        columns: ``{name: (dtype, trailing shape)}`` of the row-aligned columns.
    """

    def __init__(self, path: Path, manifest: Dict, error: Type[Exception], cache: int = 16) -> None:
        self.path = path
        self.meta: Dict = manifest["meta"]
        self.rows = np.asarray(manifest["rows"], dtype=np.int64)
        self.offsets = np.concatenate(([0], np.cumsum(self.rows)))
        self.columns: Dict[str, Tuple[np.dtype, Tuple[int, ...]]] = {
            k: (np.dtype(v["dtype"]), tuple(v["shape"])) for k, v in manifest["columns"].items()
        }
        self._whole = {k: (np.dtype(v["dtype"]), tuple(v["shape"])) for k, v in manifest["arrays"].items()}
        self._error = error
        self._maps: "OrderedDict[Tuple[int, str], np.ndarray]" = OrderedDict()
        self._cache = cache

    def __len__(self) -> int:
        return int(self.offsets[-1])

    @property
    def num_shards(self) -> int:
        return len(self.rows)

    @property
    def array_names(self) -> List[str]:
        """Names of the whole arrays."""
        return list(self._whole)

    @classmethod
    def open(cls, path: Union[str, os.PathLike], *, error: Type[Exception], what: str, verify: bool = True) -> "Shards":
        """Open the store in the folder ``path``; ``error`` (naming the file and ``what`` the store
        should be) for a missing or corrupted manifest, and, with ``verify``, for any file whose
        size, header or SHA-256 is not the manifest's (reads every file once, in 1 MiB blocks)."""
        path = Path(path)
        if not path.is_dir():
            raise error(f"{path}: no such {what}" if not path.exists() else f"{path}: not a folder ({what}s are folders)")
        if not (path / MANIFEST).is_file():
            raise error(f"{path}: no {MANIFEST}; not a {what} (or one whose writing did not finish)")
        manifest = loads_json(read_text_bounded(path / MANIFEST, error), error, str(path / MANIFEST), "manifest")
        if not isinstance(manifest, dict) or manifest.get("format") != _FORMAT or manifest.get("version") != _FORMAT_VERSION:
            raise error(f"{path / MANIFEST}: not a sharded store of this version")
        try:
            if manifest.get("sha256") != arrays_digest({}, manifest):
                raise error(f"{path / MANIFEST}: the manifest was edited (its checksum does not match)")
            store = cls(path, manifest, error)
            files = dict(manifest["files"])
            if not isinstance(store.meta, dict) or (store.rows < 0).any():
                raise InputError("bad metadata or row counts")
        except (KeyError, TypeError, ValueError) as exc:
            raise error(f"{path / MANIFEST}: corrupted manifest ({type(exc).__name__}: {exc})") from None
        expected = {f"{k}.npy": (dt, shape) for k, (dt, shape) in store._whole.items()}
        for s, n in enumerate(store.rows):
            expected.update({_shard_file(s, k): (dt, (int(n),) + shape) for k, (dt, shape) in store.columns.items()})
        if set(expected) != set(files):
            raise error(f"{path / MANIFEST}: corrupted manifest (its file list does not match its shards)")
        for name, (dt, shape) in expected.items():
            store._check_file(name, dt, shape, files[name] if verify else None)
        return store

    def _check_file(self, name: str, dtype: np.dtype, shape: Tuple[int, ...], sha256: Optional[str]) -> None:
        file = self.path / name
        try:
            a = np.load(file, mmap_mode="r", allow_pickle=False)
        except FileNotFoundError:
            raise self._error(f"{file}: missing (the manifest lists it)") from None
        except Exception as exc:  # truncated, not .npy, an object array (needs pickle)
            raise self._error(f"{file}: not a readable .npy file ({exc})") from None
        if a.dtype != dtype or a.shape != shape:
            raise self._error(f"{file}: {a.dtype} {a.shape}, the manifest says {dtype} {shape} (edited?)")
        del a
        if sha256 is not None and file_sha256(file) != sha256:
            raise self._error(f"{file}: edited (its SHA-256 does not match the manifest)")

    def array(self, name: str) -> np.ndarray:
        """A whole array, read into memory."""
        return np.load(self.path / f"{name}.npy", allow_pickle=False)

    def column(self, shard: int, name: str) -> np.ndarray:
        """The column ``name`` of shard ``shard``, memory-mapped read-only. The last few shards'
        maps are kept open (``cache``); older ones are closed, so the pages a long epoch read
        do not stay mapped (and counted in the resident memory)."""
        key = (shard, name)
        if key in self._maps:
            self._maps.move_to_end(key)
            return self._maps[key]
        m = np.load(self.path / _shard_file(shard, name), mmap_mode="r", allow_pickle=False)
        self._maps[key] = m
        while len(self._maps) > self._cache * max(1, len(self.columns)):
            self._maps.popitem(last=False)
        return m

    def gather(self, ids: np.ndarray, names: Sequence[str]) -> Dict[str, np.ndarray]:
        """``{name: array (len(ids), ...)}``: the global rows ``ids`` (int64, any order) of the
        columns ``names``, copied out of the maps (each shard's rows read in ascending order)."""
        ids = np.asarray(ids, dtype=np.int64)
        if ids.size and (ids.min() < 0 or ids.max() >= len(self)):
            raise IndexError(f"rows out of range [0, {len(self)})")
        out = {k: np.empty((len(ids),) + self.columns[k][1], dtype=self.columns[k][0]) for k in names}
        shard = np.searchsorted(self.offsets, ids, side="right") - 1
        order = np.argsort(ids, kind="stable")
        sorted_shards = shard[order]
        bounds = np.flatnonzero(np.diff(sorted_shards)) + 1
        for group in np.split(order, bounds) if ids.size else []:
            s = int(shard[group[0]])
            local = ids[group] - self.offsets[s]
            for k in names:
                out[k][group] = self.column(s, k)[local]
        return out


def epoch_batches(
    rows: Union[Sequence[int], np.ndarray], *, seed: int, epoch: int, batch_size: int, window: int = 4, drop_last: bool = False
) -> Iterator[np.ndarray]:
    """The global row ids ``(batch_size,)`` int64 of each batch of epoch ``epoch`` over shards of
    ``rows[s]`` rows (module docstring): a pure function of ``(seed, epoch)`` and the shard
    sizes, every row once per epoch (the last batch shorter unless ``drop_last``)."""
    if batch_size < 1 or window < 1:
        raise InputError("batch_size and window must be positive")
    sizes = np.asarray(rows, dtype=np.int64)
    offsets = np.concatenate(([0], np.cumsum(sizes)))
    gen = np.random.default_rng([int(seed), int(epoch)])
    order = gen.permutation(len(sizes))
    carry = np.zeros(0, dtype=np.int64)
    for start in range(0, len(order), window):
        ids = np.concatenate([np.arange(offsets[s], offsets[s + 1]) for s in order[start : start + window]])
        carry = np.concatenate((carry, ids[gen.permutation(len(ids))]))
        while len(carry) >= batch_size:
            yield carry[:batch_size]
            carry = carry[batch_size:]
    if len(carry) and not drop_last:
        yield carry


def rank_share(ids: np.ndarray, rank: int, world: int) -> np.ndarray:
    """Rank ``rank``'s rows of a global batch (``ids[rank::world]``): disjoint across the
    ``world`` ranks, together the whole batch."""
    return ids[rank::world]
