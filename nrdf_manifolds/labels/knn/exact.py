"""The exhaustive nearest-pose search (the reference every index is measured against) and the
input checks the index shares with it."""

from __future__ import annotations

import warnings
from typing import Optional, Tuple, cast

import numpy as np
import torch

from ...checks import check_poses as check_pose_batch
from ...errors import InputError
from ...math.choices import DEFAULT_POSE_NORM, PoseNorm
from ...math.distance import POSE_NORMS, pose_distance

__all__ = ["PAIR_BUDGET", "check_norm", "legacy_norm", "check_poses", "exact_search", "positive_int", "smallest"]

# Pose pairs per block of an exact distance evaluation: every (pairs, K, 4) temporary stays near
# 5 MB for K = 20, which bounds memory and measured fastest on 2 cores (the temporaries stay in
# cache; 2^13-2^15 are equal, 2^17 and above several times slower).
PAIR_BUDGET = 1 << 14


def check_norm(norm: str) -> PoseNorm:
    """``norm`` if it is one of :data:`~nrdf_manifolds.math.choices.POSE_NORMS`."""
    if norm not in POSE_NORMS:
        raise InputError(f"unknown norm {norm!r}; expected one of {POSE_NORMS}")
    return cast(PoseNorm, norm)  # POSE_NORMS holds PoseNorm's values, which `in` does not narrow to


def legacy_norm(norm: Optional[str], metric: Optional[str], where: str) -> Optional[str]:
    """``norm``, or ``metric`` (the argument's name before it was ``norm``) with a
    ``DeprecationWarning``; both given and different: :class:`InputError`."""
    if metric is None:
        return norm
    warnings.warn(f"{where}: metric= is now norm=", DeprecationWarning, stacklevel=3)
    if norm is not None and norm != metric:
        raise InputError(f"{where}: norm={norm!r} and metric={metric!r} given; give norm= only")
    return metric


def check_poses(x: torch.Tensor, K: Optional[int], name: str) -> torch.Tensor:
    """A non-empty batch ``(N, K, 4)`` of unit quaternions: :func:`nrdf_manifolds.checks.check_poses`."""
    return check_pose_batch(x, K, name=name, ndim=3, min_count=1)


def positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"`{name}` should be a positive int, got {value!r}")
    return int(value)


def smallest(d: torch.Tensor, k: int) -> Tuple[torch.Tensor, torch.Tensor]:
    """``k`` smallest entries per row of ``d``, ascending, with their column indices."""
    return torch.topk(d, k, dim=1, largest=False, sorted=True)


def exact_search(
    poses: torch.Tensor,
    queries: torch.Tensor,
    k: int = 1,
    *,
    norm: Optional[str] = None,
    chunk: Optional[int] = None,
    metric: Optional[str] = None,
) -> Tuple[torch.Tensor, torch.Tensor]:
    """Exhaustive k-nearest-neighbour search under the exact geodesic pose distance: the reference.

    Args:
        poses: ``(N, K, 4)`` database poses (unit quaternions ``w, x, y, z``, either sign).
        queries: ``(Q, K, 4)`` query poses.
        k: neighbours per query, ``1 <= k <= N``.
        norm: ``"l2"`` (the default, :data:`~nrdf_manifolds.math.choices.DEFAULT_POSE_NORM`), ``"l1"``
            (sum over joints) or ``"mean"``.
        chunk: queries per block (default: enough for about 16k pose pairs per block); the
            database is split into blocks so that each block holds at most
            ``max(chunk, 16384)`` pose pairs, which bounds memory for any ``N``.
        metric: the old name of ``norm`` (deprecated).

    Returns:
        ``(distances (Q, k), indices (Q, k) int64)``, ascending per row. Distances are
        :func:`~nrdf_manifolds.math.pose_distance` in the promoted dtype of the inputs. Ties go
        to either index.
    """
    norm = check_norm(legacy_norm(norm, metric, "exact_search") or DEFAULT_POSE_NORM)
    check_poses(poses, None, "poses")
    check_poses(queries, poses.shape[1], "queries")
    N, Q = poses.shape[0], queries.shape[0]
    k = positive_int(k, "k")
    if k > N:
        raise InputError(f"k = {k} exceeds the number of database poses ({N})")
    poses, queries = poses.detach(), queries.detach().to(poses.device)
    if chunk is None:
        chunk = max(1, PAIR_BUDGET // N)
    chunk = positive_int(chunk, "chunk")
    db_block = max(1, max(chunk, PAIR_BUDGET) // chunk)
    dtype = torch.promote_types(poses.dtype, queries.dtype)
    out_d = torch.empty(Q, k, dtype=dtype, device=poses.device)
    out_i = torch.empty(Q, k, dtype=torch.int64, device=poses.device)
    for qs in range(0, Q, chunk):
        q = queries[qs : qs + chunk, None]
        best_d = torch.empty(q.shape[0], 0, dtype=dtype, device=poses.device)
        best_i = torch.empty(q.shape[0], 0, dtype=torch.int64, device=poses.device)
        for ds in range(0, N, db_block):
            d = pose_distance(q, poses[None, ds : ds + db_block], norm)
            idx = torch.arange(ds, ds + d.shape[1], device=poses.device).expand_as(d)
            d, idx = torch.cat((best_d, d), 1), torch.cat((best_i, idx), 1)
            best_d, pos = smallest(d, min(k, d.shape[1]))
            best_i = idx.gather(1, pos)
        out_d[qs : qs + chunk], out_i[qs : qs + chunk] = best_d, best_i
    return out_d, out_i
