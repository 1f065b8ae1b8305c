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

Large databases (``settings=``, :class:`IndexSettings`): the flat search costs ``N`` key
distances per query, so beyond a few hundred thousand poses an inverted-file index pays: the
preset ``"large"`` is ``PCA80,IVF{nlist},SQ8`` (the keys projected on their 80 principal axes,
then stored in 8 bits per dimension: about a ninth of the float32 keys' memory, and a scan 2.5 times
shorter), ``"large-sq8"`` ``IVF{nlist},SQ8`` (every key dimension in 8 bits, a quarter of the
memory) and ``"large-flat"`` ``IVF{nlist},Flat``, with ``nlist`` the largest power of two at most
``4 sqrt(N)``, 64 of them probed per query, and the coarse quantizer trained by k-means on
a seeded sample of at most ``64 nlist`` keys (``benchmarks/scale.py`` measures them against the
flat index and the exhaustive search up to millions of poses). The default stays ``"exact"``
(``Flat``). Keys are computed and added in blocks of ``build_chunk`` poses, so building never
holds more than FAISS's own storage plus one block of keys; the settings are saved with the index.
``device="cuda"`` runs the FAISS search on a GPU when FAISS was built with GPU support (the
``gpu`` extra); the training, the adding and the exact re-rank run on the CPU, and the results are
those of the CPU index up to FAISS's floating-point rounding.

Pruned re-rank (qqT keys): the same bound skips most of the exact distances. FAISS's key
distance :math:`\tilde F` of a candidate is that of its stored code; with :math:`e` the distance
between the pose's key and its code in the search space (0 for flat storage; measured per pose when
the index is built, e.g. the 8-bit rounding of ``SQ8``) and a PCA, OPQ or random-rotation
transform (a contraction), :math:`\lVert x - y\rVert \ge \sqrt{\tilde F} - e` in the projected
space; a PCA also drops a part of each key orthogonal to it, of length :math:`r` (stored per pose,
computed per query), and :math:`|r_x - r_y|` bounds the difference there, so
:math:`L_2 \ge \sqrt{((\sqrt{\tilde F} - e)_+^2 + (|r_x - r_y|)^2)/2}`. For ``"l2"`` (the
shipped priors' labels; ``"l1"`` and ``"mean"`` exceed the bound too far for it to prune), after the exact
distances of the first few candidates, a candidate whose bound is above the current k-th best
distance cannot enter the result and is not evaluated: the result is the full re-rank's (up to
ties), measured at 3% of 1000 candidates evaluated for ``IVF1024,SQ8`` and 9% for
``PCA80,IVF1024,SQ8`` at 241k poses (``benchmarks/scale.py`` gives the speed-ups). Indexes whose
codes cannot be decoded (``sa_decode``), other transforms and ``raw`` keys re-rank every candidate.

Exactness certificate (``return_certified=True``, qqT keys, flat index): the key distance is
:math:`F = 2\sum_j \sin^2 d_j \le 2 \sum_j d_j^2`, so every pose outside the candidate set,
whose key distance is at least the last candidate's :math:`F_C`, has
:math:`L_1 \ge L_2 \ge \sqrt{F_C/2}` (and ``mean`` :math:`\ge \sqrt{F_C/2}/K`). A query whose
k-th re-ranked distance is below that bound has provably received its exact k nearest poses.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import re
from pathlib import Path
from typing import Dict, Optional, Tuple, Union

import faiss
import numpy as np
import torch

from ..checks import check_finite
from ..errors import FaissGpuError, IndexFileError, InputError, PoseError, SettingError
from ..files import atomic_path, read_npz
from ..math.distance import POSE_NORMS, pose_distance
from ..math.quaternion import outer_features
from ..math.validation import validate_pose

__all__ = [
    "FEATURES", "INDEX_PRESETS", "FaissGpuError", "IndexFileError", "IndexSettings", "PoseIndex", "bound_terms", "exact_search",
    "search_keys",
]  # fmt: skip

