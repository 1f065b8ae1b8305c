"""Per-joint sphere geometry: projection, exp/log, Prop. 2 and its relation to the gradient."""

from __future__ import annotations

import math

import pytest
import torch

from nrdf_manifolds.math import quaternion as Q
from nrdf_manifolds.math import sphere as S
from nrdf_manifolds.math.distance import joint_distance


def _tangent(x: torch.Tensor, gen: torch.Generator, scale: float = 1.0) -> torch.Tensor:
    return S.project_tangent(x, scale * torch.randn(x.shape, generator=gen, dtype=x.dtype))


def _rotation_within(n: int, max_deg: float, gen: torch.Generator, lo_deg: float = 0.0) -> torch.Tensor:
    """Unit quaternions (w >= 0) whose rotation angle is uniform in [lo_deg, max_deg]."""
    axis = torch.randn(n, 3, generator=gen, dtype=torch.float64)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    angle = torch.deg2rad(lo_deg + (max_deg - lo_deg) * torch.rand(n, 1, generator=gen, dtype=torch.float64))
    return Q.qexp(axis * angle / 2)


def test_projection_is_idempotent_and_orthogonal(gen, dtype):
    x = Q.random_quaternion(50, generator=gen, dtype=dtype)
    u = torch.randn(50, 4, generator=gen, dtype=dtype)
    p = S.project_tangent(x, u)
    torch.testing.assert_close(S.project_tangent(x, p), p)
    assert float(S.dot(x, p).abs().max()) < 1e-6
    torch.testing.assert_close(S.project_tangent(-x, u), p)  # same tangent space at -x


def test_exp_equals_the_papers_lie_form(gen):
    x = Q.random_quaternion(100, generator=gen, dtype=torch.float64)
    u = _tangent(x, gen)
    lie = Q.qmul(x, Q.qexp(Q.qmul(Q.qconj(x), u)))  # Eq. 4: q (x) exp(conj(q) (x) u)
    torch.testing.assert_close(S.sphere_exp(x, u), lie)


def test_log_inverts_exp_inside_the_injectivity_radius(gen):
    x = Q.random_quaternion(200, generator=gen, dtype=torch.float64)
    u = _tangent(x, gen)
    u = u / u.norm(dim=-1, keepdim=True) * torch.rand(200, 1, generator=gen, dtype=torch.float64) * 1.5
    torch.testing.assert_close(S.sphere_log(x, S.sphere_exp(x, u)), u)
    torch.testing.assert_close(S.sphere_log(x, x), torch.zeros_like(x))


def test_log_picks_the_nearer_representative(gen):
    x = Q.random_quaternion(100, generator=gen, dtype=torch.float64)
    y = Q.random_quaternion(100, generator=gen, dtype=torch.float64)
    u = S.sphere_log(x, y)
    torch.testing.assert_close(u, S.sphere_log(x, -y))
    torch.testing.assert_close(u.norm(dim=-1), joint_distance(x, y))
    back = S.sphere_exp(x, u)
    torch.testing.assert_close(S.dot(back, y).abs().squeeze(-1), torch.ones(100, dtype=torch.float64))


def test_retraction_is_first_order_exp(gen):
    x = Q.random_quaternion(20, generator=gen, dtype=torch.float64)
    u = _tangent(x, gen)
    for t in (1e-2, 1e-3):
        gap = (S.sphere_retr(x, t * u) - S.sphere_exp(x, t * u)).norm(dim=-1).max()
        assert float(gap) < 5 * t**3 * float(u.norm(dim=-1).max()) ** 3 + 1e-14


def test_transport_to_identity_matches_the_papers_matrix(gen):
    """Eq. 14: Pi_q(v) = M(q) P(q) v with M's first row zero and rows i = e_i - q_i/(1+q_1) e_1."""
    q = Q.canonicalize(Q.random_quaternion(100, generator=gen, dtype=torch.float64))
    v = torch.randn(100, 4, generator=gen, dtype=torch.float64)
    P = torch.eye(4, dtype=torch.float64) - q[:, :, None] * q[:, None, :]
    M = torch.zeros(100, 4, 4, dtype=torch.float64)
    M[:, 1:, 1:] = torch.eye(3, dtype=torch.float64)
    M[:, 1:, 0] = -q[:, 1:] / (1 + q[:, :1])
    expected = (M @ P @ v[:, :, None])[..., 0]
    got = S.transport_to_identity(q, S.project_tangent(q, v))
    torch.testing.assert_close(got, expected)
    # Eq. 9 as written: P v - (e^T P v)/(1 + q^T e) (q + e)
    Pv = (P @ v[:, :, None])[..., 0]
    e = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    torch.testing.assert_close(got, Pv - Pv[:, :1] / (1 + q[:, :1]) * (q + e))


def test_transport_to_identity_is_an_isometry_into_the_lie_algebra(gen):
    q = Q.canonicalize(Q.random_quaternion(100, generator=gen, dtype=torch.float64))
    u = _tangent(q, gen)
    xi = S.transport_to_identity(q, u)
    assert float(xi[:, 0].abs().max()) < 1e-12
    torch.testing.assert_close(xi.norm(dim=-1), u.norm(dim=-1))


