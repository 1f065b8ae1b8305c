r"""Joint rotations from joint positions: the rotations a position-based prior (GFPose-A,
:mod:`~nrdf_manifolds.baselines.score`) generates or denoises are fitted to its positions by
:func:`fit_rotations`, root to leaves (Wahba's problem where a joint has several children, the
swing nearest an anchor where it has one, the anchor at leaves).
"""

from __future__ import annotations

from typing import List, Optional, Sequence

import torch

from ..data.skeleton import Skeleton
from ..errors import PoseError
from ..math.quaternion import canonicalize, from_matrix, identity, qconj, qmul, qnormalize, qrotate

__all__ = ["fit_rotations"]


def _swing(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """The minimal rotation ``(..., 4)`` taking directions ``u`` to ``v`` (``(..., 3)``, any length)."""
    u = u / torch.linalg.vector_norm(u, dim=-1, keepdim=True).clamp_min(1e-300)
    v = v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(1e-300)
    w = 1 + (u * v).sum(-1, keepdim=True)
    q = torch.cat([w, torch.linalg.cross(u, v, dim=-1)], dim=-1)
    # Opposite directions: a half turn about any axis perpendicular to u.
    basis = torch.eye(3, dtype=u.dtype, device=u.device)[u.abs().argmin(-1)]
    axis = torch.linalg.cross(u, basis, dim=-1)
    half = torch.cat([torch.zeros_like(w), axis / torch.linalg.vector_norm(axis, dim=-1, keepdim=True)], dim=-1)
    return qnormalize(torch.where(w < 1e-9, half, q))


def _wahba(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    r"""The rotation ``(..., 4)`` minimising :math:`\sum_c |u_c|^2\, |\hat v_c - R \hat u_c|^2`
    for rest offsets ``u (C, 3)`` and bone vectors ``v (..., C, 3)`` (Kabsch by SVD with the
    determinant correction)."""
    vn = v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(1e-300)
    vn = vn * torch.linalg.vector_norm(u, dim=-1, keepdim=True)
    b = vn.transpose(-1, -2) @ u  # (..., 3, 3): sum_c v_c u_c^T
    left, _, right = torch.linalg.svd(b)
    d = torch.sign(torch.linalg.det(left @ right))
    d = torch.where(d == 0, torch.ones_like(d), d)
    diag = torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=-1)
    return from_matrix((left * diag[..., None, :]) @ right)


def fit_rotations(
    skeleton: Skeleton, positions: torch.Tensor, joint_names: Sequence[str], anchor: Optional[torch.Tensor] = None
) -> torch.Tensor:
    r"""Local rotations ``(..., K, 4)`` (unit, ``w >= 0``, BVH convention) of ``joint_names``
    that reproduce joint positions ``positions (..., J, 3)`` of ``skeleton`` (root at the origin,
    every joint outside ``joint_names`` the identity) as closely as the rest offsets allow.

    Root to leaves, each of the joints with a child of non-zero offset gets the rotation that
    best aligns its children's rest offsets :math:`o_c`, turned by its parent's fitted global
    rotation :math:`G_{p}`, with the bone vectors :math:`b_c = \bar G_p (x_c - x_j)`; then
    :math:`G_j = G_p \otimes q_j`:

    * two or more children: :math:`q_j` minimises
      :math:`\sum_c |o_c|^2\, \lvert \hat b_c - q_j \hat o_c \rvert^2` (Wahba's problem, solved
      by Kabsch: SVD with the determinant correction);
    * one child: the bone fixes :math:`q_j` up to a twist about it; the fit is the rotation
      nearest the anchor :math:`a_j` that points the bone, :math:`q_j = \mathrm{swing}(a_j o_c
      \to b_c) \otimes a_j` (with the identity anchor: the minimal, swing rotation);
    * no child (leaves, whose rotation moves no joint): the anchor.

    Args:
        skeleton: the full tree, one root, known offsets.
        positions: ``(..., J, 3)``.
        joint_names: the ``K`` joints to fit (the others are taken as the identity).
        anchor: ``(..., K, 4)`` or ``(K, 4)`` rotations for what the positions leave open
            (default the identity; :class:`~nrdf_manifolds.baselines.score.ScorePrior` passes its re-centring reference, the
            data's mean rotation: BVH rest rotations are far from the data, docs/design.md,
            "Real data sits at the cut locus").

    For positions made by forward kinematics, ``FK(fit_rotations(positions)) == positions``.
    Computed in float64, returned in ``positions``' dtype.
    """
    if not isinstance(positions, torch.Tensor) or positions.dim() < 2 or tuple(positions.shape[-2:]) != (len(skeleton), 3):
        shape = tuple(positions.shape) if isinstance(positions, torch.Tensor) else type(positions).__name__
        raise PoseError(f"`positions` should have shape (..., {len(skeleton)}, 3), got {shape}")
    idx = skeleton.indices(joint_names)
    pos = positions.detach().to(torch.float64)
    batch = pos.shape[:-2]
    dtype, device = torch.float64, pos.device
    ident = identity(*batch, dtype=dtype, device=device)
    anchors = {}
    if anchor is not None:
        a = torch.as_tensor(anchor).detach().to(dtype=dtype, device=device)
        if a.dim() < 2 or tuple(a.shape[-2:]) != (len(idx), 4):
            raise PoseError(f"`anchor` should have shape (..., {len(idx)}, 4), got {tuple(a.shape)}")
        a = qnormalize(a).expand(*batch, len(idx), 4)
        anchors = {j: a[..., k, :] for k, j in enumerate(idx)}
    fitted = set(idx)
    off = torch.tensor(skeleton.offsets, dtype=dtype, device=device)
    local: List[torch.Tensor] = []
    glob: List[torch.Tensor] = []
    for j, p in enumerate(skeleton.parents):
        gp = ident if p < 0 else glob[p]
        q = ident
        if j in fitted:
            kids = [c for c in skeleton.children(j) if float(off[c].norm()) > 0]
            a = anchors.get(j, ident)
            if not kids:
                q = a
            else:
                bones = pos[..., kids, :] - pos[..., j : j + 1, :]
                b = qrotate(qconj(gp)[..., None, :].expand(*batch, len(kids), 4), bones)
                if len(kids) == 1:
                    q = qmul(_swing(qrotate(a, off[kids[0]].expand(*batch, 3)), b[..., 0, :]), a)
                else:
                    q = _wahba(off[kids], b)
        local.append(q)
        glob.append(gp if q is ident else qmul(gp, q))
    return canonicalize(torch.stack([local[j] for j in idx], dim=-2)).to(positions.dtype)
