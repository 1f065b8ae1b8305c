"""The NRDF network: invariances, shapes, numerics, checkpoints."""

from __future__ import annotations

import json

import pytest
import torch

from nrdf_manifolds import PoseSet
from nrdf_manifolds.errors import CheckpointError, PoseError
from nrdf_manifolds.math import identity, qmul, random_quaternion
from nrdf_manifolds.model import NRDF, NRDFConfig, pose_features
from nrdf_manifolds.model.checkpoint import config_digest

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # small tensors; see conftest


@pytest.fixture(scope="module")
def body() -> PoseSet:
    return PoseSet.from_asset("body-val")


def _model(poses: PoseSet, seed: int = 0, **widths) -> NRDF:
    torch.manual_seed(seed)
    parents = poses.skeleton.select(poses.joint_names).parents
    return NRDF(NRDFConfig(poses.joint_names, parents, reference=poses.reference.tolist(), **widths))


def test_features_are_sign_invariant_and_isometric(gen):
    q = random_quaternion(100, generator=gen, dtype=torch.float64)
    p = random_quaternion(100, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(pose_features(-q), pose_features(q))
    feature_gap = (pose_features(q) - pose_features(p)).square().sum(-1)
    torch.testing.assert_close(feature_gap, 2 - 2 * (q * p).sum(-1).square())


def test_output_is_nonnegative_and_exactly_flip_invariant(body, gen):
    model = _model(body)
    x = body.local_quaternions()[:64]
    f = model(x)
    assert f.shape == (64,) and bool((f >= 0).all())
    signs = torch.where(torch.rand(64, 20, 1, generator=gen) < 0.5, -1.0, 1.0)
    assert torch.equal(model(x * signs), f)


@pytest.mark.parametrize("shape", [(), (3,), (2, 5)])
def test_batch_shapes(body, shape):
    model = _model(body)
    x = random_quaternion(*shape, 20, generator=torch.Generator().manual_seed(1))
    f = model(x)
    assert f.shape == shape
    if shape:
        flat = model(x.reshape(-1, 20, 4)).reshape(shape)
        torch.testing.assert_close(f, flat)


@pytest.mark.parametrize("where", ["identity", "w=0", "antipode", "data"])
def test_values_and_gradients_are_finite(body, where):
    model = _model(body)
    x = {
        "identity": identity(4, 20),
        "w=0": torch.nn.functional.normalize(torch.tensor([0.0, 1.0, 2.0, -1.0]).expand(4, 20, 4), dim=-1),
        "antipode": -body.local_quaternions()[:4],
        "data": body.local_quaternions()[:4],
    }[where]
    f, g = model.distance_and_grad(x)
    assert torch.isfinite(f).all() and torch.isfinite(g).all()
    assert float(g.abs().sum()) > 0


def test_bad_shapes_are_rejected(body):
    model = _model(body)
    with pytest.raises(PoseError, match=r"\(\.\.\., K=20, 4\).*\(3, 16, 4\)"):
        model(torch.randn(3, 16, 4))
    with pytest.raises(PoseError, match=r"`poses` should have shape \(\.\.\., K=20, 4\)"):
        model(torch.randn(20, 3))


def test_joint_checks_and_selection(body):
    model = _model(body)
    model.check_joints(body.joint_names)
    with pytest.raises(PoseError, match="takes 20"):
        model.check_joints(body.joint_names[:-1])
    torch.testing.assert_close(model.select(body), body.local_quaternions())


def test_config_validation():
    with pytest.raises(ValueError, match="parents has 1 entries for 2 joints"):
        NRDFConfig(("a", "b"), (-1,))
    with pytest.raises(ValueError, match="must precede"):
        NRDFConfig(("a", "b"), (1, -1))
    with pytest.raises(ValueError, match="unknown model configuration keys"):
        NRDFConfig.from_dict({"joint_names": ["a"], "parents": [-1], "depth": 3})


def test_recentering_is_applied_inside(body):
    model = _model(body)
    x = body.local_quaternions()[:8]
    no_ref = NRDF(NRDFConfig(body.joint_names, model.config.parents))
    no_ref.load_state_dict({k: v for k, v in model.state_dict().items() if k != "reference"} | {"reference": no_ref.reference})
    # The model with references r sees q' = conj(r) q; without references, it must be fed q'.
    torch.testing.assert_close(model(x), no_ref(body.quaternions[:8]), atol=1e-5, rtol=1e-5)


def test_checkpoint_round_trip_is_bitwise(body, tmp_path):
    model = _model(body, seed=3)
    model.save(tmp_path / "ckpt", skeleton=body.skeleton.to_dict(), provenance={"data": "body-val"})
    back = NRDF.load(tmp_path / "ckpt")
    x = body.local_quaternions()[:100]
    assert torch.equal(back(x), model.eval()(x))
    assert back.joint_names == model.joint_names


def test_tampered_and_mismatched_checkpoints_are_refused(body, tmp_path):
    model = _model(body)
    folder = model.save(tmp_path / "ckpt")
    weights = folder / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-5] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="does not match config.json"):
        NRDF.load(folder)
    # A consistent checkpoint whose config was edited to another K.
    folder = model.save(tmp_path / "ckpt2")
    cfg = json.loads((folder / "config.json").read_text())
    cfg["model"]["joint_names"] = cfg["model"]["joint_names"][:-1]
    cfg["model"]["parents"] = cfg["model"]["parents"][:-1]
    cfg["model"]["reference"] = cfg["model"]["reference"][:-1]
    (folder / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="edited"):
        NRDF.load(folder)
    # ... and with its config_sha256 recomputed: the weights no longer fit.
    cfg["config_sha256"] = config_digest(cfg)
    (folder / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="shape"):
        NRDF.load(folder)
    (folder / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="corrupted"):
        NRDF.load(folder)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        NRDF.load(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="no config.json"):
        NRDF.load(tmp_path / "empty")


