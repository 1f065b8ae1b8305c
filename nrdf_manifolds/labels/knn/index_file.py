"""The file of a :class:`~nrdf_manifolds.labels.knn.PoseIndex`: one ``.npz`` of plain arrays
(``allow_pickle=False`` readable), written atomically, with a SHA-256 checksum over every array.

It holds the poses, the norm (under its first name, ``metric``), the key features, the
:class:`~nrdf_manifolds.labels.knn.IndexSettings`, the per-pose bound terms of the pruned re-rank
and the FAISS index as the bytes of ``faiss.write_index`` (via ``faiss.serialize_index``).
Format version 2 added the index settings (nlist, train_size, seed, the factory template),
version 3 the bound terms; version 1 and 2 files still load (the bound terms are then measured
again from the poses and, for 1, ``nlist``, ``train_size`` and ``seed`` take their defaults).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Union

import faiss
import numpy as np

from ...errors import IndexFileError
from ...files import atomic_path, read_npz
from .keys import key_dimension
from .settings import IndexSettings

__all__ = ["FORMAT", "FORMAT_VERSION", "MEASURE", "READABLE_VERSIONS", "IndexContents", "checksum", "read_index_file", "write_index_file"]

FORMAT = "nrdf_manifolds.PoseIndex"
FORMAT_VERSION = 3
READABLE_VERSIONS = (1, 2, 3)
#: What :attr:`IndexContents.terms` holds for a file older than version 3: measure the bound terms again.
MEASURE = object()
_REQUIRED = ("format", "version", "metric", "features", "factory", "nprobe", "ef_search", "poses", "faiss", "checksum")
_V2 = ("factory_template", "nlist", "train_size", "seed")


@dataclass(frozen=True, eq=False)
class IndexContents:
    """What an index file holds. ``terms``: ``(N, 2)`` float32 bound terms, ``None`` when the
    index's key distances give no bound, or :data:`MEASURE` (a file before version 3)."""

    poses: np.ndarray
    norm: str
    features: str
    settings: IndexSettings
    index: "faiss.Index"
    terms: Union[np.ndarray, None, object]


def _opt(value: Optional[int]) -> np.ndarray:
    return np.array(-1 if value is None else value, dtype=np.int64)


def checksum(arrays: Dict[str, np.ndarray]) -> str:
    digest = hashlib.sha256()
    for key in sorted(arrays):
        if key != "checksum":
            value = np.ascontiguousarray(arrays[key])
            digest.update(f"{key}:{value.dtype.str}:{value.shape};".encode())
            digest.update(value.tobytes())
    return digest.hexdigest()


def write_index_file(path: Union[str, os.PathLike], contents: IndexContents) -> Path:
    """Write ``contents`` to ``path`` (format version 3) atomically; returns the path."""
    path = Path(path)
    st, n = contents.settings, len(contents.poses)
    # Any: np.savez's **arrays also matches its allow_pickle: bool, which mypy refuses for arrays
    arrays: Dict[str, Any] = {
        "format": np.array(FORMAT),
        "version": np.array(FORMAT_VERSION, dtype=np.int64),
        "metric": np.array(contents.norm),
        "features": np.array(contents.features),
        "factory": np.array(st.factory_string(n)),
        "nprobe": _opt(st.nprobe),
        "ef_search": _opt(st.ef_search),
        "factory_template": np.array(st.factory),
        "nlist": _opt(st.nlist),
        "train_size": _opt(st.train_size),
        "seed": np.array(st.seed, dtype=np.int64),
        # Empty: the index's key distances give no bound (package docstring).
        "bound_terms": np.zeros((0, 2), np.float32) if contents.terms is None else np.asarray(contents.terms),
        "poses": contents.poses,
        "faiss": faiss.serialize_index(contents.index),
    }
    arrays["checksum"] = np.array(checksum(arrays))
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
    return path


