r"""Nearest data poses under the geodesic pose distance: a FAISS index with an exact re-rank.

The NRDF label of a noisy pose is its distance to the nearest pose of the data set (Eq. 15 of
the paper). Following the paper (Sec. 4.2), FAISS proposes ``candidates`` poses by a Euclidean
key and the exact geodesic distance re-ranks them. Poses are ``(..., K, 4)`` unit quaternions
``w, x, y, z`` with ``q ~ -q``; the per-joint distance is :math:`d(q, p) = \arccos|\langle q,
p\rangle|` and the pose distance one of the norms of :mod:`nrdf_manifolds.math.distance`:
``"l1"`` (:math:`\sum_j d_j`, the paper's, the default), ``"mean"`` (the official code's) or
``"l2"`` (:math:`\sqrt{\sum_j d_j^2}`, the Riemannian one).

Keys (``features=``):

``"qqT"`` (default)
    Antipodally invariant (docs/design.md, "Real data sits at the cut locus"): per joint the 10 upper-triangle entries of
    :math:`q q^\top`, the off-diagonal ones scaled by :math:`\sqrt 2`, so that the squared
    Euclidean key distance is :math:`\sum_j \lVert q_j q_j^\top - p_j p_j^\top\rVert_F^2 =
    \sum_j (2 - 2\langle q_j, p_j\rangle^2) = 2\sum_j \sin^2 d_j`, a monotone function of each
    :math:`d_j`, whatever sign each joint is stored with. ``10 K`` dimensions.
``"raw"``
    The quaternions themselves, ``4 K`` dimensions, no sign handling: the paper's official code (docs/design.md, "The paper's official code").
    Real data sits at ``w = 0`` (docs/design.md, "Real data sits at the cut locus"), where ``q`` and the stored ``-q`` of a
    nearby rotation are far apart in :math:`\mathbb R^4`: the true neighbour can be missed at any
    number of candidates (measured on bandai-1: recall@1 0.90-0.92 at 100 and at 1000
    candidates, against 0.996-1.000 for qqT keys). Kept for comparison.

FAISS index: ``IndexFlatL2`` (``factory="Flat"``, the default), chosen by measurement
(``benchmarks/knn.py``, 1 thread, 20 joints, 10,000 Alg. 1 queries with sigma pi/4 around
bandai-1's 24,128 training poses, and a 241,280-pose database of them plus 9 perturbed copies):
with 1000 candidates it gives recall@1 = 1.000 on both at 60x the exhaustive search's
throughput on the larger one (676 against 11 queries/s, L1). It needs no training, its
candidates are the exact nearest keys (which the certificate below needs), and it is as fast as
the alternatives at this size: IVF1024 reaches recall 1.000 only with 64 probes, at the same
speed (0.999 with 16 probes, 1.6x faster), and HNSW32 (efSearch 1000) stays at 0.964: the
queries lie far from the data (median 0.5 rad, L2), where coarse partitions lose neighbours.
Other FAISS factory strings can be passed for comparison.

Exactness certificate (``return_certified=True``, qqT keys, flat index): the key distance is
:math:`F = 2\sum_j \sin^2 d_j \le 2 \sum_j d_j^2`, so every pose outside the candidate set,
whose key distance is at least the last candidate's :math:`F_C`, has
:math:`L_1 \ge L_2 \ge \sqrt{F_C/2}` (and ``mean`` :math:`\ge \sqrt{F_C/2}/K`). A query whose
k-th re-ranked distance is below that bound has provably received its exact k nearest poses.
"""

from __future__ import annotations

import hashlib
import math
import os
from pathlib import Path
from typing import Dict, Optional, Tuple, Union

import faiss
import numpy as np
import torch

from ..errors import NRDFError, PoseError
from ..files import atomic_path, read_npz
from ..math.distance import POSE_NORMS, pose_distance
from ..math.quaternion import outer_features
from ..math.validation import validate_pose

__all__ = ["FEATURES", "IndexFileError", "PoseIndex", "exact_search", "search_keys"]

FEATURES: Tuple[str, ...] = ("qqT", "raw")
_FORMAT = "nrdf_manifolds.PoseIndex"
_FORMAT_VERSION = 1
# Pose pairs per block of an exact distance evaluation: every (pairs, K, 4) temporary stays near
# 5 MB for K = 20, which bounds memory and measured fastest on 2 cores (the temporaries stay in
# cache; 2^13-2^15 are equal, 2^17 and above several times slower).
_PAIR_BUDGET = 1 << 14
# Rows per block when computing keys, for the same reason.
_FEATURE_CHUNK = 1 << 16


