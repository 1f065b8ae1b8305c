r"""Nearest data poses under the geodesic pose distance: a FAISS index with an exact re-rank.

The NRDF label of a noisy pose is its distance to the nearest pose of the data set (Eq. 15 of
the paper). Following the paper (Sec. 4.2), FAISS proposes ``candidates`` poses by a Euclidean
key and the exact geodesic distance re-ranks them. Poses are ``(..., K, 4)`` unit quaternions
``w, x, y, z`` with ``q ~ -q``; the per-joint distance is :math:`d(q, p) = \arccos|\langle q,
p\rangle|` and the pose distance one of the norms of :mod:`nrdf_manifolds.math.distance`:
``"l1"`` (:math:`\sum_j d_j`, the paper's), ``"mean"`` (the official code's) or
``"l2"`` (:math:`\sqrt{\sum_j d_j^2}`, the Riemannian one, the default:
:data:`~nrdf_manifolds.math.choices.DEFAULT_POSE_NORM`), chosen by ``norm=``.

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
with 1000 candidates it gives recall@1 = 1.000 on both, many times the exhaustive search's
throughput on the larger one (the ratio: docs/results/knn.md). It needs no training, its
candidates are the exact nearest keys (which the certificate below needs), and it is as fast as
the alternatives at this size: IVF1024 reaches recall 1.000 only with 64 probes, at the same
speed (0.999 with 16 probes, faster), and HNSW32 (efSearch 1000) stays at 0.964: the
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

Modules: :mod:`.settings` (:class:`IndexSettings`, the presets), :mod:`.keys` (the FAISS keys
and search), :mod:`.exact` (the exhaustive reference search and the input checks), :mod:`.bounds`
(the bound terms of the pruned re-rank and of the certificate), :mod:`.gpu` (moving the search to
a GPU), :mod:`.index` (:class:`PoseIndex`) and :mod:`.index_file` (its ``.npz`` file, format
versions 1-3).
"""

from typing import TYPE_CHECKING

from ..._lazy import lazy

if TYPE_CHECKING:  # imported on first use (nrdf_manifolds/_lazy.py)
    from ...errors import FaissGpuError, IndexFileError
    from .bounds import bound_terms
    from .exact import exact_search
    from .index import PoseIndex
    from .keys import FEATURES, search_keys
    from .settings import INDEX_PRESETS, IndexSettings

__all__ = [
    "FEATURES", "INDEX_PRESETS", "FaissGpuError", "IndexFileError", "IndexSettings", "PoseIndex", "bound_terms", "exact_search",
    "search_keys",
]  # fmt: skip

__getattr__, __dir__ = lazy(__name__, __file__)
