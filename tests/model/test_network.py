"""The network's evaluation (model.network): the folded first layer, and the hand-written input
gradient against autograd's, at the points where quaternion code breaks."""

from __future__ import annotations

import pytest
import torch

from nrdf_manifolds.math import identity, outer_features, qconj, qmul, random_quaternion
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.model.network import FrozenField, distances, feature_map, input_gradient, level_plan

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # small tensors; see conftest


@pytest.fixture(scope="module", params=["body", "hand"])
def model(request) -> NRDF:
    """A shipped prior in float64 with its feature statistics and output scale randomised, so
    that no folded term is the identity by accident."""
    m = NRDF.from_pretrained(request.param).double()
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        m.feature_mean.add_(0.1 * torch.randn(m.feature_mean.shape, generator=g, dtype=torch.float64))
        m.feature_scale.mul_(torch.rand(m.feature_scale.shape, generator=g, dtype=torch.float64) + 0.5)
    for p in m.parameters():
        p.requires_grad_(False)
    return m


def _poses(model: NRDF, where: str, n: int = 5) -> torch.Tensor:
    g = torch.Generator().manual_seed(11)
    K = model.num_joints
    if where == "random":
        return random_quaternion(n, K, generator=g, dtype=torch.float64)
    if where == "identity":
        return model.uncenter(identity(n, K, dtype=torch.float64))
    if where == "antipodes":  # every joint's sign flipped: the same rotations
        return -model.uncenter(identity(n, K, dtype=torch.float64))
    if where == "w=0":  # rotations by pi: w = 0 exactly
        q = random_quaternion(n, K, generator=g, dtype=torch.float64)
        q[..., 0] = 0
        return torch.nn.functional.normalize(q, dim=-1)
    raise AssertionError(where)


def test_the_feature_map_is_outer_features_of_the_product(gen):
    left = random_quaternion(6, 4, generator=gen, dtype=torch.float64)  # any 4 x 4 matrices
    q = random_quaternion(6, 9, generator=gen, dtype=torch.float64)
    outer = (q.unsqueeze(-1) * q.unsqueeze(-2)).flatten(-2)  # (6, 9, 16)
    expected = outer_features(torch.bmm(q, left))  # (6, 9, 10)
    torch.testing.assert_close(torch.bmm(outer, feature_map(left)), expected, rtol=1e-12, atol=1e-12)


def test_a_plan_gathers_non_consecutive_parents_by_index():
    # 0 -> (1, 2); 1 -> 3; 2 -> 4; 1 -> 5; 3 -> 6, 4 -> 7: level 2 is (3, 4, 5) with parent
    # rows (0, 1, 0), level 3 (6, 7) with the consecutive rows (0, 1)
    plan = level_plan([-1, 0, 0, 1, 2, 1, 3, 4])
    assert plan.sizes == (1, 2, 3, 2)
    assert plan.parent_rows[0] is None
    assert isinstance(plan.parent_rows[1], torch.Tensor) and plan.parent_rows[1].tolist() == [0, 0]
    assert isinstance(plan.parent_rows[2], torch.Tensor) and plan.parent_rows[2].tolist() == [0, 1, 0]
    assert plan.parent_rows[3] == slice(0, 2)
    assert plan.order[plan.inverse].tolist() == list(range(8))


