r"""A clip in the fit's variables, and back: what a BVH or AMASS motion is as (poses, root
rotation, root position) of a prior's skeleton.

The fit poses the model's skeleton (``model.skeleton``, rooted at its own root, e.g. Bandai's
``Hips``): the root's world rotation :math:`R_t` and position :math:`t_t`, and the local rotations
of the prior's ``K`` joints. A file's skeleton may have joints above that root (Bandai's
``joint_Root``), whose rotations and translations the file applies first: :func:`clip_variables`
folds them into :math:`R_t` and :math:`t_t` (the root's global rotation and world position by the
file's own forward kinematics), so the model's forward kinematics of the result gives the file's
joint positions back.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ...data.bvh import Motion
from ...data.skeleton import Skeleton
from ...errors import PoseError
from ...math.quaternion import canonicalize, qconj, qmul

__all__ = ["ClipVariables", "clip_variables", "local_root_rotation"]


@dataclass(frozen=True)
class ClipVariables:
    """A clip of ``T`` frames in the fit's variables.

    Attributes:
        poses: ``(T, K, 4)`` local rotations of the prior's joints, ``(w, x, y, z)``, ``w >= 0``.
        root_rotations: ``(T, 4)`` world rotation of the skeleton's root joint.
        root_positions: ``(T, 3)`` its world position (the file's units).
        positions: ``(T, J, 3)`` world positions of the skeleton's joints, float64, by the file's
            forward kinematics (per-joint translation channels included).
        skeleton: the ``J``-joint skeleton the fit poses (the model's).
    """

    poses: torch.Tensor
    root_rotations: torch.Tensor
    root_positions: torch.Tensor
    positions: torch.Tensor
    skeleton: Skeleton


def clip_variables(motion: Motion, skeleton: Skeleton, joint_names: tuple) -> ClipVariables:
    """The fit's variables of every frame of ``motion`` for ``skeleton`` (the model's, whose
    joints the file must have) and the prior's ``joint_names``.

    Raises:
        PoseError: the file lacks some of the skeleton's joints (all of them are named).
    """
    names = motion.skeleton.names
    missing = [n for n in skeleton.names if n not in names]
    if missing:
        raise PoseError(f"the clip lacks {len(missing)} of the skeleton's {len(skeleton)} joints: {missing}")
    rows = motion.skeleton.indices(skeleton.names)
    world = motion.positions(dtype=torch.float64)[:, rows]
    quats = motion.quaternions.double()
    root = motion.skeleton.index(skeleton.names[skeleton.roots[0]])
    R = quats[:, root]
    for a in motion.skeleton.ancestors(root):  # nearest first: G = q_a1 ... q_parent q_root
        R = qmul(quats[:, a], R)
    poses = quats[:, motion.skeleton.indices(joint_names)]
    return ClipVariables(
        poses=canonicalize(poses.float()),
        root_rotations=canonicalize(R.float()),
        root_positions=world[:, skeleton.roots[0]].float(),
        positions=world,
        skeleton=skeleton,
    )


def local_root_rotation(motion: Motion, root_name: str, root_rotations: torch.Tensor) -> torch.Tensor:
    """``(T, 4)`` the local rotation of ``root_name`` in ``motion``'s file that gives it the world
    rotations ``root_rotations (T, 4)`` under the file's joints above it (the inverse of
    :func:`clip_variables`' folding)."""
    j = motion.skeleton.index(root_name)
    quats = motion.quaternions.double()
    above = torch.zeros_like(root_rotations, dtype=torch.float64)
    above[:, 0] = 1
    for a in reversed(motion.skeleton.ancestors(j)):
        above = qmul(above, quats[:, a])
    return canonicalize(qmul(qconj(above), root_rotations.double()).float())