@pytest.mark.parametrize("hemisphere", ["canonical", "w<0", "mixed"])
def test_prop2_is_a_descent_direction_of_gradient_norm(gen, hemisphere):
    x = Q.canonicalize(Q.random_quaternion(2000, generator=gen, dtype=torch.float64))
    if hemisphere == "w<0":
        x = -x
    elif hemisphere == "mixed":
        x = x * torch.where(torch.rand(2000, 1, generator=gen) < 0.5, -1.0, 1.0).to(x)
    g = torch.randn(2000, 4, generator=gen, dtype=torch.float64)
    exact = S.project_tangent(x, g)
    prop2 = S.prop2_direction(x, g)
    assert float(S.dot(x, prop2).abs().max()) < 1e-12  # tangent at x
    torch.testing.assert_close(prop2.norm(dim=-1), exact.norm(dim=-1))
    cosine = S.dot(prop2, exact).squeeze(-1) / exact.norm(dim=-1) ** 2
    assert float(cosine.min()) > 0  # descent direction, also for w < 0 (hemisphere handled)
    # ... but not the gradient: far from the identity it is far from steepest (docs/deviations.md, "Prop. 2 is not the Riemannian gradient").
    assert float(cosine.min()) < 0.3


def test_prop2_step_is_the_papers_lie_form_update(gen):
    x = Q.random_quaternion(100, generator=gen, dtype=torch.float64)
    g = torch.randn(100, 4, generator=gen, dtype=torch.float64)
    t = 0.3
    xc = Q.canonicalize(x)
    # The paper's update from the canonical representative, with the gradient of a
    # sign-invariant function there (g flips sign with the representative).
    g_at_xc = g * Q.hemisphere_sign(x)
    paper = Q.qmul(xc, Q.qexp(-t * S.transport_to_identity(xc, S.project_tangent(xc, g_at_xc))))
    ours = S.sphere_exp(x, -t * S.prop2_direction(x, g))
    torch.testing.assert_close(S.dot(ours, paper).abs().squeeze(-1), torch.ones(100, dtype=torch.float64))


def test_prop2_cosine_degrades_with_the_rotation_angle(gen):
    """The minimum cosines per angle bin of docs/deviations.md, "Prop. 2 is not the Riemannian gradient" (``python -m benchmarks.prop2_vs_exact``)."""
    g = torch.randn(20000, 4, generator=gen, dtype=torch.float64)
    for max_deg, bound in ((30, 0.96), (60, 0.86), (90, 0.70)):
        x = _rotation_within(20000, max_deg, gen)
        exact = S.project_tangent(x, g)
        cos = (S.dot(S.prop2_direction(x, g), exact) / exact.norm(dim=-1, keepdim=True) ** 2).squeeze(-1)
        assert float(cos.min()) > bound
        assert float(cos.min()) < math.cos(math.radians(max_deg / 2)) + 0.01


def test_midpoint_is_halfway(gen):
    x = Q.random_quaternion(100, generator=gen, dtype=torch.float64)
    y = Q.random_quaternion(100, generator=gen, dtype=torch.float64)
    m = S.midpoint(x, y)
    torch.testing.assert_close(joint_distance(m, x), joint_distance(x, y) / 2)
    torch.testing.assert_close(joint_distance(m, y), joint_distance(x, y) / 2)


def test_riemannian_hessian_of_a_linear_function_is_the_weingarten_term(gen):
    # f(x) = <a, x>: Euclidean Hessian 0, so Hess f[u] = -<x, a> u.
    x = Q.random_quaternion(10, generator=gen, dtype=torch.float64)
    a = torch.randn(10, 4, generator=gen, dtype=torch.float64)
    u = _tangent(x, gen)
    torch.testing.assert_close(S.riemannian_hessian(x, a, torch.zeros_like(a), u), -S.dot(x, a) * u)


@pytest.mark.parametrize("fn", ["exp", "log", "prop2", "exact"])
@pytest.mark.parametrize("where", ["identity", "antipode", "w=0", "zero tangent"])
def test_values_and_gradients_are_finite_at_special_points(fn, where, dtype):
    x = {
        "identity": torch.tensor([1.0, 0, 0, 0]),
        "antipode": torch.tensor([-1.0, 0, 0, 0]),
        "w=0": torch.tensor([0.0, 0.0, 0.6, 0.8]),
        "zero tangent": torch.tensor([0.5, 0.5, 0.5, 0.5]),
    }[where].to(dtype)
    other = {"identity": x, "antipode": -x, "w=0": x, "zero tangent": x}[where]
    u = (
        torch.zeros(4, dtype=dtype)
        if where in ("zero tangent", "identity")
        else S.project_tangent(x, torch.tensor([0.1, -0.2, 0.3, 0.4], dtype=dtype))
    )
    x = x.clone().requires_grad_()
    u = u.clone().requires_grad_()
    out = {
        "exp": lambda: S.sphere_exp(x, u),
        "log": lambda: S.sphere_log(x, other),
        "prop2": lambda: S.prop2_direction(x, u),
        "exact": lambda: S.project_tangent(x, u),
    }[fn]()
    assert torch.isfinite(out).all()
    out.sum().backward()
    assert torch.isfinite(x.grad).all()
    if u.grad is not None:
        assert torch.isfinite(u.grad).all()


def test_geodesic_interpolates_at_constant_speed(gen, dtype):
    x = Q.random_quaternion(50, 4, generator=gen, dtype=dtype)
    y = Q.random_quaternion(50, 4, generator=gen, dtype=dtype)
    t = torch.rand(50, 1, 1, generator=gen, dtype=dtype)
    from nrdf_manifolds.math.distance import pose_distance

    atol = 1e-5 if dtype == torch.float32 else 1e-10
    torch.testing.assert_close(S.geodesic(x, y, torch.zeros_like(t)), x, atol=atol, rtol=0)
    ends = S.geodesic(x, y, torch.ones_like(t))
    assert float(pose_distance(ends, y).max()) < 10 * atol
    mid = S.geodesic(x, y, t)
    d = pose_distance(x, y)
    torch.testing.assert_close(pose_distance(mid, y), (1 - t[:, 0, 0]) * d, atol=10 * atol, rtol=0)
    torch.testing.assert_close(pose_distance(x, mid), t[:, 0, 0] * d, atol=10 * atol, rtol=0)
