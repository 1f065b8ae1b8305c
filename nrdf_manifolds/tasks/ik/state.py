r"""The changing part of an IK solve: the ``B`` hypotheses' variables and what each kept at its stop.

:class:`IKState` holds the variables stage 2 optimises (the pose variable, the root rotation
and position), the optimisers that step them, the current iteration's poses and errors, and
:class:`IKRecords`: per hypothesis, the state at the iteration its stop was reached.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import geoopt
import torch

from ...manifolds.product_quaternion import ProductQuaternionExact
from .problem import IKProblem

__all__ = ["IKRecords", "IKState"]


@dataclass
class IKRecords:
    """Per hypothesis, its state at the iteration it stopped (or at ``max_steps``).

    Attributes:
        poses: ``(B, K, 4)`` local rotations (as optimised: not yet renormalised / canonical).
        root_positions: ``(B, 3)`` ``t``; root_rotations: ``(B, 4)`` ``R``, ``(w, x, y, z)``.
        errors: ``(B,)`` visible-joint MPJPE, skeleton units.
        steps: ``(B,)`` stage-2 iteration of the record (``max_steps`` if never stopped).
        reached: ``(B,)`` whether the stop ``errors < stop`` was reached.
        prior_values: ``(B,)`` the prior's value where a strategy keeps it at the stop
            (:meth:`~nrdf_manifolds.tasks.ik.strategies.PriorStrategy.value_at_stop`, the latent code's ``|z|^2``); else unused.
    """

    poses: torch.Tensor
    root_positions: torch.Tensor
    root_rotations: torch.Tensor
    errors: torch.Tensor
    steps: torch.Tensor
    reached: torch.Tensor
    prior_values: torch.Tensor

    @classmethod
    def empty(cls, B: int, K: int, max_steps: int) -> IKRecords:
        """Records of ``B`` hypotheses of ``K`` joints, none stopped yet."""
        return cls(
            poses=torch.empty(B, K, 4),
            root_positions=torch.empty(B, 3),
            root_rotations=torch.empty(B, 4),
            errors=torch.empty(B),
            steps=torch.full((B,), max_steps, dtype=torch.long),
            reached=torch.zeros(B, dtype=torch.bool),
            prior_values=torch.empty(B),
        )


@dataclass
class IKState:
    """Variables, optimisers and records of ``B`` hypotheses during stage 2.

    Attributes:
        variable: the leaf tensor the prior's strategy optimises: the ``(B, K, 4)`` pose (a
            :class:`geoopt.ManifoldParameter` on :class:`ProductQuaternionExact`, or a plain
            tensor for Euclidean Adam), or a ``(B, D)`` latent code.
        root_rotation: ``(B, 1, 4)`` root rotation ``R`` on a one-joint ProductQuaternionExact.
        root_position: ``(B, 3)`` root position ``t`` (Euclidean).
        optimiser: the :class:`geoopt.optim.RiemannianAdam` of the data (and cost) term over
            the three; prior_optimiser: a second one the strategy steps on the prior alone
            (RDFGrad's), or ``None``.
        poses, errors: the current iteration's ``(B, K, 4)`` poses and ``(B,)`` visible-joint
            MPJPE (skeleton units); ``None`` before the first iteration.
        records: :class:`IKRecords`.
    """

    variable: torch.Tensor
    root_rotation: geoopt.ManifoldParameter
    root_position: torch.Tensor
    optimiser: torch.optim.Optimizer
    prior_optimiser: Optional[torch.optim.Optimizer]
    records: IKRecords
    poses: Optional[torch.Tensor] = None
    errors: Optional[torch.Tensor] = None

    @classmethod
    def begin(
        cls,
        problem: IKProblem,
        variable: torch.Tensor,
        variable_lr: float,
        root_rotations: torch.Tensor,
        root_positions: torch.Tensor,
        prior_optimiser: Optional[torch.optim.Optimizer] = None,
    ) -> IKState:
        """The state at the start of stage 2.

        Args:
            variable: the strategy's leaf tensor (see :attr:`variable`), stepped with
                ``variable_lr``.
            root_rotations: ``(B, 4)`` and root_positions: ``(B, 3)``: the aligned roots
                (:func:`~nrdf_manifolds.tasks.ik.alignment.align_root`), copied.
        """
        root_r = geoopt.ManifoldParameter(root_rotations[:, None].clone(), manifold=ProductQuaternionExact(1))
        root_t = root_positions.clone().requires_grad_(True)
        groups = [
            {"params": [variable], "lr": variable_lr},
            {"params": [root_r], "lr": problem.lr},
            {"params": [root_t], "lr": problem.lr * problem.scale},  # positions scale with the skeleton
        ]
        return cls(
            variable=variable,
            root_rotation=root_r,
            root_position=root_t,
            optimiser=geoopt.optim.RiemannianAdam(groups),
            prior_optimiser=prior_optimiser,
            records=IKRecords.empty(problem.B, problem.K, problem.max_steps),
        )

    @property
    def done(self) -> torch.Tensor:
        """``(B,)`` whether each hypothesis has reached its stop."""
        return self.records.reached

    def record(self, mask: torch.Tensor, iteration: int, prior_values: Optional[torch.Tensor] = None) -> None:
        """Keep the current poses, root and errors of the hypotheses in ``mask`` (``(B,)``
        bool) as their result, reached at ``iteration``."""
        rec = self.records
        poses, errors = self.poses, self.errors
        assert poses is not None and errors is not None  # set by the iteration that records (solve._iteration)
        rec.poses[mask] = poses.detach()[mask]
        rec.root_positions[mask] = self.root_position.detach()[mask]
        rec.root_rotations[mask] = self.root_rotation.detach()[mask, 0]
        rec.errors[mask] = errors.detach()[mask]
        rec.steps[mask] = iteration
        if prior_values is not None:
            rec.prior_values[mask] = prior_values[mask]

    def mark_stops(self, stop: float, iteration: int, value_at_stop: Callable[["IKState"], Optional[torch.Tensor]]) -> None:
        """Record the hypotheses whose current error fell below ``stop`` (skeleton units) at
        ``iteration`` for the first time; from then on they are :attr:`done`. ``value_at_stop``
        (a strategy's :meth:`~nrdf_manifolds.tasks.ik.strategies.PriorStrategy.value_at_stop`)
        gives the prior values to keep with them."""
        assert self.errors is not None  # set by the iteration that calls this (solve._iteration)
        newly = (self.errors < stop) & ~self.done
        if bool(newly.any()):
            self.record(newly, iteration, value_at_stop(self))
            self.records.reached |= newly
