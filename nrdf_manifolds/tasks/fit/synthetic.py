"""Observations made from known motion, for trying and measuring fits: random cameras around a
clip and its 2-D keypoints with pixel noise, outliers and missing detections (what a keypoint
detector gives), with exact ground truth.
"""

from __future__ import annotations

import math
from typing import Optional, Tuple

import torch

from .camera import PinholeCamera

__all__ = ["random_camera", "synthetic_keypoints"]


def random_camera(
    positions: torch.Tensor,
    distance: Tuple[float, float],
    *,
    up: Tuple[float, float, float] = (0.0, 1.0, 0.0),
    height: Tuple[float, float] = (-0.1, 0.3),
    focal: float = 1000.0,
    size: Tuple[int, int] = (1920, 1080),
    generator: Optional[torch.Generator] = None,
) -> PinholeCamera:
    """A camera looking at the centre of ``positions (T, J, 3)`` from a uniformly random azimuth
    about ``up``, at a distance uniform in ``distance`` (the positions' units), raised by a
    fraction uniform in ``height`` of that distance, with ``focal`` pixels and an image of
    ``size = (width, height)`` pixels (principal point at its centre)."""
    g = generator
    centre = positions.reshape(-1, 3).double().mean(0)
    up_t = torch.tensor(up, dtype=torch.float64)
    up_t = up_t / up_t.norm()
    side = (
        torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
        if abs(float(up_t[0])) < 0.9
        else torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    )
    a = side - (side @ up_t) * up_t
    a = a / a.norm()
    b = torch.linalg.cross(up_t, a)
    azimuth = 2 * math.pi * float(torch.rand((), generator=g))
    d = distance[0] + (distance[1] - distance[0]) * float(torch.rand((), generator=g))
    h = height[0] + (height[1] - height[0]) * float(torch.rand((), generator=g))
    eye = centre + d * (math.cos(azimuth) * a + math.sin(azimuth) * b) + h * d * up_t
    return PinholeCamera.look_at(eye, centre, up_t, focal=focal, size=size)


def synthetic_keypoints(
    positions: torch.Tensor,
    camera: PinholeCamera,
    *,
    noise_px: float = 5.0,
    outliers: float = 0.1,
    outlier_px: float = 100.0,
    missing: float = 0.1,
    generator: Optional[torch.Generator] = None,
) -> Tuple[torch.Tensor, torch.Tensor]:
    """``keypoints (T, J, 2)`` and ``confidence (T, J)`` of ``positions (T, J, 3)`` seen by
    ``camera``: Gaussian pixel noise of ``noise_px``; a fraction ``outliers`` of the keypoints
    displaced by a uniform direction and a distance uniform in ``[outlier_px / 2, 2 outlier_px]``
    (confidence 0.3 to 0.7, as a detector unsure of them); a fraction ``missing`` of them NaN with
    confidence 0; the rest of confidence 0.8 to 1."""
    g = generator
    uv = camera.project(positions.double())
    T, J = uv.shape[:2]
    kp = uv + noise_px * torch.randn(uv.shape, generator=g, dtype=torch.float64)
    conf = 0.8 + 0.2 * torch.rand(T, J, generator=g, dtype=torch.float64)
    draw = torch.rand(T, J, generator=g, dtype=torch.float64)
    bad = draw < outliers
    gone = (draw >= outliers) & (draw < outliers + missing)
    angle = 2 * math.pi * torch.rand(T, J, generator=g, dtype=torch.float64)
    dist = outlier_px * (0.5 + 1.5 * torch.rand(T, J, generator=g, dtype=torch.float64))
    shift = torch.stack([angle.cos(), angle.sin()], -1) * dist[..., None]
    kp = torch.where(bad[..., None], uv + shift, kp)
    conf = torch.where(bad, 0.3 + 0.4 * torch.rand(T, J, generator=g, dtype=torch.float64), conf)
    kp = torch.where(gone[..., None], torch.full_like(kp, float("nan")), kp)
    conf = torch.where(gone, torch.zeros_like(conf), conf)
    return kp, conf
