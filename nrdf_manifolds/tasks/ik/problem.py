r"""The fixed inputs of one IK solve (:class:`IKProblem`) and the skeleton helpers they need.

Everything here is set before stage 1 and never changes during a solve: the observation (its
visible rows, repeated once per hypothesis), the skeleton and where the prior's ``K`` joints sit
in it, the skeleton's size ``s`` and the solver's options. The changing part is
:class:`~nrdf_manifolds.tasks.ik.state.IKState`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, List, Optional, Sequence, Tuple

import numpy as np
import torch
from torch import nn

from ...checks import check_array
from ...data.skeleton import Skeleton
from ...errors import PoseError, missing_joints
from ...math.quaternion import identity
from ..generation import initial_poses

__all__ = ["IKProblem", "full_quaternions", "joint_error", "joint_index", "skeleton_scale", "validate_observations"]


def joint_index(skeleton: Skeleton, names: Sequence[str]) -> List[int]:
    """Skeleton rows of the joints ``names`` (in that order).

    Raises:
        PoseError: the skeleton lacks one of them.
    """
    missing = [n for n in names if n not in skeleton.names]
    if missing:
        raise PoseError(f"the skeleton {missing_joints(missing, len(names))}")
    return skeleton.indices(names)


def full_quaternions(poses: torch.Tensor, skeleton: Skeleton, index: List[int]) -> torch.Tensor:
    """``(..., J, 4)`` local rotations of every skeleton joint from the ``(..., K, 4)`` ones of
    the joints at rows ``index``; the other joints (the root among them) keep the identity."""
    full = identity(*poses.shape[:-2], len(skeleton), dtype=poses.dtype, device=poses.device)
    full[..., index, :] = poses  # a fresh tensor: autograd records the copy into it
    return full


def skeleton_scale(skeleton: Skeleton) -> float:
    """The skeleton's size ``s``: mean distance of the joints from the root in the rest pose
    (skeleton units). It normalises the data term, so one prior weight serves body and hand."""
    with torch.no_grad():
        rest = skeleton.forward_kinematics(identity(len(skeleton), dtype=torch.float64))
    root = skeleton.roots[0]
    return float(torch.linalg.vector_norm(rest - rest[root], dim=-1).mean())


#: Largest magnitude of an observed position (skeleton units: cm for the body): beyond any real
#: capture, below where float32 turns the fit's squared errors into inf.
MAX_POSITION = 1e6


def joint_error(x: torch.Tensor, target: torch.Tensor, scale: float, weights: Optional[torch.Tensor] = None) -> torch.Tensor:
    r"""``(B,)`` the smoothed, normalised Eq. 17 of ``(B, V, 3)`` positions ``x`` against ``target``:
    :math:`\frac{1}{s \sum_j w_j}\sum_j w_j \sqrt{\lVert x_j - o_j\rVert^2 + \epsilon^2}`,
    :math:`\epsilon = 10^{-3} s` (differentiable at zero), ``s`` the skeleton's size
    (:func:`skeleton_scale`); ``weights (B, V)`` default all ones (then the plain mean). The data
    term of IK and of :class:`~nrdf_manifolds.tasks.fit.terms.Joints3D`."""
    eps = 1e-3 * scale
    dist = torch.linalg.vector_norm(x - target, dim=-1)  # (B, V)
    err = torch.sqrt(dist * dist + eps * eps)
    if weights is None:
        return err.mean(-1) / scale
    return (weights * err).sum(-1) / weights.sum(-1).clamp_min(1e-12) / scale


def _visible_flags(visible: Any, J: int) -> np.ndarray:
    """``visible`` as a ``(J,)`` numpy bool array with a visible joint, or a :class:`PoseError`."""
    if isinstance(visible, torch.Tensor):
        dtype_ok = visible.dtype == torch.bool
        vis = visible.detach().cpu().numpy() if dtype_ok else None
    else:
        arr = np.asarray(visible)
        dtype_ok = arr.dtype == np.bool_
        vis = arr if dtype_ok else None
    if vis is None:  # None exactly when the dtype is not bool
        got = visible.dtype if hasattr(visible, "dtype") else type(visible).__name__
        raise PoseError(f"visible should be a boolean mask of shape ({J},), got dtype {got}")
    if vis.shape != (J,):
        raise PoseError(f"visible should have shape ({J},) (one flag per skeleton joint), got {vis.shape}")
    if not vis.any():
        raise PoseError("visible marks no joint as visible; at least one joint must be observed")
    return vis


def validate_observations(observed: Any, visible: Any, J: int, names: Sequence[str]) -> Tuple[torch.Tensor, torch.Tensor]:
    """``observed (P, J, 3)`` float32 (invisible rows zeroed) and ``visible (J,)`` bool.

    ``observed`` may be one ``(J, 3)`` observation (then ``P = 1``) or ``(P, J, 3)``; rows of
    invisible joints may hold anything, NaN included.

    Raises:
        PoseError: a bad mask (dtype, shape, nothing visible), a bad shape, or NaN / inf in a
            visible row (named by joint).
    """
    vis = _visible_flags(visible, J)
    if not isinstance(observed, torch.Tensor):
        observed = np.asarray(observed)  # a list with a 400-digit integer becomes an object array, refused below
    check_array("observed", observed, error=PoseError, finite=False)  # real: a complex array's imaginary part would be dropped
    obs = (
        observed.detach().cpu().double() if isinstance(observed, torch.Tensor) else torch.as_tensor(np.asarray(observed, dtype=np.float64))
    )
    if obs.dim() == 2:
        obs = obs[None]
    if obs.dim() != 3 or obs.shape[1:] != (J, 3):
        raise PoseError(
            f"observed should have shape ({J}, 3) (a position for every skeleton joint; rows of "
            f"invisible joints are ignored), got {tuple(observed.shape) if hasattr(observed, 'shape') else type(observed).__name__}"
        )
    vis_t = torch.from_numpy(vis.copy())
    bad = ~torch.isfinite(obs[:, vis_t]).all(-1).all(0)
    if bool(bad.any()):
        which = [names[j] for j, b in zip(np.flatnonzero(vis), bad.tolist()) if b]
        raise PoseError(f"observed has NaN or infinite positions for visible joints {which}")
    check_array("observed positions of the visible joints", obs[:, vis_t], error=PoseError, bound=MAX_POSITION)
    obs = torch.where(vis_t[None, :, None], obs, torch.zeros_like(obs))
    return obs.float(), vis_t


@dataclass
class IKProblem:
    r"""What one solve of ``B = P * H`` hypotheses works on; fixed for the whole solve.

    Attributes:
        model: the NRDF whose ``K`` joints (``model.joint_names``) make the pose; it also gives
            the starting poses (its reference rotations).
        skeleton: the ``J``-joint tree; ``index``: the skeleton rows of the ``K`` pose joints.
        visible: ``(J,)`` bool mask of the observed joints (``V`` of them).
        target: ``(B, V, 3)`` observed positions of the visible joints, skeleton units; row
            ``b`` is observation ``b // H`` (each observation repeated for its ``H`` hypotheses).
        hypotheses: ``H``. max_steps: stage-2 iterations at most.
        stop: the per-hypothesis stop on the visible-joint MPJPE, in skeleton units.
        lr: Adam step of pose and root rotation (radians); the root position's is ``lr * scale``.
        init, init_sigma, init_data: the starting poses,
            :func:`~nrdf_manifolds.tasks.generation.initial_poses`'s ``init``, ``sigma``, ``data``.
        stage1_steps: prior-only steps of stage 1.
        root_rotation: ``(4,)`` root rotation ``(w, x, y, z)`` used when fewer than 3 joints are
            visible; ``None``: identity.
        generator: the random source of the starts (``None``: torch's global one).
        scale: the skeleton's size ``s`` (:func:`skeleton_scale`).
        unit_cm: centimetres per skeleton unit (MPJPE in cm is ``errors * unit_cm``).
    """

    model: nn.Module
    skeleton: Skeleton
    index: List[int]
    visible: torch.Tensor
    target: torch.Tensor
    hypotheses: int
    max_steps: int
    stop: float
    lr: float
    init: str = "reference"
    init_sigma: Optional[float] = 1.0
    init_data: Optional[torch.Tensor] = None
    stage1_steps: int = 30
    root_rotation: Optional[torch.Tensor] = None
    generator: Optional[torch.Generator] = None
    scale: float = 1.0
    unit_cm: float = 1.0

    @property
    def B(self) -> int:
        """Hypotheses in the batch, ``P * H``."""
        return self.target.shape[0]

    @property
    def K(self) -> int:
        """Joints of the pose (the prior's)."""
        return len(self.index)

    @property
    def eps(self) -> float:
        r"""The data term's smoothing :math:`\epsilon = 10^{-3} s` (differentiable at zero)."""
        return 1e-3 * self.scale

    def starting_poses(self) -> torch.Tensor:
        """``(B, K, 4)`` varied starts before stage 1 (float32, BVH convention)."""
        sigma = self.init_sigma if self.init != "uniform" else None
        return initial_poses(self.model, self.B, init=self.init, data=self.init_data, sigma=sigma, generator=self.generator)

    def positions(self, poses: torch.Tensor, root_positions: torch.Tensor, root_rotations: torch.Tensor) -> torch.Tensor:
        """``(B, J, 3)`` forward kinematics of ``(B, K, 4)`` poses with root ``t (B, 3)`` and
        ``R (B, 4)``."""
        return self.skeleton.forward_kinematics(full_quaternions(poses, self.skeleton, self.index), root_positions, root_rotations)

    def data_term(self, visible_positions: torch.Tensor) -> torch.Tensor:
        r"""``(B,)`` smoothed Eq. 17 of ``(B, V, 3)`` visible-joint positions ``x``:
        :math:`\frac{1}{V s}\sum_j \sqrt{\lVert x_j - o_j\rVert^2 + \epsilon^2}`."""
        return joint_error(visible_positions, self.target, self.scale)
