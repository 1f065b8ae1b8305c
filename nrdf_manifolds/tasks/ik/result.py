"""What :func:`~nrdf_manifolds.tasks.ik.solve_ik` returns for one observation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import torch

from ...data.skeleton import Skeleton
from ...optim.settings import ProjectionSettings
from .problem import full_quaternions, joint_index

__all__ = ["IKResult"]


@dataclass(frozen=True, eq=False)
class IKResult:
    """Hypotheses of :func:`solve_ik` for one observation (frozen: built once).

    Attributes:
        poses: ``(H, K, 4)`` local rotations of the model's joints (BVH rest-frame convention,
            ``(w, x, y, z)`` with ``w >= 0``), in ``joint_names`` order.
        root_positions: ``(H, 3)`` root position ``t`` (skeleton units).
        root_rotations: ``(H, 4)`` root rotation ``R`` (``(w, x, y, z)``, ``w >= 0``), applied
            about the root.
        positions: ``(H, J, 3)`` forward kinematics of every skeleton joint (skeleton units).
        mpjpe_cm: ``(H,)`` mean error over the visible joints, cm.
        converged: ``(H,)`` whether ``mpjpe_cm < stop_mpjpe_cm`` was reached.
        steps: ``(H,)`` stage-2 steps until the stop (``max_steps`` if not reached).
        prior_values: ``(H,)`` the prior's value at the result (NRDF distance, cost, or
            ``|z|^2``); ``None`` without a prior.
        joint_names: the ``K`` pose joints; skeleton: the ``J``-joint tree; prior: its name.
        seconds: wall time of the solve (for a batch: the batch's time divided by its size).
        settings: the projection settings of an RDFGrad prior (``None`` for other priors).
    """

    poses: torch.Tensor
    root_positions: torch.Tensor
    root_rotations: torch.Tensor
    positions: torch.Tensor
    mpjpe_cm: torch.Tensor
    converged: torch.Tensor
    steps: torch.Tensor
    prior_values: Optional[torch.Tensor]
    joint_names: Tuple[str, ...]
    skeleton: Skeleton
    prior: str
    stop_mpjpe_cm: float
    seconds: float
    settings: Optional[ProjectionSettings] = None

    def full_quaternions(self) -> torch.Tensor:
        """``(H, J, 4)`` local rotations of every skeleton joint (identity for the joints not in
        :attr:`joint_names`), for :meth:`Skeleton.forward_kinematics` with the root fields."""
        return full_quaternions(self.poses, self.skeleton, joint_index(self.skeleton, self.joint_names))
