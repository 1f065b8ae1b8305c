r"""Rigid alignment of a start pose's root on the visible joints (between the IK stages).

The rule (:func:`align_root`), by how many of the visible joints there are:

1. at least 3 visible joints that move rigidly with the root (the root and its children, whose
   positions do not depend on the pose): Kabsch on those only;
2. else at least 3 visible joints: Kabsch on all of them;
3. else: the given root rotation (default identity), and the root position that matches the
   centroids of the posed and the observed visible joints.
"""

from __future__ import annotations

from typing import List, Optional, Tuple

import torch

from ...data.skeleton import Skeleton
from ...math.quaternion import from_matrix, identity, qnormalize, qrotate
from .problem import full_quaternions

__all__ = ["align_root", "kabsch", "rigid_joints"]


def kabsch(points: torch.Tensor, targets: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    r"""Rigid alignment: ``R (B, 3, 3)``, ``t (B, 3)`` minimising
    :math:`\sum_v \lVert R p_v + t - o_v\rVert^2` (proper rotations, ``det R = +1``).

    Args:
        points: ``(B, V, 3)`` points ``p``; targets: ``(V, 3)`` or ``(B, V, 3)`` points ``o``.
    """
    cp = points.mean(-2, keepdim=True)
    cq = targets.mean(-2, keepdim=True)
    cov = (points - cp).transpose(-1, -2) @ (targets - cq).expand_as(points)  # sum_v p_v o_v^T
    U, _, Vh = torch.linalg.svd(cov)
    d = torch.sign(torch.linalg.det(Vh.transpose(-1, -2) @ U.transpose(-1, -2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    D = torch.diag_embed(torch.stack((torch.ones_like(d), torch.ones_like(d), d), -1))
    R = Vh.transpose(-1, -2) @ D @ U.transpose(-1, -2)
    t = cq.squeeze(-2) - (R @ cp.transpose(-1, -2)).squeeze(-1)
    return R, t


def rigid_joints(skeleton: Skeleton) -> torch.Tensor:
    """``(J,)`` bool mask of the joints that move rigidly with the root: the root and its
    children (their positions depend on the root's ``R`` and ``t`` only, never on the pose)."""
    root = skeleton.roots[0]
    rigid = torch.zeros(len(skeleton), dtype=torch.bool)
    rigid[[root, *skeleton.children(root)]] = True
    return rigid


def align_root(
    poses: torch.Tensor,
    skeleton: Skeleton,
    index: List[int],
    visible: torch.Tensor,
    target: torch.Tensor,
    root_rotation: Optional[torch.Tensor] = None,
) -> Tuple[torch.Tensor, torch.Tensor]:
    """Root rotation ``R (B, 4)`` (``(w, x, y, z)``) and position ``t (B, 3)`` placing ``poses``
    on the visible targets.

    Args:
        poses: ``(B, K, 4)`` local rotations of the skeleton rows ``index``.
        visible: ``(J,)`` bool mask of the ``V`` visible joints.
        target: ``(B, V, 3)`` their observed positions (skeleton units).
        root_rotation: ``(4,)`` used in case 3 below; ``None``: identity.

    The rule (module docstring): Kabsch on the visible joints of :func:`rigid_joints` when at
    least 3 of them are visible: the root's frame is then exact whatever the start pose, and a
    start with, say, a bent spine cannot turn the pelvis around (measured: with all visible
    joints instead, about 3% of the occluded-arm hypotheses ended in such a flipped-pelvis local
    minimum). Otherwise Kabsch on all visible joints (at least 3), otherwise ``root_rotation``
    and matched centroids.
    """
    B = poses.shape[0]
    with torch.no_grad():
        rest = skeleton.forward_kinematics(full_quaternions(poses, skeleton, index), torch.zeros(B, 3))[:, visible]  # root at 0
        rigid = rigid_joints(skeleton)[visible]
        use = rigid if int(rigid.sum()) >= 3 else torch.ones_like(rigid)
        if int(use.sum()) >= 3:
            Rm, t = kabsch(rest[:, use].double(), target[:, use].double())
            return from_matrix(Rm).float(), t.float()
        if root_rotation is None:
            R = identity(B)
        else:
            R = qnormalize(root_rotation).expand(B, 4).clone()
        return R, target.mean(1) - qrotate(R[:, None], rest).mean(1)
