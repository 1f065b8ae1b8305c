"""The field-gradient checks: an exact distance field scores norm 1 and cosine 1, a reversed one
cosine -1, and the comparison of two tangent fields is the product-of-spheres cosine."""

import math

import pytest
import torch

from nrdf_manifolds.math import pose_distance, pose_distance_gradient, random_quaternion
from nrdf_manifolds.model.diagnostics import compare_gradients, gradient_agreement


class ExactField(torch.nn.Module):
    """The exact L2 distance to fixed per-row targets (each pose's own nearest data pose)."""

    def __init__(self, targets: torch.Tensor, sign: float = 1.0):
        super().__init__()
        self.targets, self.sign = targets, sign

    def forward(self, x):
        return self.sign * pose_distance(x, self.targets[: x.shape[0]], "l2")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("K", [1, 5])
def test_an_exact_field_has_unit_norm_and_cosine_one_and_its_negative_cosine_minus_one(dtype, K):
    g = torch.Generator().manual_seed(K)
    y = random_quaternion(64, K, generator=g, dtype=dtype)
    x = random_quaternion(64, K, generator=g, dtype=dtype)
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    a = gradient_agreement(ExactField(y), x, y, batch_size=64)
    assert torch.allclose(a.grad_norm, torch.ones(64, dtype=dtype), atol=tol)
    assert torch.allclose(a.cosine, torch.ones(64, dtype=dtype), atol=tol)
    assert torch.allclose(a.distances, pose_distance(x, y, "l2"))
    s = a.summary(min_distance=0.0)
    assert s["unit_share"] == 1.0 and s["median_cosine"] == pytest.approx(1.0, abs=tol)
    b = gradient_agreement(ExactField(y, -1.0), x, y, batch_size=64)
    assert torch.allclose(b.cosine, -torch.ones(64, dtype=dtype), atol=tol)


def test_compare_gradients_is_the_cosine_over_all_joints_and_nan_for_a_zero_vector():
    x = random_quaternion(3, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    y = random_quaternion(3, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    u = pose_distance_gradient(x, y)
    # the same direction twice as long; the reverse; the zero vector (x at its target)
    grad = torch.stack([2 * u[0], -u[1], torch.zeros_like(u[2])])
    a = compare_gradients(grad, u, torch.ones(3, dtype=torch.float64))
    assert a.grad_norm.tolist() == pytest.approx([2.0, 1.0, 0.0])
    assert a.cosine[:2].tolist() == pytest.approx([1.0, -1.0])
    assert math.isnan(float(a.cosine[2]))
    # one joint's part alone: its share of the whole vector's norm is the cosine
    half = u.clone()
    half[:, 1] = 0
    c = compare_gradients(half, u, torch.ones(3, dtype=torch.float64)).cosine
    expect = torch.linalg.vector_norm(u[:, 0], dim=-1) / torch.linalg.vector_norm(u, dim=(-2, -1))
    assert torch.allclose(c, expect)


def test_compare_gradients_refuses_mismatched_shapes_by_name():
    u = torch.zeros(4, 3, 4)
    with pytest.raises(ValueError, match=r"must both be \(n, K, 4\)"):
        compare_gradients(u, torch.zeros(4, 2, 4), torch.zeros(4))
    with pytest.raises(ValueError, match=r"distances \(3,\) must be \(4,\)"):
        compare_gradients(u, u, torch.zeros(3))
