"""What :func:`~nrdf_manifolds.tasks.fit.fit_motion` returns: a frozen record of the fitted clip."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import torch

from ...data.skeleton import Skeleton

__all__ = ["FitResult"]


@dataclass(frozen=True)
class FitResult:
    """The fitted clip of ``T`` frames.

    Attributes:
        poses: ``(T, K, 4)`` local rotations of the prior's joints (BVH rest-frame convention,
            ``(w, x, y, z)``, ``w >= 0``), in ``joint_names`` order.
        root_rotations: ``(T, 4)`` root rotation ``R`` (``w >= 0``); root_positions: ``(T, 3)``
            root position ``t`` (skeleton units, world frame).
        positions: ``(T, J, 3)`` forward kinematics of every skeleton joint (skeleton units).
        data_values: ``(T,)`` the observation terms' sum per frame at the result.
        prior_values: ``(T,)`` the prior's value (distance or cost); ``None`` without a prior or
            for a VAE (its code is not recoverable from the pose).
        joint_names: the ``K`` pose joints; skeleton: the ``J``-joint tree; prior: its name.
        settings: the :class:`~nrdf_manifolds.tasks.fit.FitSettings` the fit ran with.
        iterations: iterations taken; losses: the loss after each (length ``iterations``).
        seconds: wall time of the solve.
    """

    poses: torch.Tensor
    root_rotations: torch.Tensor
    root_positions: torch.Tensor
    positions: torch.Tensor
    data_values: torch.Tensor
    prior_values: Optional[torch.Tensor]
    joint_names: Tuple[str, ...]
    skeleton: Skeleton
    prior: str
    settings: object
    iterations: int
    losses: Tuple[float, ...]
    seconds: float

    def __post_init__(self) -> None:
        for name in ("poses", "root_rotations", "root_positions", "positions", "data_values", "prior_values"):
            value = getattr(self, name)
            if isinstance(value, torch.Tensor):
                value = value.detach().clone()
                value.requires_grad_(False)
                object.__setattr__(self, name, value)

    @property
    def frames(self) -> int:
        """``T``."""
        return self.poses.shape[0]

    def full_quaternions(self) -> torch.Tensor:
        """``(T, J, 4)`` local rotations of every skeleton joint (identity outside
        :attr:`joint_names`; the root's is :attr:`root_rotations` applied by FK)."""
        return self.skeleton.fill_rotations(self.poses, self.joint_names)
