r"""The observation terms of a fit (paper Eq. 16's :math:`\mathcal L_\mathrm{data}`) and the
temporal term.

Every observation term is a frozen dataclass with :meth:`value`, mapping the clip's ``(T, J, 3)``
joint positions (skeleton units, world frame) and ``(T, K, 4)`` poses (the prior's joints, local,
``(w, x, y, z)``) to ``(T,)`` per-frame values; a fit sums them over terms and frames. Each is
normalised to be dimensionless and of order one at an error the size of the skeleton, so one
prior weight serves the body, the hand and any number of observed joints:

* :class:`Keypoints2D`: Eq. 18, the confidence- and joint-weighted Geman-McClure error of the
  reprojected joints, :math:`\sum_i \gamma_i w_i \rho(\lVert \Pi_K(x_i) - \hat J_i\rVert) /
  (\sum_i \gamma_i w_i\, p^2)` with :math:`\rho(r) = \sigma^2 r^2 / (\sigma^2 + r^2)` (pixels²,
  :func:`gmof`) and ``p`` the skeleton's size in pixels;
* :class:`Joints3D`: Eq. 17 as IK uses it (:func:`~nrdf_manifolds.tasks.ik.problem.joint_error`,
  the one copy of that formula), weighted per observation;
* :class:`Rotations`: observed joint rotations (denoising), :math:`\sum_k w_k d_k^2 / \sum_k w_k`
  with :math:`d_k` the geodesic joint distance (Definition 5; radians²).

:class:`Temporal` couples the frames: the mean squared joint-position velocity and acceleration
across frames, divided by the skeleton's size squared (per frame, not per second).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Sequence

import numpy as np
import torch

from ...errors import PoseError
from ...math.distance import joint_distance_squared
from ..ik.problem import joint_error
from .arrays import observation_array
from .camera import PinholeCamera

__all__ = ["Joints3D", "Keypoints2D", "Rotations", "Temporal", "gmof", "observation_array"]


def gmof(residual_squared: torch.Tensor, sigma: float) -> torch.Tensor:
    r"""Geman-McClure robust error :math:`\rho = \sigma^2 r^2 / (\sigma^2 + r^2)` of squared
    residuals ``r^2`` (any shape), in the residual's unit squared.

    Quadratic (:math:`\approx r^2`) for :math:`r \ll \sigma`, bounded by :math:`\sigma^2` for
    outliers; :math:`d\rho/d(r^2) = \sigma^4 / (\sigma^2 + r^2)^2`. Finite with a finite
    gradient everywhere, ``r = 0`` included.
    """
    s2 = float(sigma) ** 2
    return s2 * residual_squared / (s2 + residual_squared)


def _weights(value: Any, shape: Sequence[int], name: str) -> torch.Tensor:
    w = observation_array(value, shape, name)
    if bool(((w < 0) | (w > 1)).any()):
        raise PoseError(f"{name} should lie in [0, 1] (0: not observed), got values in [{float(w.min()):g}, {float(w.max()):g}]")
    return w


def _joint_weights(value: Any, n: int, name: str = "joint_weights") -> torch.Tensor:
    if value is None:
        return torch.ones(n, dtype=torch.float64)
    w = observation_array(value, (n,), name)
    if bool((w < 0).any()):
        raise PoseError(f"{name} should be >= 0")
    return w


def _weighted_mean(values: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``(T,)`` sum(w v) / sum(w) over the last axis; 0 for a frame with no weight."""
    total = weights.sum(-1)
    return (weights * values).sum(-1) / total.clamp_min(1e-12)


@dataclass(frozen=True)
class Keypoints2D:
    r"""2-D keypoints of named joints through a pinhole camera (Eq. 18; module docstring).

    Attributes:
        camera: the :class:`~nrdf_manifolds.tasks.fit.camera.PinholeCamera`.
        index: ``(V,)`` skeleton rows of the observed joints, in the keypoints' order.
        keypoints: ``(T, V, 2)`` pixels ``(u, v)``; entries of zero confidence are ignored.
        confidence: ``(T, V)`` in ``[0, 1]`` (the paper's :math:`w_i`; 0: missing).
        joint_weights: ``(V,)`` >= 0 (the paper's :math:`\gamma_i`).
        sigma: the Geman-McClure scale, pixels.
        pixel_scale: the skeleton's size in pixels (its size ``s`` times the focal length over
            the depth), which makes the term dimensionless; set by the fit from its starting
            root depth.
    """

    camera: PinholeCamera
    index: tuple
    keypoints: torch.Tensor
    confidence: torch.Tensor
    joint_weights: torch.Tensor
    sigma: float = 100.0
    pixel_scale: float = 1.0

    @classmethod
    def of(
        cls, camera: PinholeCamera, index: Sequence[int], keypoints: Any, confidence: Any, joint_weights: Any = None, sigma: float = 100.0
    ) -> Keypoints2D:
        """Validated: shapes ``(T, V, 2)`` / ``(T, V)`` / ``(V,)``, confidence in ``[0, 1]``,
        keypoints finite wherever the confidence is positive (NaN allowed where it is 0)."""
        V = len(index)
        kp = observation_array(keypoints, (None, V, 2), "keypoints", allow_nan=True)
        conf = _weights(confidence, (kp.shape[0], V), "confidence")
        if bool((torch.isnan(kp).any(-1) & (conf > 0)).any()):
            raise PoseError("keypoints are NaN where their confidence is positive (give confidence 0 to missing keypoints)")
        if not np.isfinite(sigma) or sigma <= 0:
            raise PoseError(f"sigma should be a positive number of pixels, got {sigma}")
        return cls(camera, tuple(int(i) for i in index), torch.nan_to_num(kp), conf, _joint_weights(joint_weights, V), float(sigma))

    @property
    def frames(self) -> int:
        """``T``."""
        return self.keypoints.shape[0]

    def residuals(self, positions: torch.Tensor) -> torch.Tensor:
        """``(T, V)`` reprojection errors in pixels of ``(T, J, 3)`` positions."""
        uv = self.camera.project(positions[:, list(self.index)])
        return torch.linalg.vector_norm(uv - self.keypoints.to(uv), dim=-1)

    def value(self, positions: torch.Tensor, poses: Optional[torch.Tensor] = None) -> torch.Tensor:
        """``(T,)`` the normalised Eq. 18 (module docstring)."""
        uv = self.camera.project(positions[:, list(self.index)])
        r2 = ((uv - self.keypoints.to(uv)) ** 2).sum(-1)
        w = (self.confidence * self.joint_weights).to(uv)
        return _weighted_mean(gmof(r2, self.sigma), w) / (self.pixel_scale**2)


