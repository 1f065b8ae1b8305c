"""The fit's observation terms against closed forms, the camera, and their refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nrdf_manifolds.errors import PoseError
from nrdf_manifolds.tasks.fit import Joints3D, Keypoints2D, PinholeCamera, Rotations, Temporal, gmof
from nrdf_manifolds.tasks.ik.problem import joint_error

K = [[1000.0, 0.0, 960.0], [0.0, 1000.0, 540.0], [0.0, 0.0, 1.0]]


def _rotation_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def test_projection_of_a_point_matches_the_pinhole_formula():
    E = np.eye(4)
    E[:3, :3] = _rotation_y(0.3)
    E[:3, 3] = [0.5, -0.2, 4.0]
    cam = PinholeCamera.of(K, E)
    X = torch.tensor([[0.1, 0.7, 1.2]], dtype=torch.float64)
    Xc = E[:3, :3] @ X[0].numpy() + E[:3, 3]
    expected = [1000 * Xc[0] / Xc[2] + 960, 1000 * Xc[1] / Xc[2] + 540]
    assert torch.allclose(cam.project(X)[0], torch.tensor(expected, dtype=torch.float64), atol=1e-9)
    # and back along the ray, at the point's own depth
    back = cam.ray_point(cam.project(X), torch.tensor([Xc[2]], dtype=torch.float64))
    assert torch.allclose(back, X, atol=1e-9)


def test_look_at_puts_the_target_at_the_principal_point_with_up_at_the_top():
    cam = PinholeCamera.look_at([300.0, 100.0, 400.0], [0.0, 90.0, 0.0], up=[0, 1, 0])
    centre = cam.project(torch.tensor([[0.0, 90.0, 0.0]], dtype=torch.float64))[0]
    above = cam.project(torch.tensor([[0.0, 150.0, 0.0]], dtype=torch.float64))[0]
    assert torch.allclose(centre, torch.tensor([960.0, 540.0], dtype=torch.float64), atol=1e-6)
    assert above[1] < centre[1]  # higher in the world: nearer the top row
    assert float(torch.linalg.det(cam.extrinsics[:3, :3])) == pytest.approx(1.0)


def test_points_behind_the_camera_project_finitely_with_finite_gradients():
    cam = PinholeCamera.of(K)
    X = torch.tensor([[0.3, 0.1, -2.0], [0.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    uv = cam.project(X)
    uv.sum().backward()
    assert torch.isfinite(uv).all() and torch.isfinite(X.grad).all()


@pytest.mark.parametrize(
    "bad, message",
    [
        ([[1000, 0, 960], [0, 0, 540], [0, 0, 1]], "singular"),
        ([[1000, 0, 960], [0, 1000, 540], [0, 0, 2]], "last row"),
        ([[1000, 0, float("nan")], [0, 1000, 540], [0, 0, 1]], "NaN"),
        ([[1000, 0], [0, 1000]], "shape"),
    ],
)
def test_bad_intrinsics_are_refused_naming_the_problem(bad, message):
    with pytest.raises(PoseError, match=message):
        PinholeCamera.of(bad)


def test_bad_extrinsics_are_refused():
    E = np.eye(4)
    E[:3, :3] = -np.eye(3)  # a reflection
    with pytest.raises(PoseError, match="rotation"):
        PinholeCamera.of(K, E)
    E = np.eye(4)
    E[3] = [0, 0, 1, 1]
    with pytest.raises(PoseError, match="last row"):
        PinholeCamera.of(K, E)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gmof_value_and_gradient_match_the_closed_form(dtype):
    sigma = 7.0
    r = torch.tensor([0.0, 1.0, 7.0, 100.0, 1e6], dtype=dtype, requires_grad=True)
    rho = gmof(r * r, sigma)
    expected = sigma**2 * r.detach() ** 2 / (sigma**2 + r.detach() ** 2)
    assert torch.allclose(rho, expected, rtol=1e-6)
    rho.sum().backward()
    # d rho / dr = 2 r sigma^4 / (sigma^2 + r^2)^2
    grad = 2 * r.detach() * sigma**4 / (sigma**2 + r.detach() ** 2) ** 2
    assert torch.allclose(r.grad, grad, rtol=1e-5, atol=1e-12)
    rho = rho.detach()
    assert float(rho[2]) == pytest.approx(sigma**2 / 2)  # r = sigma: half the bound
    assert float(rho[-1]) <= sigma**2  # outliers are bounded


def _keypoint_term(T=2, V=3, sigma=50.0):
    cam = PinholeCamera.of(K)
    pts = torch.tensor([[0.0, 0.0, 5.0], [0.5, 0.2, 5.0], [-0.3, 0.4, 6.0]], dtype=torch.float64).expand(T, V, 3)
    kp = cam.project(pts).clone()
    return cam, pts, kp


def test_keypoint_term_is_the_weighted_gmof_mean_over_the_pixel_scale():
    cam, pts, kp = _keypoint_term()
    shifted = kp.clone()
    shifted[:, 1, 0] += 30.0  # joint 1 off by 30 px
    conf = torch.tensor([[1.0, 0.5, 1.0], [1.0, 0.0, 1.0]], dtype=torch.float64)
    gamma = torch.tensor([1.0, 2.0, 1.0], dtype=torch.float64)
    term = Keypoints2D.of(cam, [0, 1, 2], shifted, conf, gamma, sigma=50.0)
    term = type(term)(**{**term.__dict__, "pixel_scale": 10.0})
    value = term.value(pts)
    rho = 50.0**2 * 30.0**2 / (50.0**2 + 30.0**2)
    assert float(value[0]) == pytest.approx(0.5 * 2 * rho / (1 + 0.5 * 2 + 1) / 100.0, rel=1e-9)
    assert float(value[1]) == pytest.approx(0.0, abs=1e-12)  # the only error has confidence 0
    assert torch.allclose(term.residuals(pts)[:, 1], torch.full((2,), 30.0, dtype=torch.float64), atol=1e-9)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("confidence", 1.5, r"\[0, 1\]"),
        ("confidence", -0.1, r"\[0, 1\]"),
        ("keypoints", float("inf"), "infinite"),
    ],
)
def test_keypoint_term_refuses_bad_values(field, value, message):
    cam, _, kp = _keypoint_term()
    conf = torch.ones(kp.shape[:2], dtype=torch.float64)
    args = {"keypoints": kp.clone(), "confidence": conf.clone()}
    args[field].view(-1)[0] = value
    with pytest.raises(PoseError, match=message):
        Keypoints2D.of(cam, [0, 1, 2], args["keypoints"], args["confidence"])


def test_missing_keypoints_may_be_nan_only_at_zero_confidence():
    cam, pts, kp = _keypoint_term()
    kp = kp.clone()
    kp[0, 2] = float("nan")
    conf = torch.ones(kp.shape[:2], dtype=torch.float64)
    with pytest.raises(PoseError, match="NaN where their confidence is positive"):
        Keypoints2D.of(cam, [0, 1, 2], kp, conf)
    conf[0, 2] = 0
    value = Keypoints2D.of(cam, [0, 1, 2], kp, conf).value(pts)
    assert torch.isfinite(value).all() and float(value.abs().max()) < 1e-9


def test_keypoint_shapes_are_checked():
    cam, _, kp = _keypoint_term()
    with pytest.raises(PoseError, match=r"shape \(N, 3, 2\)"):
        Keypoints2D.of(cam, [0, 1, 2], kp[..., :1], torch.ones(2, 3))
    with pytest.raises(PoseError, match="complex|real"):
        Keypoints2D.of(cam, [0, 1, 2], kp.numpy().astype(complex), torch.ones(2, 3))


def test_joints3d_term_is_ik_data_term_with_weights():
    target = torch.zeros(2, 2, 3, dtype=torch.float64)
    x = torch.zeros(2, 4, 3, dtype=torch.float64)
    x[:, 1, 0] = 3.0
    x[:, 3, 1] = 4.0
    w = torch.tensor([[1.0, 1.0], [1.0, 0.0]], dtype=torch.float64)
    term = Joints3D.of([1, 3], target, w, scale=2.0)
    value = term.value(x)
    eps = 2e-3
    assert float(value[0]) == pytest.approx((math.sqrt(9 + eps**2) + math.sqrt(16 + eps**2)) / 2 / 2.0)
    assert float(value[1]) == pytest.approx(math.sqrt(9 + eps**2) / 2.0)
    assert torch.allclose(value[:1], joint_error(x[:1, [1, 3]], target[:1], 2.0))


def test_rotation_term_is_the_mean_squared_geodesic_distance():
    angle = 0.4  # a rotation by 0.4 rad is a quaternion geodesic distance of 0.2
    q = torch.tensor([[[1.0, 0, 0, 0], [math.cos(angle / 2), math.sin(angle / 2), 0, 0]]], dtype=torch.float64)
    target = torch.tensor([[[1.0, 0, 0, 0], [1.0, 0, 0, 0]]], dtype=torch.float64)
    term = Rotations.of(-target)  # either sign
    assert float(term.value(None, q)[0]) == pytest.approx(0.2**2 / 2, rel=1e-9)
    term = Rotations.of(target, torch.tensor([[0.0, 1.0]]))
    assert float(term.value(None, q)[0]) == pytest.approx(0.2**2, rel=1e-9)
    with pytest.raises(PoseError, match="unit quaternions"):
        Rotations.of(2 * target)


def test_temporal_term_matches_finite_differences():
    x = torch.randn(5, 3, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    term = Temporal(velocity=0.5, acceleration=2.0, scale=3.0)
    vel = sum(float(((x[t + 1] - x[t]) ** 2).sum()) for t in range(4))
    acc = sum(float(((x[t + 1] - 2 * x[t] + x[t - 1]) ** 2).sum()) for t in range(1, 4))
    assert float(term.value(x)) == pytest.approx((0.5 * vel + 2.0 * acc) / (3 * 9.0))
    assert float(term.value(x[:1])) == 0.0
    line = torch.arange(5, dtype=torch.float64)[:, None, None].expand(5, 3, 3)  # constant velocity
    assert float(Temporal(0.0, 1.0).value(line)) == pytest.approx(0.0, abs=1e-12)
