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
    """The re-centring q' = conj(r) q leaves every distance unchanged (DESIGN.md sec. 3a)."""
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
        torch.testing.assert_close(
            D.joint_distance(x, y).detach(), torch.full((5, 4), math.pi / 2, dtype=dtype), atol=1e-3, rtol=0
        )
