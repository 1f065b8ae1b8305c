"""Quaternion core: algebra, exp/log, matrices, sampling and the two scalar kernels."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from nrdf_manifolds.math import quaternion as Q

# ---------------------------------------------------------------- hypothesis strategies
_coord = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
_raw4 = st.tuples(_coord, _coord, _coord, _coord).filter(lambda t: sum(c * c for c in t) > 1e-2)


def _unit(t) -> torch.Tensor:
    q = torch.tensor(t, dtype=torch.float64)
    return q / q.norm()


unit_quaternions = _raw4.map(_unit)
#: Pure quaternion vector parts with |v| < pi (the injectivity radius of qexp on S^3).
small_vectors = st.tuples(_coord, _coord, _coord).map(lambda t: torch.tensor(t, dtype=torch.float64) * 1.7)


@settings(max_examples=200, deadline=None)
@given(unit_quaternions, unit_quaternions, unit_quaternions)
def test_product_is_associative(a, b, c):
    torch.testing.assert_close(Q.qmul(Q.qmul(a, b), c), Q.qmul(a, Q.qmul(b, c)), atol=1e-12, rtol=0)


@settings(max_examples=200, deadline=None)
@given(unit_quaternions, unit_quaternions)
def test_product_preserves_norm_and_conjugate_inverts(a, b):
    assert abs(float(Q.qmul(a, b).norm()) - 1) < 1e-12
    torch.testing.assert_close(Q.qmul(a, Q.qconj(a)), torch.tensor(Q.IDENTITY, dtype=torch.float64))
    torch.testing.assert_close(Q.qconj(Q.qmul(a, b)), Q.qmul(Q.qconj(b), Q.qconj(a)))


@settings(max_examples=200, deadline=None)
@given(small_vectors)
def test_log_inverts_exp(v):
    torch.testing.assert_close(Q.qlog(Q.qexp(v))[1:], v, atol=1e-9, rtol=0)


@settings(max_examples=200, deadline=None)
@given(unit_quaternions)
def test_exp_inverts_log(q):
    torch.testing.assert_close(Q.qexp(Q.qlog(q)), q, atol=1e-12, rtol=0)


@pytest.mark.parametrize("tiny", [0.0, 7e-161, 1e-200, 5e-324, 1e-150, 1e-8])
def test_log_next_to_minus_one_keeps_the_axis(tiny):
    """A case hypothesis found: at w = -1 with a vector part too small to square, the log must
    still point along it (length pi), and exp must give the quaternion back."""
    q = torch.tensor([-1.0, 0.0, 0.0, tiny], dtype=torch.float64)
    q = q / torch.linalg.vector_norm(q)
    log = Q.qlog(q)
    assert bool(torch.isfinite(log).all())
    torch.testing.assert_close(torch.linalg.vector_norm(log), torch.tensor(math.pi, dtype=torch.float64), atol=1e-7, rtol=0)
    torch.testing.assert_close(Q.qexp(log), q, atol=1e-12, rtol=0)
    if tiny > 0:
        assert float(log[3]) > 3.14


@settings(max_examples=200, deadline=None)
@given(unit_quaternions, unit_quaternions)
def test_matrix_round_trip_and_homomorphism(a, b):
    back = Q.from_matrix(Q.to_matrix(a))
    assert float(back[0]) >= 0
    # Same rotation: equal up to sign (at w = 0 both signs are canonical).
    assert abs(abs(float((back * a).sum())) - 1) < 1e-12
    if abs(float(a[0])) > 1e-6:
        torch.testing.assert_close(back, Q.canonicalize(a), atol=1e-12, rtol=0)
    torch.testing.assert_close(Q.to_matrix(Q.qmul(a, b)), Q.to_matrix(a) @ Q.to_matrix(b))
    torch.testing.assert_close(Q.to_matrix(-a), Q.to_matrix(a))


@settings(max_examples=100, deadline=None)
@given(unit_quaternions, st.tuples(_coord, _coord, _coord))
def test_rotate_matches_matrix_and_scipy(q, v):
    v = torch.tensor(v, dtype=torch.float64)
    rotated = Q.qrotate(q, v)
    torch.testing.assert_close(rotated, Q.to_matrix(q) @ v)
    # scipy stores (x, y, z, w): an independent implementation of the same convention.
    ref = Rotation.from_quat(np.roll(q.numpy(), -1)).apply(v.numpy())
    np.testing.assert_allclose(rotated.numpy(), ref, atol=1e-12)


def test_from_matrix_is_accurate_at_half_turns():
    # 180 degree turns have w = 0: the trace-based formula alone divides by ~0 there.
    axes = torch.tensor([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -2, 3]], dtype=torch.float64)
    axes = axes / axes.norm(dim=-1, keepdim=True)
    q = torch.cat((torch.zeros(5, 1, dtype=torch.float64), axes), dim=-1)
    back = Q.from_matrix(Q.to_matrix(q))
    assert (Q.qmul(Q.qconj(back), q)[..., 0].abs() - 1).abs().max() < 1e-12
    assert bool((back[..., 0] >= 0).all())


def test_from_matrix_rejects_wrong_shape():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        Q.from_matrix(torch.eye(4))


def test_qexp_rejects_wrong_shape():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        Q.qexp(torch.zeros(5))


def test_canonicalize_picks_w_nonnegative_same_rotation(gen):
    q = Q.random_quaternion(1000, generator=gen, dtype=torch.float64)
    c = Q.canonicalize(q)
    assert bool((c[..., 0] >= 0).all())
    torch.testing.assert_close(Q.to_matrix(c), Q.to_matrix(q))
    on_equator = torch.tensor([0.0, 0.6, 0.0, -0.8])
    torch.testing.assert_close(Q.canonicalize(on_equator), on_equator)


def test_qnormalize_maps_zero_to_identity_without_nan():
    z = torch.zeros(2, 4, requires_grad=True)
    out = Q.qnormalize(z)
    torch.testing.assert_close(out, Q.identity(2))
    out.sum().backward()
    assert torch.isfinite(z.grad).all()


def test_qlog_at_minus_one_is_a_valid_logarithm():
    minus_one = torch.tensor([-1.0, 0, 0, 0], dtype=torch.float64, requires_grad=True)
    log = Q.qlog(minus_one)
    assert abs(float(log.detach()[1:].norm()) - math.pi) < 1e-12
    torch.testing.assert_close(Q.qexp(log.detach()), minus_one.detach())
    log.sum().backward()
    assert torch.isfinite(minus_one.grad).all()


@pytest.mark.parametrize("where", ["identity", "w=0", "near identity"])
def test_exp_log_gradients_are_finite(where, dtype):
    q = (
        {
            "identity": torch.tensor([1.0, 0, 0, 0]),
            "w=0": torch.tensor([0.0, 0.6, 0.0, 0.8]),
            "near identity": Q.qexp(torch.tensor([1e-5, -2e-5, 0.0])),
        }[where]
        .to(dtype)
        .requires_grad_()
    )
    Q.qlog(q).sum().backward()
    assert torch.isfinite(q.grad).all()
    v = torch.zeros(3, dtype=dtype, requires_grad=True)
    Q.qexp(v).sum().backward()
    torch.testing.assert_close(v.grad, torch.ones(3, dtype=dtype))  # d/dv (cos|v|, sinc|v| v) at 0


def test_qlog_jacobian_at_identity_is_the_identity_map():
    q = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    jac = torch.autograd.functional.jacobian(Q.qlog, q)
    expected = torch.zeros(4, 4, dtype=torch.float64)
    expected[1:, 1:] = torch.eye(3, dtype=torch.float64)
    expected[1:, 0] = 0
    torch.testing.assert_close(jac[1:, 1:], expected[1:, 1:])


@pytest.mark.parametrize("theta", [0.0, 1e-6, 1e-3, 0.009, 0.011, 0.5, 2.0, 3.1])
def test_cos_sinc_matches_closed_form_on_both_sides_of_the_series(theta):
    t2 = torch.tensor(theta * theta, dtype=torch.float64)
    cos, sinc = Q.cos_sinc(t2)
    assert abs(float(cos) - math.cos(theta)) < 1e-15
    assert abs(float(sinc) - (math.sin(theta) / theta if theta else 1.0)) < 1e-15


@pytest.mark.parametrize("s, c", [(0.0, 1.0), (1e-9, 1.0), (1e-4, 0.99), (2e-3, 1.0), (0.6, 0.8), (1.0, 0.0), (0.3, -0.9)])
def test_atan2_ratio_matches_closed_form(s, c):
    value = float(Q.atan2_ratio(torch.tensor(s * s, dtype=torch.float64), torch.tensor(c, dtype=torch.float64)))
    expected = math.atan2(s, c) / s if s else 1 / c
    assert value == pytest.approx(expected, rel=1e-12)


def test_scalar_kernels_are_twice_differentiable_at_zero():
    t2 = torch.tensor([0.0, 1e-12, 0.25], dtype=torch.float64, requires_grad=True)
    c = torch.tensor([1.0, 0.9, 0.7], dtype=torch.float64, requires_grad=True)
    torch.autograd.gradcheck(lambda a: torch.stack(Q.cos_sinc(a)), (t2,))
    torch.autograd.gradgradcheck(lambda a: torch.stack(Q.cos_sinc(a)), (t2,))
    torch.autograd.gradcheck(Q.atan2_ratio, (t2, c))
    torch.autograd.gradgradcheck(Q.atan2_ratio, (t2, c))


def _even_series_derivative(t: float, k: int, odd_factorial: bool) -> float:
    """k-th derivative in t = theta^2 of cos(theta) (sum (-t)^n / (2n)!) or sinc (/(2n+1)!)."""
    return sum(
        (-1) ** n / math.factorial(2 * n + odd_factorial) * math.factorial(n) / math.factorial(n - k) * t ** (n - k) for n in range(k, 40)
    )


@pytest.mark.parametrize("dtype, rtol", [(torch.float64, 1e-8), (torch.float32, 1e-3)])
def test_cos_sinc_second_derivatives_are_accurate_on_both_sides_of_the_series_switch(dtype, rtol):
    """The closed forms' second derivatives cancel like eps / theta^4 near 0: the series must take
    over while they are still accurate (under the former float64 switch at 1e-7 the error at
    theta^2 = 1e-6 was 0.4%)."""
    switch = Q._COS_SINC_SERIES_BELOW[dtype]
    for t in (1e-12, 1e-6, switch / 2, switch * 0.999, switch * 1.001, 2 * switch, 0.7):
        for k, odd in ((0, False), (1, True)):
            x = torch.tensor(t, dtype=dtype, requires_grad=True)
            value = Q.cos_sinc(x)[k]
            (d1,) = torch.autograd.grad(value, x, create_graph=True)
            (d2,) = torch.autograd.grad(d1, x)
            eps = torch.finfo(dtype).eps
            assert abs(float(value.detach()) - _even_series_derivative(t, 0, odd)) < 4 * eps
            assert float(d1.detach()) == pytest.approx(_even_series_derivative(t, 1, odd), rel=max(rtol / 100, 10 * eps))
            assert float(d2) == pytest.approx(_even_series_derivative(t, 2, odd), rel=rtol), (t, k)


def test_random_quaternion_is_uniform(gen):
    q = Q.random_quaternion(200_000, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(200_000, dtype=torch.float64))
    # Haar measure on S^3: zero mean and second moment I/4.
    assert float(q.mean(0).abs().max()) < 0.01
    torch.testing.assert_close(q.T @ q / q.shape[0], torch.eye(4, dtype=torch.float64) / 4, atol=0.005, rtol=0)
    # The rotation angle 2*arccos|w| has density (1 - cos a)/pi on [0, pi]: mean pi/2 + 2/pi.
    angle = 2 * torch.arccos(q[:, 0].abs().clamp(max=1))
    assert float(angle.mean()) == pytest.approx(math.pi / 2 + 2 / math.pi, abs=0.01)


def test_random_quaternion_is_reproducible_and_shaped():
    a = Q.random_quaternion(3, 5, generator=torch.Generator().manual_seed(3))
    b = Q.random_quaternion(3, 5, generator=torch.Generator().manual_seed(3))
    assert a.shape == (3, 5, 4) and a.dtype == torch.float32
    torch.testing.assert_close(a, b)


def test_batched_equals_per_item(gen):
    a = Q.random_quaternion(4, 6, generator=gen, dtype=torch.float64)
    b = Q.random_quaternion(6, generator=gen, dtype=torch.float64)  # broadcast over the batch
    batched = Q.qmul(a, b)
    for i in range(4):
        for j in range(6):
            torch.testing.assert_close(batched[i, j], Q.qmul(a[i, j], b[j]))


# ---------------------------------------------------------------- axis-angle (SMPL / AMASS rotation vectors)
def _axis_angle_closed_form(angle, axis, dtype):
    axis = torch.tensor(axis, dtype=torch.float64)
    axis = axis / axis.norm()
    q = torch.cat((torch.tensor([math.cos(angle / 2)], dtype=torch.float64), math.sin(angle / 2) * axis))
    return q.to(dtype), (angle * axis).to(dtype)


@pytest.mark.parametrize(
    "angle", [0.0, 1e-8, 1e-4, math.pi / 2, 2.0, math.pi - 1e-6, math.pi], ids=["0", "1e-8", "1e-4", "pi/2", "2", "pi-1e-6", "pi"]
)
@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 0, -1), (1, 2, -3)], ids=["x", "-z", "oblique"])
def test_axis_angle_matches_the_closed_form(angle, axis, dtype):
    q, v = _axis_angle_closed_form(angle, axis, dtype)
    got = Q.from_axis_angle(v)
    assert got.dtype == dtype
    torch.testing.assert_close(got, q, atol=1e-7 if dtype == torch.float32 else 1e-15, rtol=0)
    back = Q.to_axis_angle(q)
    if angle == math.pi and dtype == torch.float32:
        # float32 cos(pi / 2) is -4e-8: the other representative, -v, of the same half turn.
        back = back * torch.sign((back * v).sum())
    # relative accuracy at small angles: the series keeps every digit of 1e-8
    scale = angle if angle > 0 else 1.0
    torch.testing.assert_close(back / scale, v / scale, atol=2e-7 if dtype == torch.float32 else 1e-12, rtol=0)


def test_axis_angle_agrees_with_scipy_rotvec(gen):
    v = torch.randn(500, 3, generator=gen, dtype=torch.float64) * 1.5
    q = Q.from_axis_angle(v)
    xyzw = Rotation.from_rotvec(v.numpy()).as_quat()
    torch.testing.assert_close(Q.canonicalize(q), Q.canonicalize(torch.from_numpy(xyzw[:, [3, 0, 1, 2]])), atol=1e-12, rtol=0)
    torch.testing.assert_close(Q.to_axis_angle(q), torch.from_numpy(Rotation.from_quat(xyzw).as_rotvec()), atol=1e-10, rtol=0)


@settings(max_examples=200, deadline=None)
@given(unit_quaternions)
def test_axis_angle_round_trips(q):
    v = Q.to_axis_angle(q)
    assert float(v.norm()) <= math.pi + 1e-12
    torch.testing.assert_close(Q.from_axis_angle(v), Q.canonicalize(q), atol=1e-12, rtol=0)
    if float(q[0]) != 0:  # q and -q: one rotation, one vector (at w = 0, v and -v are one half turn)
        torch.testing.assert_close(Q.to_axis_angle(-q), v, atol=1e-12, rtol=0)


def test_axis_angle_beyond_pi_is_the_same_rotation():
    v = torch.tensor([0.0, 0.0, 4.0], dtype=torch.float64)  # AMASS fits do exceed pi
    q = Q.from_axis_angle(v)
    assert float(q[0]) < 0
    torch.testing.assert_close(Q.to_axis_angle(q), torch.tensor([0.0, 0.0, 4.0 - 2 * math.pi], dtype=torch.float64))


@pytest.mark.parametrize("angle", [0.0, 1e-8, math.pi / 2, math.pi], ids=["0", "1e-8", "pi/2", "pi"])
def test_axis_angle_gradients_are_finite(angle, dtype):
    v = (angle * torch.tensor([0.6, 0.0, 0.8], dtype=dtype)).requires_grad_(True)
    q = Q.from_axis_angle(v)
    (gv,) = torch.autograd.grad(q.sum(), v)
    assert bool(torch.isfinite(gv).all())
    q = q.detach().requires_grad_(True)
    (gq,) = torch.autograd.grad(Q.to_axis_angle(q).sum(), q)
    assert bool(torch.isfinite(gq).all())
    if angle == 0.0:  # d(to_axis_angle)/dq at the identity: 2 on the vector part
        expected = torch.tensor([0.0, 2.0, 2.0, 2.0], dtype=dtype)
        torch.testing.assert_close(gq, expected, atol=1e-6, rtol=0)
        torch.testing.assert_close(gv, torch.tensor([0.5, 0.5, 0.5], dtype=dtype), atol=1e-6, rtol=0)


def test_axis_angle_rejects_wrong_shapes():
    with pytest.raises(ValueError, match="axis-angle"):
        Q.from_axis_angle(torch.zeros(2, 4))
    with pytest.raises(ValueError, match="quaternions"):
        Q.to_axis_angle(torch.zeros(2, 3))
