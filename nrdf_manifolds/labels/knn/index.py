r""":class:`PoseIndex`: FAISS candidates by a key, re-ranked by the exact geodesic pose distance
(the package docstring says which keys, indexes and bounds, and why)."""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Literal, Optional, Tuple, Union, overload

import faiss
import numpy as np
import torch

from ...checks import check_finite
from ...errors import FaissGpuError, IndexFileError, InputError, PoseError, SettingError
from ...math.choices import DEFAULT_POSE_NORM, PoseNorm
from ...math.distance import pose_distance
from .bounds import bound_terms, certificate_bound, dropped_lengths, key_slack, pruning_bound, search_space
from .exact import PAIR_BUDGET, check_norm, check_poses, exact_search, legacy_norm, positive_int, smallest
from .gpu import GPU_MAX_K, parse_device, to_gpu
from .index_file import MEASURE, IndexContents, read_index_file, write_index_file
from .keys import FEATURE_CHUNK, FEATURES, faiss_search, key_dimension, search_keys
from .settings import IndexSettings

__all__ = ["PoseIndex"]

# Candidates per query whose exact distances the pruned re-rank always evaluates (at least 2k):
# enough for the k-th best of them to be near the final one, so that the bound prunes the rest.
_HEAD = 16

_Result = Tuple[torch.Tensor, torch.Tensor]


def _index_settings(
    settings: Union[None, str, IndexSettings], factory: Optional[str], nprobe: Optional[int], ef_search: Optional[int]
) -> IndexSettings:
    """The :class:`IndexSettings` of :class:`PoseIndex`'s ``settings`` or its shorthand arguments."""
    if settings is not None and (factory, nprobe, ef_search) != (None, None, None):
        raise SettingError("give either settings or factory / nprobe / ef_search, not both")
    if isinstance(settings, str):
        return IndexSettings.preset(settings)
    if settings is None:
        return IndexSettings(factory="Flat" if factory is None else factory, nprobe=nprobe, ef_search=ef_search)
    if not isinstance(settings, IndexSettings):
        raise SettingError(f"settings must be an IndexSettings or a preset name, got {type(settings).__name__}")
    return settings