FEATURES: Tuple[str, ...] = ("qqT", "raw")
_FORMAT = "nrdf_manifolds.PoseIndex"
# Version 2 adds the index settings (nlist, train_size, seed, the factory template), version 3 the
# per-pose bound terms of the pruned re-rank; version 1 and 2 files still load (the bound terms
# are then measured again from the poses).
_FORMAT_VERSION = 3
_READABLE_VERSIONS = (1, 2, 3)
# The most neighbours one FAISS GPU search returns (GPU_MAX_SELECTION_K of faiss >= 1.7.3).
_GPU_MAX_K = 2048
# Pose pairs per block of an exact distance evaluation: every (pairs, K, 4) temporary stays near
# 5 MB for K = 20, which bounds memory and measured fastest on 2 cores (the temporaries stay in
# cache; 2^13-2^15 are equal, 2^17 and above several times slower).
_PAIR_BUDGET = 1 << 14
# Rows per block when computing keys, for the same reason.
_FEATURE_CHUNK = 1 << 16
# Candidates per query whose exact distances the pruned re-rank always evaluates (at least 2k):
# enough for the k-th best of them to be near the final one, so that the bound prunes the rest.
_HEAD = 16
# FAISS transforms that never lengthen a difference vector (orthonormal rows or columns, or a
# shift), so a key distance after them is a lower bound of the one before.
_CONTRACTIONS = ("PCAMatrix", "OPQMatrix", "RandomRotationMatrix", "CenteringTransform")
# Indexes that store keys exactly: their code error is zero.
_EXACT_STORAGE = ("IndexFlat", "IndexFlatL2", "IndexIVFFlat", "IndexHNSWFlat")
# PoseIndex._setup: measure the bound terms of a FAISS index read from an older file.
_MEASURE = object()




def _nlist_rule(n: int) -> int:
    """The default number of inverted lists for ``n`` keys: the largest power of two at most
    ``4 sqrt(n)``, and at most ``n / 39`` (FAISS's minimum of 39 training keys per list), at least 1."""
    target = max(1.0, min(4.0 * math.sqrt(n), n / 39.0))
    return 1 << int(math.floor(math.log2(target)))


@dataclasses.dataclass(frozen=True)
class IndexSettings:
    """The FAISS index behind a :class:`PoseIndex`: its type, its parameters and how it is trained.

    Attributes:
        factory: FAISS ``index_factory`` string over the keys, optionally with an ``{nlist}``
            placeholder: ``"Flat"`` (``IndexFlatL2``: exact candidates, the default),
            ``"IVF{nlist},Flat"``, ``"IVF{nlist},SQ8"`` (8-bit scalar-quantised keys, 1/4 of the
            memory), ``"IVF{nlist},PQ50"``, ``"HNSW32"`` ...
        nlist: inverted lists of an ``{nlist}`` factory; ``None``: chosen from the number of
            poses ``N`` when the index is built (the largest power of two at most ``4 sqrt(N)``
            and at most ``N / 39``). Only with an ``{nlist}`` factory.
        nprobe: lists an IVF index probes per query; ``None``: 32.
        ef_search: HNSW search breadth; raised to ``candidates`` at query time (HNSW returns at
            most ``efSearch`` results).
        train_size: keys the index is trained on (IVF k-means, SQ ranges, PQ codebooks), drawn
            without replacement from the poses with ``seed``; ``None``: ``64 nlist`` for an IVF
            index, 262,144 otherwise, at most ``N``. Indexes that need no training ignore it.
        seed: seed of the training sample and of FAISS's k-means.

    :meth:`PoseIndex.settings` returns them resolved (``nlist`` filled in) and they are saved
    with the index. ``IndexSettings.preset(name)`` gives the named ones of :data:`INDEX_PRESETS`.
    """

    factory: str = "Flat"
    nlist: Optional[int] = None
    nprobe: Optional[int] = None
    ef_search: Optional[int] = None
    train_size: Optional[int] = None
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.factory, str) or not self.factory.strip():
            raise SettingError(f"factory must be a non-empty FAISS index_factory string, got {self.factory!r}")
        bad = set(re.findall(r"\{([^}]*)\}", self.factory)) - {"nlist"}
        if bad:
            raise SettingError(f"factory {self.factory!r} has placeholders {sorted(bad)}; only {{nlist}} is filled in")
        for name in ("nlist", "nprobe", "ef_search", "train_size"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, check_finite(name, value, 1, integer=True))
        object.__setattr__(self, "seed", check_finite("seed", self.seed, 0, integer=True))
        if self.nlist is not None and not self.templated:
            raise SettingError(
                f"nlist = {self.nlist} given, but factory {self.factory!r} has no {{nlist}} placeholder "
                "(write e.g. 'IVF{nlist},Flat', or put the number in the factory string)"
            )

    @property
    def templated(self) -> bool:
        """Whether :attr:`factory` has an ``{nlist}`` placeholder."""
        return "{nlist}" in self.factory

    @classmethod
    def preset(cls, name: str) -> "IndexSettings":
        """The preset ``name`` of :data:`INDEX_PRESETS` (``"exact"``, ``"large"``, ``"large-sq8"``, ``"large-flat"``)."""
        try:
            return INDEX_PRESETS[name]
        except (KeyError, TypeError):
            raise SettingError(f"unknown index preset {name!r}; expected one of {tuple(INDEX_PRESETS)}") from None

    def resolve(self, n: int) -> "IndexSettings":
        """These settings for ``n`` poses: ``nlist`` chosen if it was left to the rule."""
        if self.templated and self.nlist is None:
            return dataclasses.replace(self, nlist=_nlist_rule(n))
        return self

    def factory_string(self, n: int) -> str:
        """The FAISS ``index_factory`` string for ``n`` poses (the placeholder filled in)."""
        nlist = self.resolve(n).nlist
        return self.factory.replace("{nlist}", str(nlist)) if self.templated else self.factory

    def to_dict(self) -> Dict[str, object]:
        return dataclasses.asdict(self)