@dataclass(frozen=True)
class Joints3D:
    """Observed 3-D joint positions (IK's data term, Eq. 17, smoothed and normalised).

    Attributes:
        index: ``(V,)`` skeleton rows of the observed joints.
        target: ``(T, V, 3)`` positions, skeleton units, world frame.
        weights: ``(T, V)`` in ``[0, 1]`` (0: not observed).
        scale: the skeleton's size ``s`` (:func:`~nrdf_manifolds.tasks.ik.problem.skeleton_scale`).
    """

    index: tuple
    target: torch.Tensor
    weights: torch.Tensor
    scale: float = 1.0

    @classmethod
    def of(cls, index: Sequence[int], target: Any, weights: Any = None, scale: float = 1.0) -> Joints3D:
        """Validated; ``weights`` default all ones."""
        V = len(index)
        tgt = observation_array(target, (None, V, 3), "joints", allow_nan=True)
        w = torch.ones(tgt.shape[:2], dtype=torch.float64) if weights is None else _weights(weights, tuple(tgt.shape[:2]), "joint weights")
        if bool((torch.isnan(tgt).any(-1) & (w > 0)).any()):
            raise PoseError("observed joints are NaN where their weight is positive")
        return cls(tuple(int(i) for i in index), torch.nan_to_num(tgt), w, float(scale))

    @property
    def frames(self) -> int:
        return self.target.shape[0]

    def value(self, positions: torch.Tensor, poses: Optional[torch.Tensor] = None) -> torch.Tensor:
        """``(T,)`` weighted mean of :func:`~nrdf_manifolds.tasks.ik.problem.joint_error`."""
        x = positions[:, list(self.index)]
        return joint_error(x, self.target.to(x), self.scale, self.weights.to(x))


@dataclass(frozen=True)
class Rotations:
    """Observed local rotations of the prior's joints (the denoising observation).

    Attributes:
        target: ``(T, K, 4)`` unit quaternions ``(w, x, y, z)`` (either sign).
        weights: ``(T, K)`` in ``[0, 1]`` (0: not observed, e.g. a dropout).
    """

    target: torch.Tensor
    weights: torch.Tensor

    @classmethod
    def of(cls, target: Any, weights: Any = None) -> Rotations:
        """Validated: unit quaternions where the weight is positive."""
        tgt = observation_array(target, (None, None, 4), "rotations", allow_nan=True)
        w = (
            torch.ones(tgt.shape[:2], dtype=torch.float64)
            if weights is None
            else _weights(weights, tuple(tgt.shape[:2]), "rotation weights")
        )
        norm = torch.linalg.vector_norm(torch.nan_to_num(tgt), dim=-1)
        if bool(((((norm - 1).abs() > 1e-3) | torch.isnan(tgt).any(-1)) & (w > 0)).any()):
            raise PoseError("observed rotations should be unit quaternions (w, x, y, z) wherever their weight is positive")
        tgt = torch.where((w > 0)[..., None], torch.nan_to_num(tgt), torch.tensor([1.0, 0, 0, 0], dtype=tgt.dtype))
        return cls(tgt / torch.linalg.vector_norm(tgt, dim=-1, keepdim=True), w)

    @property
    def frames(self) -> int:
        return self.target.shape[0]

    def value(self, positions: Optional[torch.Tensor], poses: torch.Tensor) -> torch.Tensor:
        """``(T,)`` weighted mean squared geodesic joint distance, radians²."""
        d2 = joint_distance_squared(poses, self.target.to(poses))
        return _weighted_mean(d2, self.weights.to(poses))


@dataclass(frozen=True)
class Temporal:
    r"""Smoothness across frames of ``(T, J, 3)`` joint positions ``x_t``:

    .. math::
        \frac{1}{J s^2}\Big(a \sum_{t} \lVert x_{t+1} - x_t\rVert^2
        + b \sum_t \lVert x_{t+1} - 2 x_t + x_{t-1}\rVert^2\Big),

    summed over frames like the observation terms, so that ``weight * value`` sits beside them.

    Attributes:
        velocity: ``a``; acceleration: ``b`` (their ratio; the fit's ``temporal_weight`` scales
            both).
        scale: the skeleton's size ``s``.
    """

    velocity: float = 0.0
    acceleration: float = 1.0
    scale: float = 1.0

    def value(self, positions: torch.Tensor) -> torch.Tensor:
        """``()`` the penalty (0 for a single frame)."""
        J = positions.shape[-2]
        out = positions.new_zeros(())
        if positions.shape[0] >= 2 and self.velocity:
            out = out + self.velocity * ((positions[1:] - positions[:-1]) ** 2).sum()
        if positions.shape[0] >= 3 and self.acceleration:
            out = out + self.acceleration * ((positions[2:] - 2 * positions[1:-1] + positions[:-2]) ** 2).sum()
        return out / (J * self.scale**2)