def test_unknown_pretrained_name():
    with pytest.raises(CheckpointError, match="shipped: body, hand"):
        NRDF.from_pretrained("cat")


def test_isometry_of_recentering_keeps_the_field_equivariant(body):
    """Left-multiplying the data and the references by the same rotation leaves f unchanged."""
    model = _model(body)
    r = random_quaternion(20, generator=torch.Generator().manual_seed(5))
    rotated = NRDF(NRDFConfig(body.joint_names, model.config.parents, reference=qmul(r, model.reference).tolist()))
    rotated.load_state_dict({k: v for k, v in model.state_dict().items() if k != "reference"} | {"reference": rotated.reference})
    x = body.local_quaternions()[:16]
    torch.testing.assert_close(rotated(qmul(r, x)), model(x), atol=1e-5, rtol=1e-5)


def _reference_field(model: NRDF, poses: torch.Tensor) -> torch.Tensor:
    """The network as the module docstring writes it, one joint at a time (no stacking, no depth
    order, the quaternion product written out): what the batched forward must compute."""
    q = qmul(model.reference.to(poses) * torch.tensor([1.0, -1.0, -1.0, -1.0]), poses)
    feats = (pose_features(q) - model.feature_mean) / model.feature_scale
    codes = {}
    for j, p in enumerate(model.config.parents):  # parents precede their children
        parent = codes[p] if p >= 0 else feats.new_zeros(poses.shape[0], model.config.encoder_out)
        x = torch.cat((feats[:, j], parent), dim=-1)
        h = torch.nn.functional.silu(x @ model.enc_w1[j] + model.enc_b1[j])
        codes[j] = torch.nn.functional.silu(h @ model.enc_w2[j] + model.enc_b2[j])
    z = model.decoder(torch.cat([codes[j] for j in range(model.num_joints)], dim=-1))
    return model.config.output_scale * torch.nn.functional.softplus(z, beta=model.config.output_beta).squeeze(-1)


@pytest.mark.parametrize("name", ["body", "hand"])
@pytest.mark.parametrize("batch", [1, 3, 300])
def test_the_batched_network_is_the_per_joint_one(name, batch, gen):
    model = NRDF.from_pretrained(name)
    poses = model.uncenter(random_quaternion(batch, model.num_joints, generator=gen) * 0.3 + identity(batch, model.num_joints))
    poses = torch.nn.functional.normalize(poses, dim=-1)
    x = poses.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(model(x).sum(), x)
    y = poses.clone().requires_grad_(True)
    (g_ref,) = torch.autograd.grad(_reference_field(model, y).sum(), y)
    assert torch.allclose(model(poses), _reference_field(model, poses), rtol=1e-6, atol=1e-6)
    assert torch.allclose(g, g_ref, rtol=1e-5, atol=1e-6 * float(g_ref.abs().max()))
    # leading shapes are flattened and restored (not bitwise: BLAS takes other kernels at batch 1)
    assert torch.allclose(model.encode(poses[:1].expand(2, 2, -1, -1)), model.encode(poses[:1]).expand(2, 2, -1, -1), atol=1e-5)


def test_a_changed_reference_is_used_at_once():
    # the re-centring matrices are cached: load_state_dict copies into the buffers in place
    model = NRDF.from_pretrained("body")
    x = model.uncenter(identity(4, model.num_joints))
    before = model(x)
    state = model.state_dict()
    state["reference"] = identity(model.num_joints)
    model.load_state_dict(state)
    assert torch.allclose(model(x), _reference_field(model, x), rtol=1e-6, atol=1e-6)
    assert not torch.allclose(model(x), before)
    assert torch.allclose(model.double()(x.double()), _reference_field(model, x.double()), rtol=1e-9, atol=1e-9)


def test_frozen_weights_are_cached_until_they_change():
    # a projection freezes the weights: their depth-order copies are kept, and an in-place
    # update (an optimizer's step) must still reach the next call
    model = NRDF.from_pretrained("hand")
    for p in model.parameters():
        p.requires_grad_(False)
    x = model.uncenter(identity(3, model.num_joints))
    before = model(x)
    with torch.no_grad():
        model.enc_w1.mul_(1.5)
        model.enc_b2.add_(0.1)
    after = model(x)
    assert not torch.allclose(after, before)
    assert torch.allclose(after, _reference_field(model, x), rtol=1e-6, atol=1e-6)