class PoseIndex:
    r"""k-nearest data poses: FAISS candidates by an antipodally invariant key, exact re-rank.

    Args:
        poses: ``(N, K, 4)`` data poses, unit quaternions ``w, x, y, z`` (either sign), float32
            or float64, kept on the CPU in their dtype for the re-rank.
        norm: pose distance of the re-rank and of the results: ``"l2"`` (the default,
            :data:`~nrdf_manifolds.math.choices.DEFAULT_POSE_NORM`, the training sets' labels),
            ``"l1"`` (the paper's) or ``"mean"``.
        features: FAISS key, ``"qqT"`` (default, sign-invariant) or ``"raw"`` (the official
            code's); see the package docstring.
        settings: the FAISS index, an :class:`IndexSettings` or the name of a preset of
            :data:`INDEX_PRESETS`: ``"exact"`` (``Flat``, the default), ``"large"``
            (``PCA80,IVF{nlist},SQ8``, for millions of poses), ``"large-sq8"``
            (``IVF{nlist},SQ8``) or ``"large-flat"`` (``IVF{nlist},Flat``).
        factory: shorthand for ``settings=IndexSettings(factory=..., nprobe=..., ef_search=...)``
            (e.g. ``"IVF1024,Flat"``, ``"HNSW32"``); not together with ``settings``.
        nprobe: lists probed by an IVF index (default 32); with ``factory``.
        ef_search: HNSW search breadth; with ``factory``.
        device: where FAISS searches: ``"cpu"`` (default) or ``"cuda"`` / ``"cuda:1"`` (needs
            FAISS with GPU support, else :class:`FaissGpuError`). The index is trained and
            filled on the CPU and copied to the GPU; the re-rank stays on the CPU.
        build_chunk: poses whose keys are computed and added at a time (memory: ``build_chunk``
            keys of ``40 K`` bytes); the index does not depend on it.
        metric: the old name of ``norm`` (deprecated).

    The query cost is one FAISS search of ``candidates`` neighbours per query plus
    ``candidates`` exact pose distances; queries are processed in chunks, so memory is bounded by
    ``chunk * candidates`` indices plus about 16k pose pairs at a time.
    """

    def __init__(
        self,
        poses: torch.Tensor,
        *,
        norm: Optional[str] = None,
        features: str = "qqT",
        settings: Union[None, str, IndexSettings] = None,
        factory: Optional[str] = None,
        nprobe: Optional[int] = None,
        ef_search: Optional[int] = None,
        device: Union[str, torch.device, None] = None,
        build_chunk: int = FEATURE_CHUNK,
        metric: Optional[str] = None,
    ) -> None:
        norm = legacy_norm(norm, metric, "PoseIndex") or DEFAULT_POSE_NORM
        settings = _index_settings(settings, factory, nprobe, ef_search)
        build_chunk = check_finite("build_chunk", build_chunk, 1, integer=True)
        self._setup(poses, norm, features, settings, None, device, build_chunk)

    def _setup(
        self,
        poses: torch.Tensor,
        norm: str,
        features: str,
        settings: IndexSettings,
        faiss_index: Optional["faiss.Index"],
        device: Union[str, torch.device, None],
        build_chunk: int = FEATURE_CHUNK,
        terms: Union[np.ndarray, None, object] = MEASURE,
    ) -> None:
        """Shared by ``__init__`` and :meth:`load` (which passes the FAISS index it read)."""
        check_poses(poses, None, "poses")
        self.norm = check_norm(norm)
        if features not in FEATURES:
            raise InputError(f"unknown features {features!r}; expected one of {FEATURES}")
        self.features = features
        self.device = parse_device(device)
        self.poses = poses.detach().cpu().contiguous()
        self._settings_ = settings.resolve(len(self.poses))
        self.factory = self._settings_.factory_string(len(self.poses))
        self.nprobe, self.ef_search = self._settings_.nprobe, self._settings_.ef_search
        if faiss_index is None:
            faiss_index, terms = self._build(build_chunk)
        elif terms is MEASURE:
            terms = self._add_keys(faiss_index, build_chunk, add=False)
        self._index = faiss_index
        # Only qqT key distances bound the pose distance (the raw keys' sign flips break it).
        self._bound = None if terms is None or features != "qqT" else torch.from_numpy(terms)
        self._transforms = (search_space(self._index) or ([], None))[0]
        self._ivf = faiss.try_extract_index_ivf(self._index)
        if self._ivf is not None:
            self._ivf.nprobe = self.nprobe or 32
        self._hnsw = getattr(faiss.downcast_index(self._index), "hnsw", None)
        self._search_index, self._gpu_resources = self._index, None
        if self.device.type == "cuda":
            self._search_index, self._gpu_resources = to_gpu(self._index, self.device, self.factory, self.nprobe)

    def _add_keys(self, index: "faiss.Index", build_chunk: int, add: bool = True) -> Optional[np.ndarray]:
        """Every pose's key, ``build_chunk`` poses at a time: added to ``index`` (``add``) and
        measured by :func:`bound_terms`, returned ``(N, 2)``; ``None`` when the key distances give
        no bound (only qqT keys do: the raw keys' sign flips break it)."""
        parts: Optional[list] = [] if self.features == "qqT" else None
        if parts is None and not add:
            return None
        for s in range(0, len(self.poses), build_chunk):
            keys = search_keys(self.poses[s : s + build_chunk], self.features).numpy()
            if add:
                index.add(keys)
            if parts is not None:
                terms = bound_terms(index, keys)
                parts = None if terms is None else parts + [terms]
        return None if parts is None else np.concatenate(parts)

    def _build(self, build_chunk: int) -> Tuple["faiss.Index", Optional[np.ndarray]]:
        """Train (on a seeded sample) and fill the FAISS index, ``build_chunk`` poses of keys at a
        time; returns it with the per-pose :func:`bound_terms` (``None`` if it has none)."""
        dim = key_dimension(self.features, self.K)
        axes = [int(a) for a in re.findall(r"PCAW?R?(\d+)", self.factory)]
        if any(a > dim for a in axes):
            raise SettingError(
                f"factory {self.factory!r} projects the keys on {max(axes)} axes, but {self.K} joints have {dim} "
                f"{self.features} key dimensions: use fewer axes or settings='large-sq8'"
            )
        try:
            index = faiss.index_factory(dim, self.factory, faiss.METRIC_L2)
        except RuntimeError as exc:
            raise InputError(f"FAISS cannot build factory {self.factory!r}: {str(exc).splitlines()[0]}") from None
        if not index.is_trained:
            self._train(index)
        return index, self._add_keys(index, build_chunk)

    def _train(self, index: "faiss.Index") -> None:
        """Train ``index`` on the keys of a seeded sample of the poses (``train_size`` of them)."""
        N, st = len(self.poses), self._settings_
        ivf = faiss.try_extract_index_ivf(index)
        size = st.train_size
        if size is None:
            size = 64 * ivf.nlist if ivf is not None else 1 << 18
        size = min(size, N)
        if ivf is not None:
            if ivf.nlist > size:
                raise SettingError(
                    f"factory {self.factory!r} has {ivf.nlist} lists but trains on {size} keys "
                    f"({N} poses, train_size {st.train_size}): use fewer lists or more poses"
                )
            ivf.cp.seed = st.seed
            ivf.cp.max_points_per_centroid = max(ivf.cp.max_points_per_centroid, -(-size // ivf.nlist))
        rows = np.random.default_rng(st.seed).choice(N, size=size, replace=False) if size < N else None
        sample = self.poses if rows is None else self.poses[torch.from_numpy(np.sort(rows))]
        try:
            index.train(search_keys(sample, self.features).numpy())
        except RuntimeError as exc:
            raise InputError(f"FAISS cannot train factory {self.factory!r}: {str(exc).splitlines()[0]}") from None

    # ------------------------------------------------------------------ properties
    @property
    def K(self) -> int:
        """Joints per pose."""
        return self.poses.shape[1]

    def __len__(self) -> int:
        return self.poses.shape[0]

    @property
    def metric(self) -> str:
        """The old name of :attr:`norm` (deprecated)."""
        import warnings

        warnings.warn("PoseIndex.metric is now PoseIndex.norm", DeprecationWarning, stacklevel=2)
        return self.norm

    @property
    def settings(self) -> IndexSettings:
        """The index settings, resolved for this index (``nlist`` filled in); saved with it."""
        return self._settings_

    @property
    def is_flat(self) -> bool:
        """Whether FAISS returns the exact nearest keys (``IndexFlat``), which the certificate needs."""
        return isinstance(faiss.downcast_index(self._index), faiss.IndexFlat)

    def __repr__(self) -> str:
        return (
            f"PoseIndex(N={len(self)}, K={self.K}, norm={self.norm!r}, features={self.features!r}, "
            f"factory={self.factory!r}, device={str(self.device)!r})"
        )

    # ------------------------------------------------------------------ search
    # The result follows `return_certified`: (distances, indices), with it also the certified flags.
    @overload
    def query(
        self,
        queries: torch.Tensor,
        k: int = 1,
        candidates: int = 1000,
        *,
        chunk: int = 1024,
        norm: Optional[str] = None,
        exact: bool = False,
        return_certified: Literal[False] = False,
        prune: bool = True,
        metric: Optional[str] = None,
    ) -> _Result: ...

    @overload
    def query(
        self,
        queries: torch.Tensor,
        k: int = 1,
        candidates: int = 1000,
        *,
        chunk: int = 1024,
        norm: Optional[str] = None,
        exact: bool = False,
        return_certified: Literal[True],
        prune: bool = True,
        metric: Optional[str] = None,
    ) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]: ...

    @overload
    def query(
        self,
        queries: torch.Tensor,
        k: int = 1,
        candidates: int = 1000,
        *,
        chunk: int = 1024,
        norm: Optional[str] = None,
        exact: bool = False,
        return_certified: bool = False,
        prune: bool = True,
        metric: Optional[str] = None,
    ) -> Union[_Result, Tuple[torch.Tensor, torch.Tensor, torch.Tensor]]: ...

    def query(
        self,
        queries: torch.Tensor,
        k: int = 1,
        candidates: int = 1000,
        *,
        chunk: int = 1024,
        norm: Optional[str] = None,
        exact: bool = False,
        return_certified: bool = False,
        prune: bool = True,
        metric: Optional[str] = None,
    ) -> Union[_Result, Tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        r"""The ``k`` nearest data poses of each query under the exact geodesic pose distance.

        Args:
            queries: ``(Q, K, 4)`` unit quaternions ``w, x, y, z`` (either sign; cast to the
                index's dtype). ``K`` must match the index.
            k: neighbours per query (``1 <= k <= N``).
            candidates: FAISS neighbours per query that the exact distance re-ranks (the paper's
                k' = 1000); raised to ``k``, capped at ``N``.
            chunk: queries per FAISS search (memory: ``chunk * candidates`` int64 indices and
                float32 key distances).
            norm: override the index's norm for this call.
            exact: skip FAISS and search exhaustively (:func:`exact_search`), the reference.
            return_certified: also return ``(Q,)`` bools, ``True`` where the result is provably
                the exact k nearest poses (package docstring; only with qqT keys and a flat
                index, or when every pose was a candidate).
            prune: skip the exact distances of candidates the key bound rules out (package
                docstring, ``"l2"`` only): the same result; ``False`` evaluates every candidate
                (to measure the saving).
            metric: the old name of ``norm`` (deprecated).

        Returns:
            ``(distances (Q, k), indices (Q, k) int64)``, ascending per row, on the CPU; with
            ``return_certified`` a third tensor. A query whose approximate index (IVF/HNSW)
            returns fewer than ``k`` valid candidates is searched exhaustively.
        """
        norm = legacy_norm(norm, metric, "PoseIndex.query")
        norm = self.norm if norm is None else check_norm(norm)
        check_poses(queries, self.K, "queries")
        queries = queries.detach().cpu().to(self.poses.dtype)
        N, Q = len(self), queries.shape[0]
        k = positive_int(k, "k")
        if k > N:
            raise InputError(f"k = {k} exceeds the number of indexed poses ({N})")
        C = min(max(positive_int(candidates, "candidates"), k), N)
        chunk = positive_int(chunk, "chunk")
        if exact:
            d, i = exact_search(self.poses, queries, k, norm=norm)
            return (d, i, torch.ones(Q, dtype=torch.bool)) if return_certified else (d, i)
        if self._hnsw is not None:
            self._hnsw.efSearch = max(C, self.ef_search or 0)
        if self.device.type == "cuda" and C > GPU_MAX_K:
            raise SettingError(f"candidates = {C} exceeds the {GPU_MAX_K} neighbours a FAISS GPU search returns")
        out_d = torch.empty(Q, k, dtype=self.poses.dtype)
        out_i = torch.empty(Q, k, dtype=torch.int64)
        certified = torch.zeros(Q, dtype=torch.bool)
        can_certify = self.is_flat and (C == N or self.features == "qqT")
        for qs in range(0, Q, chunk):
            sl = slice(qs, qs + chunk)
            out_d[sl], out_i[sl], certified[sl] = self._query_chunk(queries[sl], k, C, norm, prune, can_certify)
        missing = ~torch.isfinite(out_d[:, -1])
        if bool(missing.any()):
            d, i = exact_search(self.poses, queries[missing], k, norm=norm)
            out_d[missing], out_i[missing] = d, i
            certified[missing] = True
        return (out_d, out_i, certified) if return_certified else (out_d, out_i)

    def _query_chunk(
        self, q: torch.Tensor, k: int, C: int, norm: PoseNorm, prune: bool, can_certify: bool
    ) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One FAISS search of ``C`` candidates for the queries ``q (n, K, 4)`` and their re-rank:
        ``(distances (n, k), indices (n, k), certified (n,))``."""
        keys = search_keys(q, self.features).numpy()
        key_d, cand = (torch.from_numpy(a) for a in faiss_search(self._search_index, keys, C))
        # L1 and mean are bounded only through L2 <= L1, too loosely to prune (measured slower).
        if prune and self._bound is not None and norm == "l2" and C > _HEAD:
            dropped = torch.from_numpy(dropped_lengths(self._transforms, keys))
            d, i = self._rerank_pruned(q, cand, key_d, dropped, k, norm)
        else:
            d, i = self._rerank(q, cand, k, norm)
        if not can_certify:
            certified = torch.zeros(q.shape[0], dtype=torch.bool)
        elif C == len(self):
            certified = torch.ones(q.shape[0], dtype=torch.bool)
        else:
            certified = d[:, -1].double() <= certificate_bound(key_d[:, -1], key_slack(self.K), norm, self.K)
        return d, i, certified

    def _distances(self, q: torch.Tensor, cand: torch.Tensor, norm: PoseNorm) -> torch.Tensor:
        """Exact distances between queries ``q`` ``(*S, K, 4)`` and the poses ``cand`` ``(*S,)``
        point to; ``inf`` where FAISS returned no candidate (``-1``)."""
        d = pose_distance(q, self.poses[cand.clamp_min(0)], norm)
        return torch.where(cand >= 0, d, torch.full_like(d, math.inf))

    def _rerank(self, q: torch.Tensor, cand: torch.Tensor, k: int, norm: PoseNorm) -> _Result:
        """The ``k`` nearest of each query's candidates ``cand (Q, C)``, every one evaluated."""
        out_d = torch.empty(q.shape[0], k, dtype=self.poses.dtype)
        out_i = torch.empty(q.shape[0], k, dtype=torch.int64)
        rows = max(1, PAIR_BUDGET // cand.shape[1])
        for rs in range(0, q.shape[0], rows):
            c = cand[rs : rs + rows]
            d = self._distances(q[rs : rs + rows, None].expand(-1, c.shape[1], -1, -1), c, norm)
            best_d, pos = smallest(d, k)
            out_d[rs : rs + c.shape[0]], out_i[rs : rs + c.shape[0]] = best_d, c.gather(1, pos)
        return out_d, out_i

    def _rerank_pruned(
        self, q: torch.Tensor, cand: torch.Tensor, key_d: torch.Tensor, dropped: torch.Tensor, k: int, norm: PoseNorm
    ) -> _Result:
        """The ``k`` nearest of each query's candidates under ``norm`` (``"l2"``, or ``"l1"``,
        which the same bound holds for), evaluating only those the key bound
        (:func:`~.bounds.pruning_bound`) cannot rule out: the first ``max(2k, 16)``, then each
        candidate whose lower bound is not above the k-th best distance so far. ``q (Q, K, 4)``,
        ``cand`` and ``key_d`` ``(Q, C)`` as FAISS returned them (ascending key distances),
        ``dropped (Q,)`` the length of each query key's part a PCA drops."""
        Q, C = cand.shape
        m = min(C, max(2 * k, _HEAD))
        d = torch.full((Q, C), math.inf, dtype=self.poses.dtype)
        rows = max(1, PAIR_BUDGET // m)
        for rs in range(0, Q, rows):
            c = cand[rs : rs + rows, :m]
            d[rs : rs + rows, :m] = self._distances(q[rs : rs + rows, None].expand(-1, m, -1, -1), c, norm)
        kth = smallest(d[:, :m], k)[0][:, -1].double()
        terms = self._bound
        assert terms is not None  # _query_chunk prunes only where the index has bound terms
        bound = pruning_bound(key_d[:, m:], terms[cand[:, m:].clamp_min(0)], dropped, key_slack(self.K))
        # A margin for the float32 rounding of the exact distances the bound is compared with.
        need = (bound <= kth[:, None] * (1 + 1e-5) + 1e-6) & (cand[:, m:] >= 0)
        r, c = need.nonzero(as_tuple=True)
        c = c + m
        for s in range(0, len(r), PAIR_BUDGET):
            rb, cb = r[s : s + PAIR_BUDGET], c[s : s + PAIR_BUDGET]
            d[rb, cb] = self._distances(q[rb], cand[rb, cb], norm)
        best_d, pos = smallest(d, k)
        return best_d, cand.gather(1, pos)

    # ------------------------------------------------------------------ persistence
    def save(self, path: Union[str, os.PathLike]) -> Path:
        """Write the index to one ``.npz`` file atomically (:mod:`~.index_file`: the poses, the
        norm, the features, the :class:`IndexSettings`, the bound terms and the FAISS index (a
        GPU index is saved from its CPU original), with a SHA-256 checksum). Returns the path."""
        contents = IndexContents(
            poses=self.poses.numpy(), norm=self.norm, features=self.features, settings=self._settings_, index=self._index,
            terms=None if self._bound is None else self._bound.numpy(),
        )  # fmt: skip
        return write_index_file(path, contents)

    @classmethod
    def load(cls, path: Union[str, os.PathLike], *, device: Union[str, torch.device, None] = None) -> "PoseIndex":
        """Read an index written by :meth:`save` (format versions 1-3, :mod:`~.index_file`).

        Args:
            path: the ``.npz`` file.
            device: where FAISS searches, as for the constructor (not saved with the index).

        Raises:
            FileNotFoundError: no such file.
            IndexFileError: not an npz archive, missing entries, wrong format or version, a
                checksum mismatch (corruption), or poses inconsistent with the FAISS index.
            FaissGpuError: ``device="cuda"`` without FAISS GPU support.
        """
        got = read_index_file(path)
        loaded = cls.__new__(cls)
        try:
            loaded._setup(torch.from_numpy(got.poses), got.norm, got.features, got.settings, got.index, device, terms=got.terms)
        except FaissGpuError:
            raise
        except (PoseError, ValueError) as exc:
            raise IndexFileError(f"{Path(path)}: invalid contents ({exc})") from exc
        return loaded