#: Named index settings. ``"exact"`` (the default): the flat index, exact candidates, certifiable.
#: ``"large"``: ``PCA80,IVF{nlist},SQ8``, nprobe 64, for databases of millions of poses (at least
#: 8 joints: 80 key dimensions): the keys' 80 principal axes in 8 bits, measured the fastest of the
#: presets at 2.4M poses at the same recall@1 (``benchmarks/scale.py``, docs/results/scale.md).
#: ``"large-sq8"``: ``IVF{nlist},SQ8``, every key dimension in 8 bits (a quarter of the float32
#: keys' memory), as accurate as ``"large-flat"`` (``IVF{nlist},Flat``, full-precision keys) and
#: faster. 64 probes each, because 32 lost recall@1 at 2.4M poses (0.997).
INDEX_PRESETS: Dict[str, IndexSettings] = {
    "exact": IndexSettings(),
    "large": IndexSettings(factory="PCA80,IVF{nlist},SQ8", nprobe=64),
    "large-sq8": IndexSettings(factory="IVF{nlist},SQ8", nprobe=64),
    "large-flat": IndexSettings(factory="IVF{nlist},Flat", nprobe=64),
}


def _parse_device(device: Union[str, torch.device, None]) -> torch.device:
    try:
        dev = torch.device("cpu" if device is None else device)
    except (RuntimeError, TypeError) as exc:
        raise SettingError(f"device {device!r} is not a torch device ({exc})") from None
    if dev.type not in ("cpu", "cuda"):
        raise SettingError(f"device {device!r}: the FAISS search runs on 'cpu' or 'cuda', not {dev.type!r}")
    return dev


def _faiss_gpus() -> int:
    """GPUs the installed FAISS can use (0 for the faiss-cpu wheel)."""
    if not hasattr(faiss, "StandardGpuResources") or not hasattr(faiss, "index_cpu_to_gpu"):
        return 0
    try:
        return int(faiss.get_num_gpus())
    except (AttributeError, RuntimeError):
        return 0


def _to_gpu(index: "faiss.Index", dev: torch.device, factory: str, nprobe: Optional[int]) -> Tuple["faiss.Index", object]:
    """A GPU copy of ``index`` on ``dev`` and the GPU resources it needs (keep them alive)."""
    gpus = _faiss_gpus()
    if gpus == 0:
        raise FaissGpuError(
            f"device {str(dev)!r} requested, but the installed FAISS (version {faiss.__version__}) has no GPU support "
            "or sees no GPU: install a GPU build (pip install 'nrdf-manifolds[gpu]', i.e. faiss-gpu, in place of "
            "faiss-cpu) or use device='cpu'"
        )
    gpu_id = dev.index or 0
    if gpu_id >= gpus:
        raise FaissGpuError(f"device {str(dev)!r} requested, but FAISS sees {gpus} GPU(s)")
    resources = faiss.StandardGpuResources()
    try:
        gpu_index = faiss.index_cpu_to_gpu(resources, gpu_id, index)
    except RuntimeError as exc:
        raise FaissGpuError(f"FAISS cannot move a {factory!r} index to the GPU ({str(exc).splitlines()[0]})") from None
    if faiss.try_extract_index_ivf(index) is not None:
        faiss.GpuParameterSpace().set_index_parameter(gpu_index, "nprobe", nprobe or 32)
    return gpu_index, resources


