"""The FAISS keys of poses (``"qqT"``, sign-invariant, or ``"raw"``: the package docstring) and the
FAISS search over them."""

from __future__ import annotations

from typing import Tuple

import faiss
import numpy as np
import torch

from ...errors import InputError
from ...math.quaternion import outer_features

__all__ = ["FEATURES", "FEATURE_CHUNK", "faiss_search", "key_dimension", "search_keys"]

FEATURES: Tuple[str, ...] = ("qqT", "raw")
#: Key dimensions per joint.
_PER_JOINT = {"qqT": 10, "raw": 4}
# Rows per block when computing keys: the temporaries stay in cache (as the exact distances'
# pair blocks, exact.py).
FEATURE_CHUNK = 1 << 16


def key_dimension(features: str, K: int) -> int:
    """Dimension of the ``features`` keys of ``K`` joints (0 for an unknown kind)."""
    return _PER_JOINT.get(features, 0) * K


def search_keys(poses: torch.Tensor, kind: str = "qqT") -> torch.Tensor:
    r"""FAISS keys of poses ``(N, K, 4)``: ``(N, 10 K)`` for ``"qqT"``, ``(N, 4 K)`` for ``"raw"``.

    ``"qqT"``: per joint :math:`(q_a q_b \cdot c_{ab})_{a \le b}` with :math:`c_{aa} = 1`,
    :math:`c_{ab} = \sqrt 2`; squared distance between two keys :math:`2\sum_j\sin^2 d_j`
    (package docstring), unchanged by flipping any joint's sign. ``"raw"``: the ``w, x, y, z``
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
    for s in range(0, N, FEATURE_CHUNK):
        q = poses[s : s + FEATURE_CHUNK]
        out[s : s + FEATURE_CHUNK] = outer_features(q).reshape(q.shape[0], -1)
    return out


def faiss_search(index: "faiss.Index", keys: np.ndarray, k: int) -> Tuple[np.ndarray, np.ndarray]:
    """``index.search`` with FAISS's BLAS kernel whenever there are at least 4 queries.

    FAISS picks its BLAS kernel only when ``queries * dim`` reaches
    ``distance_compute_blas_threshold`` (128000 in faiss 1.16), i.e. 640 queries of 200-dim qqT
    keys or 1600 of 80-dim raw ones; below it a scalar kernel runs, measured more than ten times
    slower per query (241k keys, 1 thread, any k), while BLAS is faster from about 4 queries on. The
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
