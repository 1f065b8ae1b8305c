r"""The pinhole camera of the 2-D keypoint term (paper Eq. 18's :math:`\Pi_K`).

A world point :math:`X` goes to the camera frame by the world-to-camera extrinsics
:math:`E = [R\,|\,t]` (``4 x 4``, last row ``0 0 0 1``) and to pixels by the intrinsics
:math:`K` (``3 x 3``):

.. math::
    X_c = R X + t, \qquad (u, v) = \Big(\frac{(K X_c)_1}{(K X_c)_3}, \frac{(K X_c)_2}{(K X_c)_3}\Big).

The camera looks along its ``+z`` axis (OpenCV's convention): points in front of it have
:math:`z_c > 0`. Pixels are ``(u, v)`` = (column, row) with the origin where the intrinsics put
it (usually the top-left corner of the image).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

import torch

from ...errors import PoseError
from .arrays import observation_array

__all__ = ["PinholeCamera", "MIN_DEPTH"]

#: Camera-frame depth below which a point counts as behind the camera (its projection uses this
#: depth, so values and gradients stay finite while an optimiser brings it back).
MIN_DEPTH = 1e-3


def _matrix(value: Any, shape: tuple, name: str) -> torch.Tensor:
    return observation_array(value, shape, name)


@dataclass(frozen=True)
class PinholeCamera:
    """A pinhole camera: intrinsics ``K (3, 3)`` and world-to-camera extrinsics ``E (4, 4)``.

    Attributes:
        intrinsics: ``(3, 3)`` float64, ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (any
            invertible upper-triangular matrix is accepted).
        extrinsics: ``(4, 4)`` float64, ``[[R, t], [0, 0, 0, 1]]`` with ``R`` a rotation.

    Build with :meth:`of`, which validates both (a singular or non-finite intrinsics matrix, an
    extrinsics whose rotation is not orthonormal or whose last row is not ``0 0 0 1``: a
    :class:`~nrdf_manifolds.errors.PoseError` naming the matrix).
    """

    intrinsics: torch.Tensor
    extrinsics: torch.Tensor

    @classmethod
    def of(cls, intrinsics: Any, extrinsics: Optional[Any] = None) -> PinholeCamera:
        """The camera of ``intrinsics (3, 3)`` and ``extrinsics (4, 4)`` (default: identity,
        the camera at the world origin looking along ``+z``), validated."""
        K = _matrix(intrinsics, (3, 3), "intrinsics")
        if abs(float(torch.linalg.det(K))) < 1e-12 or float(torch.linalg.cond(K)) > 1e12:
            raise PoseError("intrinsics is singular (focal lengths must be non-zero and the last row 0 0 1)")
        if not torch.allclose(K[2], torch.tensor([0.0, 0.0, 1.0], dtype=K.dtype), atol=1e-9):
            raise PoseError(f"intrinsics' last row should be 0 0 1, got {K[2].tolist()}")
        E = torch.eye(4, dtype=torch.float64) if extrinsics is None else _matrix(extrinsics, (4, 4), "extrinsics")
        if not torch.allclose(E[3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=E.dtype), atol=1e-9):
            raise PoseError(f"extrinsics' last row should be 0 0 0 1, got {E[3].tolist()}")
        R = E[:3, :3]
        if not torch.allclose(R @ R.T, torch.eye(3, dtype=R.dtype), atol=1e-5) or float(torch.linalg.det(R)) < 0:
            raise PoseError("extrinsics' upper-left 3x3 block should be a rotation (orthonormal, determinant +1)")
        return cls(K, E)

    @classmethod
    def look_at(
        cls, eye: Any, target: Any, up: Any = (0.0, 1.0, 0.0), *, focal: float = 1000.0, size: tuple = (1920, 1080)
    ) -> PinholeCamera:
        """A camera at ``eye (3,)`` looking at ``target (3,)`` with the world direction ``up`` at
        the top of the image, focal length ``focal`` pixels and the principal point at the
        centre of an image of ``size = (width, height)`` pixels."""
        eye_t, target_t, up_t = (torch.as_tensor(v, dtype=torch.float64).reshape(3) for v in (eye, target, up))
        z = target_t - eye_t
        if float(z.norm()) == 0:
            raise PoseError("look_at: eye and target are the same point")
        z = z / z.norm()
        y = -up_t + (up_t @ z) * z  # image rows grow downwards: y is "down", orthogonal to the view
        if float(y.norm()) < 1e-9:
            raise PoseError("look_at: up is parallel to the viewing direction")
        y = y / y.norm()
        x = torch.linalg.cross(y, z)
        E = torch.eye(4, dtype=torch.float64)
        E[:3, :3] = torch.stack([x, y, z])
        E[:3, 3] = -E[:3, :3] @ eye_t
        K = torch.tensor([[focal, 0.0, size[0] / 2], [0.0, focal, size[1] / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
        return cls.of(K, E)

    @property
    def focal(self) -> float:
        """Mean focal length ``(fx + fy) / 2``, pixels."""
        return float(0.5 * (self.intrinsics[0, 0] + self.intrinsics[1, 1]))

    def to_camera(self, points: torch.Tensor) -> torch.Tensor:
        """``(..., 3)`` world points in the camera frame, ``R X + t``."""
        E = self.extrinsics.to(points)
        return points @ E[:3, :3].T + E[:3, 3]

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """``(..., 2)`` pixel coordinates ``(u, v)`` of ``(..., 3)`` world points (module
        docstring); depths below :data:`MIN_DEPTH` are clamped to it. Differentiable."""
        cam = self.to_camera(points)
        h = cam @ self.intrinsics.to(points).T
        z = h[..., 2:].clamp_min(MIN_DEPTH)
        return h[..., :2] / z

    def ray_point(self, pixel: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """``(..., 3)`` world points at camera depth ``depth (...)`` that project to ``pixel
        (..., 2)``: the inverse of :meth:`project` along the viewing ray."""
        K_inv = torch.linalg.inv(self.intrinsics).to(pixel)
        homog = torch.cat([pixel, torch.ones_like(pixel[..., :1])], dim=-1)
        cam = (homog @ K_inv.T) * depth[..., None]
        E = self.extrinsics.to(pixel)
        return (cam - E[:3, 3]) @ E[:3, :3]  # R^T (X_c - t)