def _check_metric(metric: str) -> str:
    if metric not in POSE_NORMS:
        raise InputError(f"unknown metric {metric!r}; expected one of {POSE_NORMS}")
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
        raise InputError(f"`{name}` should be a positive int, got {value!r}")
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
        raise InputError(f"unknown features {kind!r}; expected one of {FEATURES}")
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


def _search_space(index: "faiss.Index") -> Optional[Tuple[list, "faiss.Index"]]:
    """``(transforms, inner index)`` of ``index`` when each transform is a contraction (so
    distances after them bound those before from below), else ``None``."""
    index = faiss.downcast_index(index)
    transforms = []
    if isinstance(index, faiss.IndexPreTransform):
        for i in range(index.chain.size()):
            vt = faiss.downcast_VectorTransform(index.chain.at(i))
            if type(vt).__name__ not in _CONTRACTIONS or (isinstance(vt, faiss.PCAMatrix) and vt.eigen_power != 0):
                return None  # e.g. whitening (PCAW) stretches some directions
            transforms.append(vt)
        index = faiss.downcast_index(index.index)
    return transforms, index


def _dropped_lengths(transforms: list, keys: np.ndarray) -> np.ndarray:
    r"""Per key, the length of its centred part that a lone PCA projection drops (zero for any other
    chain): :math:`\lVert (I - A^\top A)(y - \mu)\rVert`, with FAISS's ``A`` (orthonormal rows) and
    mean :math:`\mu`. Centred, so that the part every key shares does not hide the difference."""
    if len(transforms) == 1 and isinstance(transforms[0], faiss.PCAMatrix) and transforms[0].d_out < transforms[0].d_in:
        vt = transforms[0]
        A = faiss.vector_to_array(vt.A).reshape(vt.d_out, vt.d_in)
        centred = keys - faiss.vector_to_array(vt.mean)[None]
        return np.linalg.norm(centred - (centred @ A.T) @ A, axis=1).astype(np.float32)
    return np.zeros(len(keys), dtype=np.float32)