def read_index_file(path: Union[str, os.PathLike]) -> IndexContents:
    """The contents of an index file written by :func:`write_index_file` (versions 1-3).

    Raises:
        FileNotFoundError: no such file.
        IndexFileError: not an npz archive, missing entries, wrong format or version, a checksum
            mismatch (corruption), or poses inconsistent with the FAISS index.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no PoseIndex file at {path}")

    def fail(why: str) -> IndexFileError:
        return IndexFileError(f"{path}: {why}")

    arrays = read_npz(path, IndexFileError, "PoseIndex file", _REQUIRED)
    version = _check_header(arrays, fail)
    poses = arrays["poses"]
    if poses.dtype not in (np.float32, np.float64) or poses.ndim != 3 or poses.shape[-1] != 4:
        raise fail(f"poses should be a float (N, K, 4) array, got {poses.dtype} {poses.shape}")
    features = str(arrays["features"])
    index = _read_faiss(arrays, features, fail)
    terms = _read_terms(arrays, version, len(poses), fail)
    try:
        settings = _read_settings(arrays, version, len(poses))
    except ValueError as exc:
        raise fail(f"invalid contents ({exc})") from exc
    return IndexContents(poses=poses.copy(), norm=str(arrays["metric"]), features=features, settings=settings, index=index, terms=terms)


def _check_header(arrays: Dict[str, np.ndarray], fail: Callable[[str], IndexFileError]) -> int:
    """The file's format version, after checking its format, its version's arrays and the checksum."""
    if str(arrays["format"]) != FORMAT:
        raise fail(f"format {str(arrays['format'])!r} is not {FORMAT!r}")
    version = int(arrays["version"])
    if version not in READABLE_VERSIONS:
        raise fail(f"format version {version} is not supported (expected one of {READABLE_VERSIONS})")
    if version >= 2 and not set(_V2) <= set(arrays):
        raise fail(f"a version {version} file, missing arrays {sorted(set(_V2) - set(arrays))}")
    if version >= 3 and "bound_terms" not in arrays:
        raise fail("a version 3 file, missing array 'bound_terms'")
    if str(arrays["checksum"]) != checksum(arrays):
        raise fail("checksum mismatch: the file is corrupted or was modified")
    return version


def _read_faiss(arrays: Dict[str, np.ndarray], features: str, fail: Callable[[str], IndexFileError]) -> "faiss.Index":
    """The FAISS index, checked to hold one key of the file's dimension per pose."""
    poses = arrays["poses"]
    try:
        index = faiss.deserialize_index(arrays["faiss"])
    except RuntimeError as exc:
        raise fail(f"the FAISS index cannot be read ({str(exc).splitlines()[0]})") from None
    dim = key_dimension(features, poses.shape[1])
    if index.ntotal != poses.shape[0] or index.d != dim:
        raise fail(
            f"the FAISS index holds {index.ntotal} keys of dimension {index.d}, but the file has "
            f"{poses.shape[0]} poses of {poses.shape[1]} joints with {features!r} keys (dimension {dim})"
        )
    return index


def _read_terms(
    arrays: Dict[str, np.ndarray], version: int, n: int, fail: Callable[[str], IndexFileError]
) -> Union[np.ndarray, None, object]:
    if version < 3:
        return MEASURE
    terms = arrays["bound_terms"]
    if terms.dtype != np.float32 or terms.shape not in ((0, 2), (n, 2)) or not bool(np.all(terms >= 0)):
        raise fail(f"bound_terms should be (0, 2) or ({n}, 2) non-negative float32, got {terms.dtype} {terms.shape}")
    return terms.copy() if terms.size else None


def _read_settings(arrays: Dict[str, np.ndarray], version: int, n: int) -> IndexSettings:
    """The saved :class:`IndexSettings` (version 1: the factory string and the search parameters)."""

    def opt(name: str) -> Optional[int]:
        value = int(arrays[name])
        return None if value < 0 else value

    if version >= 2:
        settings = IndexSettings(
            factory=str(arrays["factory_template"]), nlist=opt("nlist"), nprobe=opt("nprobe"),
            ef_search=opt("ef_search"), train_size=opt("train_size"), seed=int(arrays["seed"]),
        )  # fmt: skip
    else:
        settings = IndexSettings(factory=str(arrays["factory"]), nprobe=opt("nprobe"), ef_search=opt("ef_search"))
    if settings.factory_string(n) != str(arrays["factory"]):
        raise IndexFileError(f"factory {str(arrays['factory'])!r} does not match its settings {settings}")
    return settings
