r"""The lower bounds on the pose distance that FAISS's key distances give (package docstring): the
per-pose terms of the pruned re-rank's bound, the bound itself, and the exactness certificate's.

All of them hold for ``"qqT"`` keys only (the raw keys' sign flips break them)."""

from __future__ import annotations

import math
from typing import Optional, Tuple

import faiss
import numpy as np
import torch

__all__ = [
    "CONTRACTIONS",
    "EXACT_STORAGE",
    "bound_terms",
    "certificate_bound",
    "dropped_lengths",
    "key_slack",
    "pruning_bound",
    "search_space",
]

# FAISS transforms that never lengthen a difference vector (orthonormal rows or columns, or a
# shift), so a key distance after them is a lower bound of the one before.
CONTRACTIONS = ("PCAMatrix", "OPQMatrix", "RandomRotationMatrix", "CenteringTransform")
# Indexes that store keys exactly: their code error is zero.
EXACT_STORAGE = ("IndexFlat", "IndexFlatL2", "IndexIVFFlat", "IndexHNSWFlat")


def key_slack(K: int) -> float:
    """The float32 rounding of a key distance of ``K`` joints (each joint's key has norm 1): of
    order ``K * eps``; subtracted so that the bounds stay true lower bounds."""
    return 8.0 * K * float(np.finfo(np.float32).eps)


def search_space(index: "faiss.Index") -> Optional[Tuple[list, "faiss.Index"]]:
    """``(transforms, inner index)`` of ``index`` when each transform is a contraction (so
    distances after them bound those before from below), else ``None``."""
    index = faiss.downcast_index(index)
    transforms = []
    if isinstance(index, faiss.IndexPreTransform):
        for i in range(index.chain.size()):
            vt = faiss.downcast_VectorTransform(index.chain.at(i))
            if type(vt).__name__ not in CONTRACTIONS or (isinstance(vt, faiss.PCAMatrix) and vt.eigen_power != 0):
                return None  # e.g. whitening (PCAW) stretches some directions
            transforms.append(vt)
        index = faiss.downcast_index(index.index)
    return transforms, index


def dropped_lengths(transforms: list, keys: np.ndarray) -> np.ndarray:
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
    space = search_space(index)
    if space is None:
        return None
    transforms, inner = space
    keys = np.ascontiguousarray(keys, dtype=np.float32)
    dropped = dropped_lengths(transforms, keys)
    if type(inner).__name__ in EXACT_STORAGE:
        return np.stack([np.zeros(len(keys), dtype=np.float32), dropped], 1)
    x = keys
    for vt in transforms:
        x = vt.apply(x)
    try:
        rec = inner.sa_decode(inner.sa_encode(x))
    except RuntimeError:
        return None
    return np.stack([np.linalg.norm(x - rec, axis=1).astype(np.float32), dropped], 1)


def pruning_bound(key_d: torch.Tensor, terms: torch.Tensor, dropped: torch.Tensor, slack: float) -> torch.Tensor:
    r"""Lower bounds ``(Q, C)`` float64 of the L2 pose distances of candidates from their FAISS key
    distances ``key_d (Q, C)``: :math:`\sqrt{((\sqrt{\tilde F} - e)_+^2 + (|r_x - r_y|)^2)/2}`
    (package docstring), with the candidates' :func:`bound_terms` ``terms (Q, C, 2)`` (``e``,
    ``r_y``) and the queries' dropped lengths ``dropped (Q,)`` (``r_x``)."""
    terms = terms.double()
    root = ((key_d.double() - slack).clamp_min(0).sqrt() - terms[..., 0]).clamp_min(0)
    # 1e-4: the float32 rounding of the dropped lengths (keys of norm sqrt(K)).
    gap = ((dropped[:, None].double() - terms[..., 1]).abs() - 1e-4).clamp_min(0)
    return (root.square() + gap.square()).sqrt() / math.sqrt(2.0)


def certificate_bound(last_key_d: torch.Tensor, slack: float, norm: str, K: int) -> torch.Tensor:
    r"""``(Q,)`` float64: the least distance under ``norm`` of any pose outside a flat index's
    candidates, from the last candidate's key distance :math:`F_C`: :math:`\sqrt{F_C/2}`
    (``"l1"``, ``"l2"``), divided by ``K`` for ``"mean"`` (package docstring)."""
    bound = ((last_key_d.double() - slack).clamp_min(0) / 2).sqrt()
    return bound / K if norm == "mean" else bound