class IndexFileError(NRDFError, ValueError):
    """A saved :class:`PoseIndex` file is missing pieces, corrupted, or inconsistent."""


def _check_metric(metric: str) -> str:
    if metric not in POSE_NORMS:
        raise ValueError(f"unknown metric {metric!r}; expected one of {POSE_NORMS}")
    return metric


def _check_poses(x: torch.Tensor, K: Optional[int], name: str) -> torch.Tensor:
    validate_pose(x, K, name=name)
    if x.dim() != 3 or x.shape[0] == 0:
        expected = f"(N, K={K}, 4)" if K is not None else "(N, K, 4)"
        raise PoseError(f"`{name}` should have shape {expected} with N >= 1, got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise PoseError(f"`{name}` should be a floating-point tensor, got {x.dtype}")
    return x


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"`{name}` should be a positive int, got {value!r}")
    return int(value)


def search_keys(poses: torch.Tensor, kind: str = "qqT") -> torch.Tensor:
    r"""FAISS keys of poses ``(N, K, 4)``: ``(N, 10 K)`` for ``"qqT"``, ``(N, 4 K)`` for ``"raw"``.

    ``"qqT"``: per joint :math:`(q_a q_b \cdot c_{ab})_{a \le b}` with :math:`c_{aa} = 1`,
    :math:`c_{ab} = \sqrt 2`; squared distance between two keys :math:`2\sum_j\sin^2 d_j`
    (module docstring), unchanged by flipping any joint's sign. ``"raw"``: the ``w, x, y, z``
    entries as stored. Returned as contiguous float32 on the CPU (what FAISS takes); computed in
    the input's dtype.
    """
    if kind not in FEATURES:
        raise ValueError(f"unknown features {kind!r}; expected one of {FEATURES}")
    poses = poses.detach().cpu()
    N = poses.shape[0]
    if kind == "raw":
        return poses.reshape(N, -1).to(torch.float32).contiguous()
    out = torch.empty(N, poses.shape[1] * 10, dtype=torch.float32)
    for s in range(0, N, _FEATURE_CHUNK):
        q = poses[s : s + _FEATURE_CHUNK]
        out[s : s + _FEATURE_CHUNK] = outer_features(q).reshape(q.shape[0], -1)
    return out


def _faiss_search(index: "faiss.Index", keys: np.ndarray, k: int) -> Tuple[np.ndarray, np.ndarray]:
    """``index.search`` with FAISS's BLAS kernel whenever there are at least 4 queries.

    FAISS picks its BLAS kernel only when ``queries * dim`` reaches
    ``distance_compute_blas_threshold`` (128000 in faiss 1.16), i.e. 640 queries of 200-dim qqT
    keys or 1600 of 80-dim raw ones; below it a scalar kernel measured 17 ms per query against
    1 ms (241k keys, 1 thread, any k), while BLAS is faster from about 4 queries on. The
    threshold is a process-wide FAISS setting: it is lowered for this call only and restored.
    """
    if keys.shape[0] < 4:
        return index.search(keys, k)
    old = faiss.cvar.distance_compute_blas_threshold
    faiss.cvar.distance_compute_blas_threshold = 0
    try:
        return index.search(keys, k)
    finally:
        faiss.cvar.distance_compute_blas_threshold = old


def _smallest(d: torch.Tensor, k: int) -> Tuple[torch.Tensor, torch.Tensor]:
    """``k`` smallest entries per row of ``d``, ascending, with their column indices."""
    return torch.topk(d, k, dim=1, largest=False, sorted=True)


