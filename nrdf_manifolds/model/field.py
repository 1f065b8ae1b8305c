"""What every distance field of the library has besides its forward pass: the joints it takes,
their selection from a clip or a pose set, its value with its gradient, and the members of the
prior protocol (:class:`~nrdf_manifolds.baselines.PosePrior`'s ``cost``, ``HAS_COST``,
``DENOISES``, ``OPTIMISED_AS``) that the tasks dispatch on.

:class:`JointField` is the one copy of these for :class:`~nrdf_manifolds.model.NRDF` and
:class:`~nrdf_manifolds.model.OfficialNRDF` (the tasks call them on either); a subclass defines
``joint_names``, ``num_joints``, ``_check(poses)`` and ``forward``.
"""

from __future__ import annotations

from typing import ClassVar, Optional, Protocol, Sequence, Tuple

import torch

from ..errors import PoseError, missing_joints

__all__ = ["JointField"]


class _Field(Protocol):
    """What :class:`JointField`'s methods use of the class they are mixed into (module docstring):
    their ``self`` type, so that the mixin declares nothing that would shadow ``nn.Module``'s."""

    FIELD: str

    @property
    def joint_names(self) -> Tuple[str, ...]: ...

    @property
    def num_joints(self) -> int: ...

    def _check(self, poses: torch.Tensor) -> None: ...

    def __call__(self, poses: torch.Tensor) -> torch.Tensor: ...


class JointField:
    """Mixin of the joint interface shared by the library's distance fields (module docstring).

    Attributes:
        FIELD: how errors name the field (``"the model"``).
        HAS_COST, DENOISES, OPTIMISED_AS: the prior protocol's (:class:`~nrdf_manifolds.baselines.PosePrior`):
            a distance field has a cost, its distance; no denoising procedure of its own (it is
            projected: :func:`~nrdf_manifolds.project`); and optimisation tasks (IK, motion
            fitting) project poses onto its zero set by RDFGrad (``"field"``). The protocol's
            ``sample`` is :func:`~nrdf_manifolds.generate` for a field (it needs the projection,
            a later layer than this one).
    """

    FIELD: str = "the model"
    HAS_COST: ClassVar[bool] = True
    DENOISES: ClassVar[bool] = False
    OPTIMISED_AS: ClassVar[Optional[str]] = "field"

    def cost(self: _Field, poses: torch.Tensor) -> torch.Tensor:
        """``(...)`` the field's distances of poses ``(..., K, 4)`` (its forward pass): the prior
        protocol's cost, ``>= 0``, lower = more plausible, differentiable."""
        return self(poses)

    def check_joints(self: _Field, names: Sequence[str], what: str = "input") -> None:
        """Raise :class:`~nrdf_manifolds.errors.PoseError` unless ``names`` are exactly this
        field's joints, in order (the message lists every missing joint)."""
        names = tuple(names)
        if names != tuple(self.joint_names):
            missing = [n for n in self.joint_names if n not in names]
            raise PoseError(
                f"{what} has joints {len(names)} ({', '.join(names[:4])}...) but {self.FIELD} takes "
                f"{self.num_joints} ({', '.join(self.joint_names[:4])}...)"
                + (
                    f"; it {missing_joints(missing, self.num_joints, self.FIELD + chr(39) + 's')}"
                    if missing
                    else "; same joints in another order"
                )
            )

    def select(self: _Field, source) -> torch.Tensor:
        """This field's joints ``(N, K, 4)`` from a :class:`~nrdf_manifolds.data.Motion` or a
        :class:`~nrdf_manifolds.data.PoseSet` (a pose set's re-centring undone), in its order."""
        from ..data.poseset import select_joints

        return select_joints(source, self.joint_names)

    def distance_and_grad(self: _Field, poses: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """``(f (...), Euclidean gradient (..., K, 4))`` of the field at ``poses``."""
        self._check(poses)
        with torch.enable_grad():
            x = poses.detach().requires_grad_(True)
            f = self(x)
            (g,) = torch.autograd.grad(f.sum(), x)
        return f.detach(), g