@pytest.mark.parametrize("where", ["random", "identity", "antipodes", "w=0"])
def test_the_hand_written_gradient_is_autograds(model, where):
    poses = _poses(model, where)
    folded, recording = model._folded()
    assert not recording
    x = poses.clone().requires_grad_(True)
    reference = distances(folded, x)  # recorded by autograd through the same pass
    (expected,) = torch.autograd.grad(reference.sum(), x)
    y = poses.clone().requires_grad_(True)
    out = FrozenField.apply(y, folded)
    (got,) = torch.autograd.grad(out.sum(), y)
    assert torch.isfinite(got).all()
    torch.testing.assert_close(out, reference.detach(), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(got, expected, rtol=1e-10, atol=1e-12)
    # a weighted sum (not only ones): input_gradient scales each pose's part by its weight
    saved: list = []
    with torch.no_grad():
        distances(folded, poses, saved)
    w = torch.linspace(-1, 2, poses.shape[0], dtype=torch.float64)
    (weighted,) = torch.autograd.grad((distances(folded, x) * w).sum(), x)
    torch.testing.assert_close(input_gradient(folded, saved, w), weighted, rtol=1e-10, atol=1e-12)


def test_the_model_takes_the_frozen_path_and_both_paths_agree(model):
    poses = _poses(model, "random", 7)
    x = poses.clone().requires_grad_(True)
    out = model(x)
    assert out.grad_fn is not None and type(out.grad_fn).__name__ == "FrozenFieldBackward"
    (frozen,) = torch.autograd.grad(out.sum(), x)
    for p in model.parameters():
        p.requires_grad_(True)
    try:
        y = poses.clone().requires_grad_(True)
        recorded = model(y)  # training's path: autograd through the fold and the pass
        assert type(recorded.grad_fn).__name__ != "FrozenFieldBackward"
        (g,) = torch.autograd.grad(recorded.sum(), y)
    finally:
        for p in model.parameters():
            p.requires_grad_(False)
    torch.testing.assert_close(recorded.detach(), out.detach(), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(g, frozen, rtol=1e-10, atol=1e-12)


def test_second_derivatives_go_through_the_recorded_pass(model):
    # create_graph (a Hessian-vector product, as trust-region solvers need) is not the hand-written
    # backward's: FrozenField differentiates the recorded pass then
    poses = _poses(model, "random", 3)
    v = torch.randn(poses.shape, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    folded, _ = model._folded()

    def hvp(f):
        x = poses.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(f(x).sum(), x, create_graph=True)
        (h,) = torch.autograd.grad((g * v).sum(), x)
        return h

    torch.testing.assert_close(hvp(model), hvp(lambda x: distances(folded, x)), rtol=1e-10, atol=1e-12)


def test_the_folded_layer_is_the_recentred_standardised_features(model):
    # the first encoder layer's feature part, written as the module docstring of model.nrdf says
    poses = _poses(model, "random", 4)
    folded, _ = model._folded()
    order = folded.plan.order
    q = poses.transpose(0, 1).index_select(0, order)
    centred = qmul(qconj(model.reference.index_select(0, order))[:, None], q)
    feats = (outer_features(centred) - model.feature_mean.index_select(0, order)[:, None]) / model.feature_scale.index_select(0, order)[
        :, None
    ]
    expected = feats @ model.enc_w1.index_select(0, order)[:, :10] + model.enc_b1.index_select(0, order)[:, None]
    outer = torch.addcmul(folded.mean, q.unsqueeze(-1), q.unsqueeze(-2)).flatten(-2)
    torch.testing.assert_close(torch.baddbmm(folded.bias1, outer, folded.feature), expected, rtol=1e-9, atol=1e-9)


def test_torch_func_transforms_differentiate_the_recorded_pass(model):
    poses = _poses(model, "random", 3)
    x = poses.clone().requires_grad_(True)
    (expected,) = torch.autograd.grad(model(x).sum(), x)
    torch.testing.assert_close(torch.func.grad(lambda y: model(y).sum())(poses), expected, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(torch.func.vmap(model)(poses[:, None]), model(poses)[:, None], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("where", ["random", "antipodes", "w=0"])
def test_distance_and_grad_is_the_autograd_pair_without_a_graph(model, where, monkeypatch):
    import nrdf_manifolds.model.nrdf as nrdf_module

    poses = _poses(model, where, 5).reshape(5, 1, model.num_joints, 4)  # leading shapes kept
    x = poses.clone().requires_grad_(True)
    expected_f = model(x)
    (expected_g,) = torch.autograd.grad(expected_f.sum(), x)
    monkeypatch.setattr(nrdf_module, "CHUNK", 2)  # three chunks: the gradient per chunk, concatenated
    f, g = model.distance_and_grad(poses)
    assert f.shape == (5, 1) and g.shape == poses.shape and f.grad_fn is None and g.grad_fn is None
    torch.testing.assert_close(f, expected_f.detach(), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(g, expected_g, rtol=1e-10, atol=1e-12)
    empty_f, empty_g = model.distance_and_grad(poses[:0])
    assert empty_f.shape == (0, 1) and empty_g.shape == (0, 1, model.num_joints, 4)