def exact_search(
    poses: torch.Tensor,
    queries: torch.Tensor,
    k: int = 1,
    *,
    metric: str = "l1",
    chunk: Optional[int] = None,
) -> Tuple[torch.Tensor, torch.Tensor]:
    """Exhaustive k-nearest-neighbour search under the exact geodesic pose distance: the reference.

    Args:
        poses: ``(N, K, 4)`` database poses (unit quaternions ``w, x, y, z``, either sign).
        queries: ``(Q, K, 4)`` query poses.
        k: neighbours per query, ``1 <= k <= N``.
        metric: ``"l1"`` (sum over joints, default), ``"mean"`` or ``"l2"``.
        chunk: queries per block (default: enough for about 16k pose pairs per block); the
            database is split into blocks so that each block holds at most
            ``max(chunk, 16384)`` pose pairs, which bounds memory for any ``N``.

    Returns:
        ``(distances (Q, k), indices (Q, k) int64)``, ascending per row. Distances are
        :func:`~nrdf_manifolds.math.pose_distance` in the promoted dtype of the inputs. Ties go
        to either index.
    """
    _check_metric(metric)
    _check_poses(poses, None, "poses")
    _check_poses(queries, poses.shape[1], "queries")
    N, Q = poses.shape[0], queries.shape[0]
    k = _positive_int(k, "k")
    if k > N:
        raise ValueError(f"k = {k} exceeds the number of database poses ({N})")
    poses, queries = poses.detach(), queries.detach().to(poses.device)
    if chunk is None:
        chunk = max(1, _PAIR_BUDGET // N)
    chunk = _positive_int(chunk, "chunk")
    db_block = max(1, max(chunk, _PAIR_BUDGET) // chunk)
    dtype = torch.promote_types(poses.dtype, queries.dtype)
    out_d = torch.empty(Q, k, dtype=dtype, device=poses.device)
    out_i = torch.empty(Q, k, dtype=torch.int64, device=poses.device)
    for qs in range(0, Q, chunk):
        q = queries[qs : qs + chunk, None]
        best_d = torch.empty(q.shape[0], 0, dtype=dtype, device=poses.device)
        best_i = torch.empty(q.shape[0], 0, dtype=torch.int64, device=poses.device)
        for ds in range(0, N, db_block):
            d = pose_distance(q, poses[None, ds : ds + db_block], metric)
            idx = torch.arange(ds, ds + d.shape[1], device=poses.device).expand_as(d)
            d, idx = torch.cat((best_d, d), 1), torch.cat((best_i, idx), 1)
            best_d, pos = _smallest(d, min(k, d.shape[1]))
            best_i = idx.gather(1, pos)
        out_d[qs : qs + chunk], out_i[qs : qs + chunk] = best_d, best_i
    return out_d, out_i


class PoseIndex:
    r"""k-nearest data poses: FAISS candidates by an antipodally invariant key, exact re-rank.

    Args:
        poses: ``(N, K, 4)`` data poses, unit quaternions ``w, x, y, z`` (either sign), float32
            or float64, kept on the CPU in their dtype for the re-rank.
        metric: pose distance of the re-rank and of the results: ``"l1"`` (default, the
            paper's), ``"mean"`` or ``"l2"``.
        features: FAISS key, ``"qqT"`` (default, sign-invariant) or ``"raw"`` (the official
            code's); see the module docstring.
        factory: FAISS ``index_factory`` string; ``"Flat"`` (``IndexFlatL2``, exact candidates,
            the default chosen by measurement) or e.g. ``"IVF1024,Flat"``, ``"HNSW32"``.
        nprobe: lists probed by an IVF index (default 32).
        ef_search: HNSW search breadth; raised to ``candidates`` at query time (HNSW returns at
            most ``efSearch`` results).

    The query cost is one FAISS search of ``candidates`` neighbours per query plus
    ``candidates`` exact pose distances; queries are processed in chunks, so memory is bounded by
    ``chunk * candidates`` indices plus about 16k pose pairs at a time.
    """

    def __init__(
        self,
        poses: torch.Tensor,
        *,
        metric: str = "l1",
        features: str = "qqT",
        factory: str = "Flat",
        nprobe: Optional[int] = None,
        ef_search: Optional[int] = None,
    ) -> None:
        self._setup(poses, metric, features, factory, nprobe, ef_search, None)

    def _setup(
        self,
        poses: torch.Tensor,
        metric: str,
        features: str,
        factory: str,
        nprobe: Optional[int],
        ef_search: Optional[int],
        faiss_index: Optional["faiss.Index"],
    ) -> None:
        """Shared by ``__init__`` and :meth:`load` (which passes the FAISS index it read)."""
        _check_poses(poses, None, "poses")
        self.metric = _check_metric(metric)
        if features not in FEATURES:
            raise ValueError(f"unknown features {features!r}; expected one of {FEATURES}")
        self.features = features
        self.factory = str(factory)
        self.nprobe = None if nprobe is None else _positive_int(nprobe, "nprobe")
        self.ef_search = None if ef_search is None else _positive_int(ef_search, "ef_search")
        self.poses = poses.detach().cpu().contiguous()
        if faiss_index is None:
            keys = search_keys(self.poses, features).numpy()
            try:
                index = faiss.index_factory(keys.shape[1], self.factory, faiss.METRIC_L2)
            except RuntimeError as exc:
                raise ValueError(f"FAISS cannot build factory {self.factory!r}: {exc}") from None
            if not index.is_trained:
                index.train(keys)
            index.add(keys)
            faiss_index = index
        self._index = faiss_index
        self._ivf = faiss.try_extract_index_ivf(self._index)
        if self._ivf is not None:
            self._ivf.nprobe = self.nprobe or 32
        self._hnsw = getattr(faiss.downcast_index(self._index), "hnsw", None)

    # ------------------------------------------------------------------ properties
    @property
    def K(self) -> int:
        """Joints per pose."""
        return self.poses.shape[1]

    def __len__(self) -> int:
        return self.poses.shape[0]

    @property
    def is_flat(self) -> bool:
        """Whether FAISS returns the exact nearest keys (``IndexFlat``), which the certificate needs."""
        return isinstance(faiss.downcast_index(self._index), faiss.IndexFlat)

    def __repr__(self) -> str:
        return (
            f"PoseIndex(N={len(self)}, K={self.K}, metric={self.metric!r}, features={self.features!r}, "
            f"factory={self.factory!r})"
        )

    # ------------------------------------------------------------------ search
    def query(
        self,
        queries: torch.Tensor,
        k: int = 1,
        candidates: int = 1000,
        *,
        chunk: int = 1024,
        metric: Optional[str] = None,
        exact: bool = False,
        return_certified: bool = False,
    ) -> Union[Tuple[torch.Tensor, torch.Tensor], Tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        r"""The ``k`` nearest data poses of each query under the exact geodesic pose distance.

        Args:
            queries: ``(Q, K, 4)`` unit quaternions ``w, x, y, z`` (either sign; cast to the
                index's dtype). ``K`` must match the index.
            k: neighbours per query (``1 <= k <= N``).
            candidates: FAISS neighbours per query that the exact distance re-ranks (the paper's
                k' = 1000); raised to ``k``, capped at ``N``.
            chunk: queries per FAISS search (memory: ``chunk * candidates`` int64 indices and
                float32 key distances).
            metric: override the index's metric for this call.
            exact: skip FAISS and search exhaustively (:func:`exact_search`), the reference.
            return_certified: also return ``(Q,)`` bools, ``True`` where the result is provably
                the exact k nearest poses (module docstring; only with qqT keys and a flat
                index, or when every pose was a candidate).

        Returns:
            ``(distances (Q, k), indices (Q, k) int64)``, ascending per row, on the CPU; with
            ``return_certified`` a third tensor. A query whose approximate index (IVF/HNSW)
            returns fewer than ``k`` valid candidates is searched exhaustively.
        """
        metric = self.metric if metric is None else _check_metric(metric)
        _check_poses(queries, self.K, "queries")
        queries = queries.detach().cpu().to(self.poses.dtype)
        N, Q = len(self), queries.shape[0]
        k = _positive_int(k, "k")
        if k > N:
            raise ValueError(f"k = {k} exceeds the number of indexed poses ({N})")
        C = min(max(_positive_int(candidates, "candidates"), k), N)
        chunk = _positive_int(chunk, "chunk")
        if exact:
            d, i = exact_search(self.poses, queries, k, metric=metric)
            return (d, i, torch.ones(Q, dtype=torch.bool)) if return_certified else (d, i)
        if self._hnsw is not None:
            self._hnsw.efSearch = max(C, self.ef_search or 0)

        out_d = torch.empty(Q, k, dtype=self.poses.dtype)
        out_i = torch.empty(Q, k, dtype=torch.int64)
        certified = torch.zeros(Q, dtype=torch.bool)
        can_certify = self.is_flat and (C == N or self.features == "qqT")
        # Key distances carry float32 rounding of order K * eps (each joint's key has norm 1);
        # the margin keeps the certificate's bound a true lower bound.
        slack = 8.0 * self.K * float(np.finfo(np.float32).eps)
        rows = max(1, _PAIR_BUDGET // C)
        for qs in range(0, Q, chunk):
            q = queries[qs : qs + chunk]
            key_d, cand = _faiss_search(self._index, search_keys(q, self.features).numpy(), C)
            cand = torch.from_numpy(cand)
            for rs in range(0, q.shape[0], rows):
                c = cand[rs : rs + rows]
                valid = c >= 0
                d = pose_distance(q[rs : rs + rows, None], self.poses[c.clamp_min(0)], metric)
                d = torch.where(valid, d, torch.full_like(d, math.inf))
                best_d, pos = _smallest(d, k)
                sl = slice(qs + rs, qs + rs + c.shape[0])
                out_d[sl], out_i[sl] = best_d, c.gather(1, pos)
            if can_certify:
                if C == N:
                    certified[qs : qs + q.shape[0]] = True
                else:
                    last = torch.from_numpy(key_d[:, -1]).double()
                    bound = ((last - slack).clamp_min(0) / 2).sqrt()
                    if metric == "mean":
                        bound = bound / self.K
                    certified[qs : qs + q.shape[0]] = out_d[qs : qs + q.shape[0], -1].double() <= bound
        missing = ~torch.isfinite(out_d[:, -1])
        if bool(missing.any()):
            d, i = exact_search(self.poses, queries[missing], k, metric=metric)
            out_d[missing], out_i[missing] = d, i
            certified[missing] = True
        return (out_d, out_i, certified) if return_certified else (out_d, out_i)

    # ------------------------------------------------------------------ persistence
    def _settings(self) -> Dict[str, np.ndarray]:
        return {
            "format": np.array(_FORMAT),
            "version": np.array(_FORMAT_VERSION, dtype=np.int64),
            "metric": np.array(self.metric),
            "features": np.array(self.features),
            "factory": np.array(self.factory),
            "nprobe": np.array(-1 if self.nprobe is None else self.nprobe, dtype=np.int64),
            "ef_search": np.array(-1 if self.ef_search is None else self.ef_search, dtype=np.int64),
        }

    @staticmethod
    def _checksum(arrays: Dict[str, np.ndarray]) -> str:
        digest = hashlib.sha256()
        for key in sorted(arrays):
            if key != "checksum":
                value = np.ascontiguousarray(arrays[key])
                digest.update(f"{key}:{value.dtype.str}:{value.shape};".encode())
                digest.update(value.tobytes())
        return digest.hexdigest()

    def save(self, path: Union[str, os.PathLike]) -> Path:
        """Write the index to one ``.npz`` file (``allow_pickle=False`` readable), atomically.

        It holds the poses, the settings, and the FAISS index as the bytes of
        ``faiss.write_index`` (via ``faiss.serialize_index``), plus a SHA-256 checksum over all
        of them, so that a reader never sees a half-written file and :meth:`load` detects
        corruption. Returns the path.
        """
        path = Path(path)
        arrays = self._settings()
        arrays["poses"] = self.poses.numpy()
        arrays["faiss"] = faiss.serialize_index(self._index)
        arrays["checksum"] = np.array(self._checksum(arrays))
        with atomic_path(path, suffix=".npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: Union[str, os.PathLike]) -> "PoseIndex":
        """Read an index written by :meth:`save`.

        Raises:
            FileNotFoundError: no such file.
            IndexFileError: not an npz archive, missing entries, wrong format or version, a
                checksum mismatch (corruption), or poses inconsistent with the FAISS index.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no PoseIndex file at {path}")

        def fail(why: str) -> IndexFileError:
            return IndexFileError(f"{path}: {why}")

        required = ("format", "version", "metric", "features", "factory", "nprobe", "ef_search",
                    "poses", "faiss", "checksum")  # fmt: skip
        arrays = read_npz(path, IndexFileError, "PoseIndex file", required)
        if str(arrays["format"]) != _FORMAT:
            raise fail(f"format {str(arrays['format'])!r} is not {_FORMAT!r}")
        if int(arrays["version"]) != _FORMAT_VERSION:
            raise fail(
                f"format version {int(arrays['version'])} is not supported (expected {_FORMAT_VERSION})"
            )
        if str(arrays["checksum"]) != cls._checksum(arrays):
            raise fail("checksum mismatch: the file is corrupted or was modified")
        poses = arrays["poses"]
        if poses.dtype not in (np.float32, np.float64) or poses.ndim != 3 or poses.shape[-1] != 4:
            raise fail(f"poses should be a float (N, K, 4) array, got {poses.dtype} {poses.shape}")
        try:
            index = faiss.deserialize_index(arrays["faiss"])
        except RuntimeError as exc:
            raise fail(f"the FAISS index cannot be read ({str(exc).splitlines()[0]})") from None
        features = str(arrays["features"])
        dim = {"qqT": 10, "raw": 4}.get(features, 0) * poses.shape[1]
        if index.ntotal != poses.shape[0] or index.d != dim:
            raise fail(
                f"the FAISS index holds {index.ntotal} keys of dimension {index.d}, but the file has "
                f"{poses.shape[0]} poses of {poses.shape[1]} joints with {features!r} keys (dimension {dim})"
            )
        nprobe, ef_search = int(arrays["nprobe"]), int(arrays["ef_search"])
        loaded = cls.__new__(cls)
        try:
            loaded._setup(
                torch.from_numpy(poses.copy()),
                str(arrays["metric"]),
                features,
                str(arrays["factory"]),
                None if nprobe < 0 else nprobe,
                None if ef_search < 0 else ef_search,
                index,
            )
        except (PoseError, ValueError) as exc:
            raise fail(f"invalid contents ({exc})") from exc
        return loaded
