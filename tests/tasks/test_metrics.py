"""Generation / IK metrics against closed forms, on real skeletons and poses from the shipped sets."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import torch

from nrdf_manifolds.data import PoseSet, Skeleton
from nrdf_manifolds.errors import PoseError
from nrdf_manifolds.math import qmul, qnormalize, random_quaternion
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.tasks import metrics

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def body():
    model = NRDF.from_pretrained("body")
    train = PoseSet.from_asset("body-train")
    # 403 poses over all clips, float64 and renormalised (rigid motions keep lengths exactly then)
    return model, qnormalize(model.select(train.subset(slice(0, 24128, 60))).double())


def test_positions_cm_keep_bone_lengths_in_cm_and_put_the_root_at_the_origin(body, gen):
    model, poses = body
    pos = metrics.positions_cm(model.skeleton, model.joint_names, poses[:10].double())
    assert pos.shape == (10, len(model.skeleton), 3)
    torch.testing.assert_close(pos[:, 0], torch.zeros(10, 3, dtype=torch.float64))
    lengths = model.skeleton.bone_lengths(pos)
    expected = torch.from_numpy(model.skeleton.bone_lengths()).expand_as(lengths)
    torch.testing.assert_close(lengths, expected)
    thigh = float(lengths[0, model.skeleton.index("LowerLeg_L")])
    assert 35 < thigh < 45  # a human thigh, in cm
    hand = NRDF.from_pretrained("hand")
    q = random_quaternion(4, hand.num_joints, generator=gen, dtype=torch.float64)
    hpos = metrics.positions_cm(hand.skeleton, hand.joint_names, q)
    torch.testing.assert_close(hand.skeleton.bone_lengths(hpos), 10 * torch.from_numpy(hand.skeleton.bone_lengths()).expand(4, -1))
    proximal = float(hand.skeleton.bone_lengths(hpos)[0, hand.skeleton.index("INDEX_PIP_FE")])
    assert 3 < proximal < 6  # index proximal phalanx, cm


def test_positions_cm_is_differentiable_and_checks_its_input(body):
    model, poses = body
    x = poses[:3].double().requires_grad_(True)
    metrics.positions_cm(model.skeleton, model.joint_names, x).sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    with pytest.raises(PoseError, match="20"):
        metrics.positions_cm(model.skeleton, model.joint_names, poses[:, :5])
    odd = Skeleton(("a", "b"), (-1, 0), np.array([[0, 0, 0], [1.0, 0, 0]]))
    # a skeleton of unknown kind: its unit is estimated from its size (a one-unit bone taken as a person's span)
    assert metrics.unit_cm(odd) == pytest.approx(197.3)
    pos = metrics.positions_cm(odd, ("b",), torch.tensor([[[1.0, 0, 0, 0]]]), unit_cm=2.5)
    assert torch.allclose(pos[0, 1], torch.tensor([2.5, 0, 0]))


def test_apd_closed_forms(body, gen):
    model, poses = body
    pos = metrics.positions_cm(model.skeleton, model.joint_names, poses[:1].double())
    assert metrics.apd(pos.expand(7, -1, -1)) == pytest.approx(0.0, abs=1e-12)
    a, b, c = torch.randn(3, 21, 3, generator=gen, dtype=torch.float64)
    pair = (a - b).norm(dim=-1).mean()
    assert metrics.apd(torch.stack((a, b))) == pytest.approx(float(pair), rel=1e-12)
    three = ((a - b).norm(dim=-1).mean() + (a - c).norm(dim=-1).mean() + (b - c).norm(dim=-1).mean()) / 3
    assert metrics.apd(torch.stack((a, b, c)).numpy()) == pytest.approx(float(three), rel=1e-12)
    # Rigidly moving every pose the same way changes nothing.
    real = metrics.positions_cm(model.skeleton, model.joint_names, poses.double())
    assert metrics.apd(real + torch.tensor([5.0, -3.0, 2.0], dtype=torch.float64)) == pytest.approx(metrics.apd(real), rel=1e-10)
    assert 5 < metrics.apd(real) < 40


def test_fid_closed_forms(body, gen):
    model, poses = body
    pos = metrics.positions_cm(model.skeleton, model.joint_names, poses.double())
    # Exact zero up to the eigen-solver's round-off, relative to the total variance (~1e3 cm^2).
    assert metrics.fid(pos, pos) == pytest.approx(0.0, abs=1e-8 * float(pos.reshape(len(pos), -1).var(0).sum()))
    shift = torch.randn(pos.shape[1], 3, generator=gen, dtype=torch.float64)
    assert metrics.fid(pos, pos + shift) == pytest.approx(float((shift**2).sum()), rel=1e-6, abs=1e-6)
    other = metrics.positions_cm(
        model.skeleton, model.joint_names, random_quaternion(300, model.num_joints, generator=gen, dtype=torch.float64)
    )
    assert metrics.fid(pos, other) > 100 * metrics.fid(pos, pos + 0.1 * shift)


def test_fid_matches_the_sqrtm_formula_on_well_conditioned_gaussians(gen):
    a = torch.randn(400, 4, 3, generator=gen, dtype=torch.float64)
    b = 1.7 * torch.randn(300, 4, 3, generator=gen, dtype=torch.float64) @ torch.randn(3, 3, generator=gen, dtype=torch.float64) + 0.3
    fa, fb = a.reshape(400, -1).numpy(), b.reshape(300, -1).numpy()
    ma, mb, sa, sb = fa.mean(0), fb.mean(0), np.cov(fa, rowvar=False), np.cov(fb, rowvar=False)
    expected = ((ma - mb) ** 2).sum() + np.trace(sa + sb - 2 * scipy.linalg.sqrtm(sa @ sb).real)
    assert metrics.fid(a, b) == pytest.approx(float(expected), rel=1e-8)
    assert metrics.fid(a, b) == pytest.approx(metrics.fid(b, a), rel=1e-8)


def test_dnn_is_zero_on_the_data_and_exact_elsewhere(body, gen):
    model, poses = body
    d = metrics.dnn(poses[::7], poses)
    assert d.shape == (len(poses[::7]),) and float(d.abs().max()) < 1e-3
    flipped = poses[::7] * torch.where(torch.rand(poses[::7].shape[:-1] + (1,), generator=gen) < 0.5, -1.0, 1.0)
    assert float(metrics.dnn(flipped, poses).abs().max()) < 1e-3  # q ~ -q
    # A pose turned by a small angle at one joint, against a two-pose data set.
    data = poses[:2].double()
    turn = torch.tensor([np.cos(0.05), np.sin(0.05), 0.0, 0.0], dtype=torch.float64)
    query = data[:1].clone()
    query[0, 5] = qmul(query[0, 5], turn)
    assert float(metrics.dnn(query, data)) == pytest.approx(0.05, abs=1e-7)
    assert float(metrics.dnn(query, data, norm="mean")) == pytest.approx(0.05 / 20, abs=1e-7)
    # It agrees with the distance to the nearest of several poses computed by hand.
    q = random_quaternion(5, model.num_joints, generator=gen, dtype=torch.float64)
    manual = torch.stack(
        [torch.stack([(torch.arccos((a * b).sum(-1).abs().clamp(max=1)) ** 2).sum().sqrt() for b in data]).min() for a in q]
    )
    torch.testing.assert_close(metrics.dnn(q, data), manual)
    with pytest.raises(PoseError):
        metrics.dnn(q[:, :3], data)
    with pytest.raises(ValueError, match="l3"):
        metrics.dnn(q, data, norm="l3")


def test_mpjpe_closed_form_joint_selection_and_gradient(gen):
    target = torch.randn(2, 5, 6, 3, generator=gen, dtype=torch.float64)
    offsets = torch.tensor([1.0, 2.0, 0.0, 4.0, 0.5, 3.0], dtype=torch.float64)
    direction = torch.nn.functional.normalize(torch.randn(2, 5, 6, 3, generator=gen, dtype=torch.float64), dim=-1)
    pred = (target + offsets[:, None] * direction).requires_grad_(True)
    err = metrics.mpjpe(pred, target)
    assert err.shape == (2, 5)
    torch.testing.assert_close(err, torch.full((2, 5), float(offsets.mean()), dtype=torch.float64))
    torch.testing.assert_close(metrics.mpjpe(pred, target, [0, 3]), torch.full((2, 5), 2.5, dtype=torch.float64))
    mask = torch.tensor([False, True, True, False, False, True])
    torch.testing.assert_close(metrics.mpjpe(pred, target, mask), torch.full((2, 5), 5 / 3, dtype=torch.float64))
    err.sum().backward()
    assert torch.isfinite(pred.grad).all()
    assert float(metrics.mpjpe(target, target).abs().max()) == 0.0


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: metrics.apd(torch.zeros(5, 21)), r"\(N, J, 3\)"),
        (lambda: metrics.apd(torch.zeros(1, 21, 3)), "at least 2"),
        (lambda: metrics.apd(torch.full((3, 2, 3), float("nan"))), "NaN"),
        (lambda: metrics.apd([[0.0, 0.0, 0.0]]), "tensor or array"),
        (lambda: metrics.fid(torch.zeros(5, 21, 3), torch.zeros(5, 20, 3)), "same joints"),
        (lambda: metrics.fid(torch.zeros(5, 21, 3), torch.zeros(1, 21, 3)), "at least 2"),
        (lambda: metrics.mpjpe(torch.zeros(4, 3), torch.zeros(4, 2)), r"\(\.\.\., J, 3\)"),
        (lambda: metrics.mpjpe(torch.zeros(4, 3), torch.zeros(5, 3)), "joints"),
        (lambda: metrics.mpjpe(torch.zeros(4, 3), torch.zeros(4, 3), torch.ones(3, dtype=torch.bool)), r"shape \(4,\)"),
        (lambda: metrics.mpjpe(torch.zeros(4, 3), torch.zeros(4, 3), torch.zeros(4, dtype=torch.bool)), "no joint"),
        (lambda: metrics.mpjpe(torch.zeros(4, 3), torch.zeros(4, 3), [0, 4]), "out of range"),
        (lambda: metrics.mpjpe(torch.zeros(4, 3), torch.zeros(4, 3), [1, 1]), "duplicates"),
        (lambda: metrics.mpjpe(torch.zeros(4, 3), torch.zeros(4, 3), [0.5]), "integer"),
        (lambda: metrics.mpjpe(torch.zeros(4, 3), torch.zeros(4, 3), []), "no joint"),
    ],
)
def test_bad_inputs_are_rejected_with_a_clear_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()
