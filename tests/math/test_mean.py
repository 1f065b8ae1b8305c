"""Chordal and Karcher means of rotations, including data straddling w = 0."""

from __future__ import annotations

import pytest
import torch

from nrdf_manifolds.math import quaternion as Q
from nrdf_manifolds.math import sphere as S
from nrdf_manifolds.math.distance import joint_distance
from nrdf_manifolds.math.mean import chordal_mean, karcher_mean


def _cloud(center: torch.Tensor, n: int, spread: float, gen: torch.Generator) -> torch.Tensor:
    u = S.project_tangent(center, spread * torch.randn(n, *center.shape, generator=gen, dtype=center.dtype))
    return S.sphere_exp(center.expand_as(u), u)


def test_karcher_mean_is_a_critical_point_and_sign_invariant(gen):
    center = Q.random_quaternion(5, generator=gen, dtype=torch.float64)
    q = _cloud(center, 200, 0.3, gen)
    m = karcher_mean(q)
    assert m.shape == (5, 4) and bool((m[:, 0] >= 0).all())
    grad = S.sphere_log(m.expand_as(q), q).mean(0)
    assert float(grad.norm(dim=-1).max()) < 1e-9
    flipped = q * torch.where(torch.rand(200, 5, 1, generator=gen) < 0.5, -1.0, 1.0).to(q)
    torch.testing.assert_close(karcher_mean(flipped), m)
    assert float(joint_distance(m, center).max()) < 0.1


def test_means_handle_data_straddling_w_zero(gen):
    # Half turns about a fixed axis with small noise: raw quaternions sit on both sides of w = 0,
    # where a naive average of canonicalised quaternions cancels out.
    center = torch.tensor([[0.0, 0.0, 1.0, 0.0]], dtype=torch.float64)
    q = Q.canonicalize(_cloud(center, 500, 0.1, gen))
    naive = Q.qnormalize(q.mean(0))  # the y components (about +-1) cancel
    assert float(joint_distance(naive, center)) > 0.3
    for mean in (chordal_mean(q), karcher_mean(q)):
        assert float(joint_distance(mean, center)) < 0.05


def test_weights_and_errors(gen):
    q = Q.random_quaternion(3, 2, generator=gen, dtype=torch.float64)
    w = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    torch.testing.assert_close(karcher_mean(q, w), Q.canonicalize(q[0]))
    with pytest.raises(ValueError, match=r"weights should have shape \(3,\)"):
        karcher_mean(q, torch.ones(2))
    with pytest.raises(ValueError, match="at least one"):
        chordal_mean(q[:0])


def test_mean_keeps_dtype(gen):
    q = Q.random_quaternion(50, 3, generator=gen)
    assert karcher_mean(q).dtype == torch.float32