def bound_terms(index: "faiss.Index", keys: np.ndarray) -> Optional[np.ndarray]:
    r"""Per key, what the pruned re-rank's bound needs: ``(n, 2)`` float32 ``[e, r]``.

    ``keys``: ``(n, d)`` float32 keys as added to ``index``. :math:`e` is the distance between
    the key's transform and its stored code, so that :math:`\lVert T x - \hat y\rVert \ge
    \lVert T x - T y\rVert - e` for any query :math:`x` (triangle inequality; :math:`T` the index's
    transforms, :math:`\hat y` the code FAISS compares with, ``sa_decode(sa_encode(T y))``): zero for
    flat storage, the rounding of a quantiser otherwise. :math:`r` is the length of the key's part
    that a PCA drops, centred: :math:`\lVert (I - A^\top A)(y - \mu)\rVert` (zero without one). ``None`` when the
    index has a transform that is not a contraction or codes it cannot decode: its key distances
    give no bound.
    """
    space = _search_space(index)
    if space is None:
        return None
    transforms, inner = space
    keys = np.ascontiguousarray(keys, dtype=np.float32)
    dropped = _dropped_lengths(transforms, keys)
    if type(inner).__name__ in _EXACT_STORAGE:
        return np.stack([np.zeros(len(keys), dtype=np.float32), dropped], 1)
    x = keys
    for vt in transforms:
        x = vt.apply(x)
    try:
        rec = inner.sa_decode(inner.sa_encode(x))
    except RuntimeError:
        return None
    return np.stack([np.linalg.norm(x - rec, axis=1).astype(np.float32), dropped], 1)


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
        raise InputError(f"k = {k} exceeds the number of database poses ({N})")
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
        settings: Union[None, str, IndexSettings] = None,
        factory: Optional[str] = None,
        nprobe: Optional[int] = None,
        ef_search: Optional[int] = None,
        device: Union[str, torch.device, None] = None,
        build_chunk: int = _FEATURE_CHUNK,
    ) -> None:
        if settings is not None and (factory, nprobe, ef_search) != (None, None, None):
            raise SettingError("give either settings or factory / nprobe / ef_search, not both")
        if isinstance(settings, str):
            settings = IndexSettings.preset(settings)
        elif settings is None:
            settings = IndexSettings(factory="Flat" if factory is None else factory, nprobe=nprobe, ef_search=ef_search)
        elif not isinstance(settings, IndexSettings):
            raise SettingError(f"settings must be an IndexSettings or a preset name, got {type(settings).__name__}")
        build_chunk = check_finite("build_chunk", build_chunk, 1, integer=True)
        self._setup(poses, metric, features, settings, None, device, build_chunk)

    def _setup(
        self,
        poses: torch.Tensor,
        metric: str,
        features: str,
        settings: IndexSettings,
        faiss_index: Optional["faiss.Index"],
        device: Union[str, torch.device, None],
        build_chunk: int = _FEATURE_CHUNK,
        terms: Union[np.ndarray, None, object] = _MEASURE,
    ) -> None:
        """Shared by ``__init__`` and :meth:`load` (which passes the FAISS index it read)."""
        _check_poses(poses, None, "poses")
        self.metric = _check_metric(metric)
        if features not in FEATURES:
            raise InputError(f"unknown features {features!r}; expected one of {FEATURES}")
        self.features = features
        self.device = _parse_device(device)
        self.poses = poses.detach().cpu().contiguous()
        self._settings_ = settings.resolve(len(self.poses))
        self.factory = self._settings_.factory_string(len(self.poses))
        self.nprobe, self.ef_search = self._settings_.nprobe, self._settings_.ef_search
        if faiss_index is None:
            faiss_index, terms = self._build(build_chunk)
        elif terms is _MEASURE:
            terms = self._add_keys(faiss_index, build_chunk, add=False)
        self._index = faiss_index
        # Only qqT key distances bound the pose distance (the raw keys' sign flips break it).
        self._bound = None if terms is None or features != "qqT" else torch.from_numpy(terms)
        self._transforms = (_search_space(self._index) or ([], None))[0]
        self._ivf = faiss.try_extract_index_ivf(self._index)
        if self._ivf is not None:
            self._ivf.nprobe = self.nprobe or 32
        self._hnsw = getattr(faiss.downcast_index(self._index), "hnsw", None)
        self._search_index, self._gpu_resources = self._index, None
        if self.device.type == "cuda":
            self._search_index, self._gpu_resources = _to_gpu(self._index, self.device, self.factory, self.nprobe)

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
        N = len(self.poses)
        dim = {"qqT": 10, "raw": 4}[self.features] * self.K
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
            ivf = faiss.try_extract_index_ivf(index)
            size = self._settings_.train_size
            if size is None:
                size = 64 * ivf.nlist if ivf is not None else 1 << 18
            size = min(size, N)
            if ivf is not None:
                if ivf.nlist > size:
                    raise SettingError(
                        f"factory {self.factory!r} has {ivf.nlist} lists but trains on {size} keys "
                        f"({N} poses, train_size {self._settings_.train_size}): use fewer lists or more poses"
                    )
                ivf.cp.seed = self._settings_.seed
                ivf.cp.max_points_per_centroid = max(ivf.cp.max_points_per_centroid, -(-size // ivf.nlist))
            rows = np.random.default_rng(self._settings_.seed).choice(N, size=size, replace=False) if size < N else None
            sample = self.poses if rows is None else self.poses[torch.from_numpy(np.sort(rows))]
            try:
                index.train(search_keys(sample, self.features).numpy())
            except RuntimeError as exc:
                raise InputError(f"FAISS cannot train factory {self.factory!r}: {str(exc).splitlines()[0]}") from None
            del sample
        return index, self._add_keys(index, build_chunk)

    # ------------------------------------------------------------------ properties
    @property
    def K(self) -> int:
        """Joints per pose."""
        return self.poses.shape[1]

    def __len__(self) -> int:
        return self.poses.shape[0]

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
            f"PoseIndex(N={len(self)}, K={self.K}, metric={self.metric!r}, features={self.features!r}, "
            f"factory={self.factory!r}, device={str(self.device)!r})"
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
        prune: bool = True,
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
            prune: skip the exact distances of candidates the key bound rules out (module
                docstring, ``"l2"`` only): the same result; ``False`` evaluates every candidate
                (to measure the saving).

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
            raise InputError(f"k = {k} exceeds the number of indexed poses ({N})")
        C = min(max(_positive_int(candidates, "candidates"), k), N)
        chunk = _positive_int(chunk, "chunk")
        if exact:
            d, i = exact_search(self.poses, queries, k, metric=metric)
            return (d, i, torch.ones(Q, dtype=torch.bool)) if return_certified else (d, i)
        if self._hnsw is not None:
            self._hnsw.efSearch = max(C, self.ef_search or 0)
        if self.device.type == "cuda" and C > _GPU_MAX_K:
            raise SettingError(f"candidates = {C} exceeds the {_GPU_MAX_K} neighbours a FAISS GPU search returns")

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
            keys = search_keys(q, self.features).numpy()
            key_d, cand = _faiss_search(self._search_index, keys, C)
            cand = torch.from_numpy(cand)
            sl = slice(qs, qs + q.shape[0])
            # L1 and mean are bounded only through L2 <= L1, too loosely to prune (measured slower).
            if prune and self._bound is not None and metric == "l2" and C > _HEAD:
                dropped = torch.from_numpy(_dropped_lengths(self._transforms, keys))
                out_d[sl], out_i[sl] = self._rerank_pruned(q, cand, torch.from_numpy(key_d), dropped, k, metric, slack)
            else:
                for rs in range(0, q.shape[0], rows):
                    c = cand[rs : rs + rows]
                    d = self._distances(q[rs : rs + rows, None].expand(-1, c.shape[1], -1, -1), c, metric)
                    best_d, pos = _smallest(d, k)
                    out_d[qs + rs : qs + rs + c.shape[0]], out_i[qs + rs : qs + rs + c.shape[0]] = best_d, c.gather(1, pos)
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

    def _distances(self, q: torch.Tensor, cand: torch.Tensor, metric: str) -> torch.Tensor:
        """Exact distances between queries ``q`` ``(*S, K, 4)`` and the poses ``cand`` ``(*S,)``
        point to; ``inf`` where FAISS returned no candidate (``-1``)."""
        d = pose_distance(q, self.poses[cand.clamp_min(0)], metric)
        return torch.where(cand >= 0, d, torch.full_like(d, math.inf))

    def _rerank_pruned(
        self, q: torch.Tensor, cand: torch.Tensor, key_d: torch.Tensor, dropped: torch.Tensor, k: int, metric: str, slack: float
    ) -> Tuple[torch.Tensor, torch.Tensor]:
        """The ``k`` nearest of each query's candidates under ``metric`` (``"l2"``, or ``"l1"``,
        which the same bound holds for), evaluating only those the key bound
        (module docstring) cannot rule out: the first ``max(2k, 16)``, then each candidate whose
        lower bound is not above the k-th best distance so far. ``q (Q, K, 4)``, ``cand`` and
        ``key_d`` ``(Q, C)`` as FAISS returned them (ascending key distances), ``dropped (Q,)``
        the length of each query key's part a PCA drops."""
        Q, C = cand.shape
        m = min(C, max(2 * k, _HEAD))
        d = torch.full((Q, C), math.inf, dtype=self.poses.dtype)
        rows = max(1, _PAIR_BUDGET // m)
        for rs in range(0, Q, rows):
            c = cand[rs : rs + rows, :m]
            d[rs : rs + rows, :m] = self._distances(q[rs : rs + rows, None].expand(-1, m, -1, -1), c, metric)
        kth = _smallest(d[:, :m], k)[0][:, -1].double()
        terms = self._bound[cand[:, m:].clamp_min(0)].double()  # (Q, C - m, 2): code error, dropped length
        root = ((key_d[:, m:].double() - slack).clamp_min(0).sqrt() - terms[..., 0]).clamp_min(0)
        # 1e-4: the float32 rounding of the dropped lengths (keys of norm sqrt(K)).
        gap = ((dropped[:, None].double() - terms[..., 1]).abs() - 1e-4).clamp_min(0)
        bound = (root.square() + gap.square()).sqrt() / math.sqrt(2.0)
        # A margin for the float32 rounding of the exact distances the bound is compared with.
        need = (bound <= kth[:, None] * (1 + 1e-5) + 1e-6) & (cand[:, m:] >= 0)
        r, c = need.nonzero(as_tuple=True)
        c = c + m
        for s in range(0, len(r), _PAIR_BUDGET):
            rb, cb = r[s : s + _PAIR_BUDGET], c[s : s + _PAIR_BUDGET]
            d[rb, cb] = self._distances(q[rb], cand[rb, cb], metric)
        best_d, pos = _smallest(d, k)
        return best_d, cand.gather(1, pos)

    # ------------------------------------------------------------------ persistence
    def _file_settings(self) -> Dict[str, np.ndarray]:
        def opt(value: Optional[int]) -> np.ndarray:
            return np.array(-1 if value is None else value, dtype=np.int64)

        st = self._settings_
        return {
            "format": np.array(_FORMAT),
            "version": np.array(_FORMAT_VERSION, dtype=np.int64),
            "metric": np.array(self.metric),
            "features": np.array(self.features),
            "factory": np.array(self.factory),
            "nprobe": opt(st.nprobe),
            "ef_search": opt(st.ef_search),
            "factory_template": np.array(st.factory),
            "nlist": opt(st.nlist),
            "train_size": opt(st.train_size),
            "seed": np.array(st.seed, dtype=np.int64),
            # Empty: the index's key distances give no bound (module docstring).
            "bound_terms": np.zeros((0, 2), np.float32) if self._bound is None else self._bound.numpy(),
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

        It holds the poses, the metric, the features, the :class:`IndexSettings`, the per-pose
        bound terms of the pruned re-rank (format version 3), and the FAISS index as the bytes of ``faiss.write_index`` (via
        ``faiss.serialize_index``; a GPU index is saved from its CPU original), plus a SHA-256
        checksum over all of them, so that a reader never sees a half-written file and
        :meth:`load` detects corruption. Returns the path.
        """
        path = Path(path)
        arrays = self._file_settings()
        arrays["poses"] = self.poses.numpy()
        arrays["faiss"] = faiss.serialize_index(self._index)
        arrays["checksum"] = np.array(self._checksum(arrays))
        with atomic_path(path, suffix=".npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: Union[str, os.PathLike], *, device: Union[str, torch.device, None] = None) -> "PoseIndex":
        """Read an index written by :meth:`save` (format version 3; 2 and 1, written before the
        bound terms and the index settings were saved, load with the bound terms measured again
        and, for 1, the defaults for ``nlist``, ``train_size`` and ``seed``).

        Args:
            path: the ``.npz`` file.
            device: where FAISS searches, as for the constructor (not saved with the index).

        Raises:
            FileNotFoundError: no such file.
            IndexFileError: not an npz archive, missing entries, wrong format or version, a
                checksum mismatch (corruption), or poses inconsistent with the FAISS index.
            FaissGpuError: ``device="cuda"`` without FAISS GPU support.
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
        version = int(arrays["version"])
        if version not in _READABLE_VERSIONS:
            raise fail(f"format version {version} is not supported (expected one of {_READABLE_VERSIONS})")
        v2 = ("factory_template", "nlist", "train_size", "seed")
        if version >= 2 and not set(v2) <= set(arrays):
            raise fail(f"a version {version} file, missing arrays {sorted(set(v2) - set(arrays))}")
        if version >= 3 and "bound_terms" not in arrays:
            raise fail("a version 3 file, missing array 'bound_terms'")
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
        def opt(name: str) -> Optional[int]:
            value = int(arrays[name])
            return None if value < 0 else value

        terms: Union[np.ndarray, None, object] = _MEASURE
        if version >= 3:
            terms = arrays["bound_terms"]
            if terms.dtype != np.float32 or terms.shape not in ((0, 2), (poses.shape[0], 2)) or not bool(np.all(terms >= 0)):
                raise fail(f"bound_terms should be (0, 2) or ({poses.shape[0]}, 2) non-negative float32, got {terms.dtype} {terms.shape}")
            terms = terms.copy() if terms.size else None

        loaded = cls.__new__(cls)
        try:
            if version >= 2:
                settings = IndexSettings(
                    factory=str(arrays["factory_template"]), nlist=opt("nlist"), nprobe=opt("nprobe"),
                    ef_search=opt("ef_search"), train_size=opt("train_size"), seed=int(arrays["seed"]),
                )  # fmt: skip
            else:
                settings = IndexSettings(factory=str(arrays["factory"]), nprobe=opt("nprobe"), ef_search=opt("ef_search"))
            if settings.factory_string(poses.shape[0]) != str(arrays["factory"]):
                raise InputError(f"factory {str(arrays['factory'])!r} does not match its settings {settings}")
            loaded._setup(torch.from_numpy(poses.copy()), str(arrays["metric"]), features, settings, index, device,
                          terms=terms)
        except FaissGpuError:
            raise
        except (PoseError, ValueError) as exc:
            raise fail(f"invalid contents ({exc})") from exc
        return loaded
