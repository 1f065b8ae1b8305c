"""Joint and pose distances: closed forms, accuracy at both ends, invariances, gradients."""

from __future__ import annotations

import math

import pytest
import torch

from nrdf_manifolds.math import distance as D
from nrdf_manifolds.math import quaternion as Q
from nrdf_manifolds.math import sphere as S


def _at_distance(q: torch.Tensor, d: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    u = S.project_tangent(q, torch.randn(q.shape, generator=gen, dtype=q.dtype))
    return S.sphere_exp(q, u / u.norm(dim=-1, keepdim=True) * d[..., None])


def test_joint_distance_matches_arccos(gen):
    q = Q.random_quaternion(1000, generator=gen, dtype=torch.float64)
    p = Q.random_quaternion(1000, generator=gen, dtype=torch.float64)
    expected = torch.arccos(S.dot(q, p).abs().squeeze(-1))
    torch.testing.assert_close(D.joint_distance(q, p), expected)
    d = D.joint_distance(q, p)
    assert float(d.min()) >= 0 and float(d.max()) <= math.pi / 2


@pytest.mark.parametrize("d", [1e-7, 1e-5, 1e-3, 0.5, math.pi / 2 - 1e-4, math.pi / 2])
def test_joint_distance_is_accurate_at_both_ends(gen, d):
    q = Q.random_quaternion(200, generator=gen, dtype=torch.float64)
    target = torch.full((200,), d, dtype=torch.float64)
    p64 = _at_distance(q, target, gen)
    torch.testing.assert_close(D.joint_distance(q, p64), target, rtol=1e-9, atol=1e-14)
    # float32 against the float64 distance of the same (rounded) inputs: arccos would return 0
    # below ~3e-4 rad; atan2 keeps its digits.
    q32, p32 = q.float(), p64.float()
    reference = D.joint_distance(q32.double(), p32.double())
    got32 = D.joint_distance(q32, p32).double()
    assert float(((got32 - reference).abs() / reference.clamp_min(1e-30)).max()) < 1e-2 or d < 1e-6
    assert float((got32 - reference).abs().max()) < 1e-6


def test_joint_distance_is_symmetric_and_sign_invariant(gen):
    q = Q.random_quaternion(500, generator=gen, dtype=torch.float64)
    p = Q.random_quaternion(500, generator=gen, dtype=torch.float64)
    d = D.joint_distance(q, p)
    for a, b in ((p, q), (-q, p), (q, -p), (-q, -p)):
        torch.testing.assert_close(D.joint_distance(a, b), d)


def test_left_and_right_multiplication_are_isometries(gen):
    """The re-centring q' = conj(r) q leaves every distance unchanged (docs/design.md, "Real data sits at the cut locus")."""
    q = Q.random_quaternion(300, generator=gen, dtype=torch.float64)
    p = Q.random_quaternion(300, generator=gen, dtype=torch.float64)
    r = Q.random_quaternion(300, generator=gen, dtype=torch.float64)
    d = D.joint_distance(q, p)
    torch.testing.assert_close(D.joint_distance(Q.qmul(Q.qconj(r), q), Q.qmul(Q.qconj(r), p)), d)
    torch.testing.assert_close(D.joint_distance(Q.qmul(q, r), Q.qmul(p, r)), d)


def test_joint_distance_is_half_the_rotation_angle(gen):
    q = Q.random_quaternion(300, generator=gen, dtype=torch.float64)
    p = Q.random_quaternion(300, generator=gen, dtype=torch.float64)
    R = Q.to_matrix(q).transpose(-1, -2) @ Q.to_matrix(p)
    angle = torch.arccos(((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1))
    torch.testing.assert_close(D.joint_distance(q, p), angle / 2, atol=1e-6, rtol=0)


def test_squared_distance_equals_square_and_is_smooth_at_zero(gen):
    q = Q.random_quaternion(100, generator=gen, dtype=torch.float64)
    p = Q.random_quaternion(100, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(D.joint_distance_squared(q, p), D.joint_distance(q, p) ** 2)
    x = q[0].clone().requires_grad_()
    hess = torch.autograd.functional.hessian(lambda a: D.joint_distance_squared(a, q[0]), x)
    assert torch.isfinite(hess).all()
    # Along a tangent direction u the second derivative of d^2 is 2 |u|^2.
    u = S.project_tangent(q[0], torch.randn(4, generator=gen, dtype=torch.float64))
    assert float(u @ hess @ u) == pytest.approx(2 * float(u @ u), rel=1e-9)


def test_pose_norms(gen):
    x = Q.random_quaternion(7, 21, generator=gen, dtype=torch.float64)
    y = Q.random_quaternion(7, 21, generator=gen, dtype=torch.float64)
    d = D.joint_distance(x, y)
    torch.testing.assert_close(D.pose_distance(x, y, "l1"), d.sum(-1))
    torch.testing.assert_close(D.pose_distance(x, y, "mean"), d.mean(-1))
    torch.testing.assert_close(D.pose_distance(x, y, "l2"), d.square().sum(-1).sqrt())
    torch.testing.assert_close(D.pose_distance_squared(x, y), d.square().sum(-1))
    with pytest.raises(ValueError, match="unknown pose norm 'l3'"):
        D.pose_distance(x, y, "l3")


@pytest.mark.parametrize("norm", ["l1", "mean", "l2", "squared"])
@pytest.mark.parametrize("where", ["equal", "antipodal", "orthogonal", "w=0"])
def test_distance_gradients_are_finite_at_the_edges(norm, where, dtype):
    x = Q.random_quaternion(5, 4, generator=torch.Generator().manual_seed(0), dtype=dtype)
    if where == "w=0":
        x = torch.cat((torch.zeros_like(x[..., :1]), x[..., 1:]), -1)
        x = x / x.norm(dim=-1, keepdim=True)
    y = {
        "equal": x.clone(),
        "antipodal": -x,
        "orthogonal": Q.qmul(x, torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=dtype)),
        "w=0": x.clone(),
    }[where]
    x = x.clone().requires_grad_()
    y = y.clone().requires_grad_()
    value = D.pose_distance_squared(x, y) if norm == "squared" else D.pose_distance(x, y, norm)
    assert torch.isfinite(value).all()
    value.sum().backward()
    assert torch.isfinite(x.grad).all() and torch.isfinite(y.grad).all()
    if where in ("equal", "antipodal"):
        assert float(value.detach().abs().max()) < 1e-3
    if where == "orthogonal":
        torch.testing.assert_close(D.joint_distance(x, y).detach(), torch.full((5, 4), math.pi / 2, dtype=dtype), atol=1e-3, rtol=0)


# ------------------------------------------------------------------ the exact field's gradient
@pytest.mark.parametrize("norm", ["l2", "l1", "mean"])
def test_pose_distance_gradient_is_the_riemannian_gradient_of_pose_distance(gen, dtype, norm):
    x = Q.random_quaternion(7, 5, generator=gen, dtype=dtype)
    y = Q.random_quaternion(7, 5, generator=gen, dtype=dtype)
    xx = x.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(D.pose_distance(xx, y, norm).sum(), xx)
    atol = 1e-4 if dtype == torch.float32 else 1e-10
    torch.testing.assert_close(D.pose_distance_gradient(x, y, norm), S.project_tangent(x, g), atol=atol, rtol=0)
    # tangent at x, and for L2 of unit norm: the eikonal property of a distance field
    assert float(S.dot(x, D.pose_distance_gradient(x, y, norm)).abs().max()) < atol
    if norm == "l2":
        torch.testing.assert_close(torch.linalg.vector_norm(D.pose_distance_gradient(x, y), dim=(-2, -1)), torch.ones(7, dtype=dtype))


def test_pose_distance_gradient_points_away_from_y_along_the_geodesic(gen):
    x = Q.random_quaternion(20, 6, generator=gen, dtype=torch.float64)
    y = Q.random_quaternion(20, 6, generator=gen, dtype=torch.float64)
    g = D.pose_distance_gradient(x, y)
    d = D.pose_distance(x, y)
    # one step of length d against the gradient lands on y: what RDFGrad's Eq. 8 does on an exact field
    landed = S.sphere_exp(x, -d[:, None, None] * g)
    assert float(D.pose_distance(landed, y).max()) < 1e-9


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_pose_distance_gradient_is_finite_at_the_special_points(gen, dtype):
    x = Q.random_quaternion(4, 3, generator=gen, dtype=dtype)
    identity = Q.identity(4, 3, dtype=dtype)
    w0 = torch.nn.functional.normalize(
        torch.cat((torch.zeros(4, 3, 1, dtype=dtype), torch.randn(4, 3, 3, generator=gen, dtype=dtype)), -1), dim=-1
    )
    for norm in ("l2", "l1", "mean"):
        for a, b in ((x, x), (x, -x), (identity, identity), (identity, w0), (w0, w0), (w0, -w0)):
            g = D.pose_distance_gradient(a, b, norm)
            assert bool(torch.isfinite(g).all())
        # equal poses (any joint sign): the zero subgradient, not rounding noise of unit length
        assert float(D.pose_distance_gradient(x, x, norm).abs().max()) == 0
        assert float(D.pose_distance_gradient(x, -x, norm).abs().max()) == 0
    # the cut locus (d = pi/2 at one joint): a unit-norm, finite direction
    g = D.pose_distance_gradient(identity, w0)
    torch.testing.assert_close(torch.linalg.vector_norm(g, dim=(-2, -1)), torch.ones(4, dtype=dtype))


def test_pose_distance_gradient_rejects_unknown_norms(gen):
    x = Q.random_quaternion(2, 3, generator=gen)
    with pytest.raises(ValueError, match="unknown pose norm"):
        D.pose_distance_gradient(x, x, "chord")
