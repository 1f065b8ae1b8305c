"""What ``NRDF`` accepts: any floating dtype, returned in the input's;
integer tensors, Python lists and missing devices refused by name; huge batches evaluated in
chunks to the same values and gradients."""

from __future__ import annotations

import pytest
import torch

import nrdf_manifolds.model.nrdf as nrdf_module
from nrdf_manifolds import NRDF, PoseSet
from nrdf_manifolds.errors import PoseError, SettingError
from nrdf_manifolds.labels.knn import PoseIndex
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.math import identity, karcher_mean, pose_distance, random_quaternion
from nrdf_manifolds.tasks import generate

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def hand():
    return NRDF.from_pretrained("hand")


@pytest.fixture(scope="module")
def poses(hand):
    """Alg. 1-noisy held-out poses: distances of order 0.1-1, not the ~0 of data poses."""
    data = hand.select(PoseSet.from_asset("hand-val"))[:64]
    return sample(data, 64, generator=torch.Generator().manual_seed(0), sources=torch.arange(64)).poses


@pytest.mark.parametrize("dtype", [torch.float64, torch.float16, torch.bfloat16])
def test_any_floating_dtype_in_the_same_dtype_out(hand, poses, dtype):
    with torch.no_grad():
        f32 = hand(poses)
        f = hand(poses.to(dtype))
    assert f.dtype == dtype and f.shape == (64,) and float(f32.median()) > 0.1
    tol = 1e-6 if dtype == torch.float64 else 0.03  # half types: the inputs are rounded to 3 digits
    torch.testing.assert_close(f.float(), f32, atol=tol, rtol=tol)
    d, g = hand.distance_and_grad(poses.double())
    assert d.dtype == g.dtype == torch.float64 and g.shape == poses.shape


def test_integer_tensors_lists_and_missing_devices_are_clear_errors(hand, poses):
    ints = torch.zeros(3, 16, 4, dtype=torch.long)
    ints[..., 0] = 1
    for call in (lambda: hand(ints), lambda: hand.distance_and_grad(ints)):
        with pytest.raises(PoseError, match=r"`poses` should be a floating-point tensor of shape \(\.\.\., K=16, 4\), got torch.int64"):
            call()
    with pytest.raises(PoseError, match=r"`poses` should be a torch.Tensor of shape \(\.\.\., K=16, 4\), got list"):
        hand(poses.tolist())
    # the other entry points that take poses name the argument and the fix
    for call, name in (
        (lambda: generate(hand, 2, data=ints), "data"),
        (lambda: sample(ints, 2), "poses"),
        (lambda: PoseIndex(ints), "poses"),
        (lambda: PoseIndex(poses).query(ints, k=1), "queries"),
        (lambda: pose_distance(ints, ints), "q"),
        (lambda: karcher_mean(ints), "q"),
        (lambda: hand.skeleton.forward_kinematics(torch.zeros(2, 17, 4, dtype=torch.long)), "quats"),
    ):
        with pytest.raises(PoseError, match=f"{name}.* floating-point tensor.*int64"):
            call()
    with pytest.raises(PoseError, match="`poses` should be a torch.Tensor .* got list"):
        sample(poses.tolist(), 2)
    if not torch.cuda.is_available():
        for call in (lambda: hand.to("cuda"), lambda: identity(3, device="cuda"), lambda: random_quaternion(2, device="cuda")):
            with pytest.raises(SettingError, match="'cuda' requested, but CUDA is not available"):
                call()
    assert hand.to(torch.float32) is hand


def test_batches_above_the_chunk_are_evaluated_in_chunks_to_the_same_values_and_gradients(hand, poses, monkeypatch):
    with torch.no_grad():
        whole = hand(poses)
    x = poses.clone().requires_grad_(True)
    hand(x).sum().backward()
    whole_grad = x.grad
    monkeypatch.setattr(nrdf_module, "CHUNK", 10)  # 64 poses: 7 chunks
    calls = []
    original = hand._distances
    monkeypatch.setattr(hand, "_distances", lambda part: calls.append(part.shape[0]) or original(part))
    with torch.no_grad():
        chunked = hand(poses.reshape(8, 8, 16, 4))
    assert calls == [10] * 6 + [4] and chunked.shape == (8, 8)
    torch.testing.assert_close(chunked.reshape(-1), whole, atol=1e-6, rtol=1e-6)
    x = poses.clone().requires_grad_(True)
    hand(x).sum().backward()  # with autograd: each chunk recomputed in the backward pass
    torch.testing.assert_close(x.grad, whole_grad, atol=1e-6, rtol=1e-6)
    assert hand(poses[:0]).shape == (0,)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c.update(feature_scale=[[0.0] * 10 for _ in c["feature_scale"]]), "feature_scale must be within"),
        (lambda c: c.update(feature_mean=[[1e30] * 10 for _ in c["feature_mean"]]), "feature_mean must be within"),
        (lambda c: c.update(output_scale=1e308), r"output_scale must be a finite number in \(0, 10000\]"),
        (lambda c: c.update(output_beta=1e308), r"output_beta must be a finite number in \(0, 1000000\]"),
        (lambda c: c.update(reference=[[0.0] * 4 for _ in c["reference"]]), "reference must hold unit quaternions"),
    ],
)
def test_a_configuration_finite_but_out_of_range_is_refused(edit, message):
    """What a consistent config.json may hold that no training writes: refused when the model is
    built (at load), not as inf in the first forward pass."""
    config = NRDF.from_pretrained("body").config.to_dict()
    edit(config)
    with pytest.raises(ValueError, match=message):
        nrdf_module.NRDFConfig.from_dict(config)
