"""The paper's released prior read through ``load_prior("official:FOLDER")``: exactness against the
official model definition (the fixture in tests/data/official, made as its README says), the
refusals of checkpoints that do not fit or that would run code, and the tasks on it."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import write_amass_file, write_body_model_file

from nrdf_manifolds.data import load_amass
from nrdf_manifolds.errors import CheckpointError
from nrdf_manifolds.model import OfficialNRDF, load_official, load_prior
from nrdf_manifolds.model.official import CHECKPOINT, CONFIG, OFFICIAL_JOINTS, OFFICIAL_PARENTS, OfficialConfig

pytestmark = pytest.mark.usefixtures("one_torch_thread")

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "official"
REFERENCE = np.load(FIXTURE / "reference.npz")


@pytest.fixture(scope="module")
def model() -> OfficialNRDF:
    return load_prior(f"official:{FIXTURE}")


def _copy(tmp_path: Path) -> Path:
    folder = tmp_path / "prior"
    shutil.copytree(FIXTURE, folder)
    return folder


def _rewrite_state(folder: Path, edit) -> None:
    tar = folder / CHECKPOINT
    payload = torch.load(tar, weights_only=True, map_location="cpu")
    edit(payload["model_state_dict"])
    torch.save(payload, tar, _use_new_zipfile_serialization=False)


# ------------------------------------------------------------------ exactness
def test_the_fixture_is_not_degenerate():
    """Distances spread over a range and gradients of O(1): a wrong layer or joint order could not
    match by accident. The inputs hold flipped joints, w within 1e-3 of 0 and w exactly 0."""
    d = REFERENCE["distance_float64"]
    assert d.shape == (300,) and d.min() > 0.05 and d.max() - d.min() > 0.2
    g = np.linalg.norm(REFERENCE["gradient_float64"].reshape(300, -1), axis=1)
    assert np.median(g) > 0.1
    q = REFERENCE["quaternions"]
    assert (q[..., 0] < 0).mean() > 0.3 and (q[..., 0] == 0).sum() > 100 and ((np.abs(q[..., 0]) < 1e-3) & (q[..., 0] != 0)).sum() > 100


@pytest.mark.parametrize("name,dtype", [("float32", torch.float32), ("float64", torch.float64)])
def test_forward_and_input_gradients_match_the_official_model(model, name, dtype):
    net = model.to(dtype)
    try:
        x = torch.from_numpy(REFERENCE["quaternions"]).to(dtype).requires_grad_(True)
        f = net(x)
        (g,) = torch.autograd.grad(f.sum(), x)
    finally:
        model.float()
    assert f.dtype == dtype and g.dtype == dtype
    ref_f = torch.from_numpy(REFERENCE[f"distance_{name}"]).to(dtype)
    # The official network saw each joint at w >= 0; a flipped joint's gradient is the flipped one.
    sign = torch.where(x.detach()[..., :1] < 0, -1.0, 1.0).to(dtype)
    ref_g = torch.from_numpy(REFERENCE[f"gradient_{name}"]).to(dtype) * sign
    rel_f = ((f.detach() - ref_f).abs() / ref_f.abs()).max()
    rel_g = ((g - ref_g).flatten(1).norm(dim=1) / ref_g.flatten(1).norm(dim=1)).max()
    assert float(rel_f) <= 1e-5 and float(rel_g) <= 1e-4, (float(rel_f), float(rel_g))
    assert torch.isfinite(g).all()


def test_either_sign_of_a_joint_gives_the_same_distance(model):
    x = torch.from_numpy(REFERENCE["official_input"]).float()
    flip = torch.ones(x.shape[:2] + (1,))
    flip[:, ::3] = -1
    flip[x[..., :1] == 0] = 1  # w = 0 is kept as given: there the sign decides the representative
    with torch.no_grad():
        torch.testing.assert_close(model(x * flip), model(x), rtol=0, atol=0)


def test_the_official_conventions():
    assert OFFICIAL_JOINTS[0] == "left_hip" and OFFICIAL_JOINTS[-1] == "right_wrist" and len(OFFICIAL_JOINTS) == 21
    # the official config's smpl_mapping (configs/train.yaml of hynann/NRDF at e7dadbc)
    assert OFFICIAL_PARENTS == (-1, -1, -1, 0, 1, 2, 3, 4, 5, 6, 7, 8, 8, 8, 11, 12, 13, 15, 16, 17, 18)


def test_a_full_size_checkpoint_with_the_unused_decoder_loads(tmp_path):
    """The released architecture (the official config's widths, 1.36 M weights in the distance
    network) with the decoder weights its checkpoints carry: loaded, decoder dropped."""
    from nrdf_manifolds.model.official import _decoder_shapes

    folder = _copy(tmp_path)
    text = (folder / CONFIG).read_text().replace("dims: 32, 64, 128, 64, 32, 16", "dims: 256, 512, 1024, 512, 256, 64")
    (folder / CONFIG).write_text(text)
    torch.manual_seed(0)
    built = OfficialNRDF(OfficialConfig())
    state = dict(built.state_dict())
    state.update({k: torch.randn(s) for k, s in _decoder_shapes(OFFICIAL_PARENTS).items()})
    torch.save(
        {"epoch": 3, "model_state_dict": state, "optimizer_state_dict": {"state": {}, "param_groups": [{"lr": 1e-4, "params": [0, 1]}]}},
        folder / CHECKPOINT,
        _use_new_zipfile_serialization=False,
    )
    loaded = load_official(folder)
    assert sum(p.numel() for p in loaded.dfnet.parameters()) > 1_300_000
    assert not any(k.startswith("dec.") for k in loaded.state_dict())
    x = torch.from_numpy(REFERENCE["official_input"][:8]).float()
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), built(x), rtol=0, atol=0)


# ------------------------------------------------------------------ refusals
@pytest.mark.parametrize(
    "edit,message",
    [
        (lambda sd: sd.pop("dfnet.lin0.weight"), "lacks 'dfnet.lin0.weight'"),
        (lambda sd: sd.__setitem__("enc.net.4.net.0.weight", torch.zeros(10, 4)), "'enc.net.4.net.0.weight'] has shape (10, 4)"),
        (lambda sd: sd.__setitem__("dfnet.lin9.weight", torch.zeros(3, 3)), "has 'dfnet.lin9.weight'"),
        (lambda sd: sd.__setitem__("dec.net.0.net.0.weight", torch.zeros(2, 2)), "'dec.net.0.net.0.weight'] has shape (2, 2)"),
        (lambda sd: sd.__setitem__("dfnet.lin0.bias", [0.0] * 32), "'dfnet.lin0.bias'] is not a floating-point tensor"),
        (lambda sd: sd["dfnet.lin1.bias"].fill_(float("nan")), "NaN or infinite weights in ['dfnet.lin1.bias']"),
    ],
    ids=["missing", "shape", "unknown", "decoder-shape", "not-a-tensor", "nan"],
)
def test_a_state_dict_that_does_not_fit_the_config_is_refused_naming_the_key(tmp_path, edit, message):
    folder = _copy(tmp_path)
    _rewrite_state(folder, edit)
    with pytest.raises(CheckpointError) as err:
        load_prior(f"official:{folder}")
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_config_that_does_not_match_the_weights_is_refused(tmp_path):
    folder = _copy(tmp_path)
    (folder / CONFIG).write_text((folder / CONFIG).read_text().replace("dims: 32, 64, 128, 64, 32, 16", "dims: 32, 64, 128, 64, 32, 8"))
    with pytest.raises(CheckpointError, match=r"'dfnet\.lin5\.weight'\] has shape \(16, 32\), config.yaml needs \(8, 32\)"):
        load_official(folder)


@pytest.mark.parametrize(
    "old,new,message",
    [
        ("    dims: 32, 64, 128, 64, 32, 16\n", "", "no model.DFNet.dims"),
        ("act: softplus\n    beta: 100\n  StrEnc", "act: tanh\n    beta: 100\n  StrEnc", "model.DFNet.act must be one of"),
        ("smpl_mapping: -1,-1,-1,0,", "smpl_mapping: -1,-1,0,", "smpl_mapping has 20 joints"),
        ("smpl_mapping: -1,-1,-1,0,", "smpl_mapping: -1,-1,-1,5,", "smpl_mapping[3] = 5"),
        ("in_dim: 126", "in_dim: 120", "model.DFNet.in_dim is 120"),
        ("    beta: 100\n  StrEnc", "    beta: -1\n  StrEnc", "model.DFNet.beta must be a positive number"),
        ("model:\n", "model: [\n", "not valid YAML"),
    ],
    ids=["missing-key", "activation", "joints", "parent-order", "in-dim", "beta", "yaml"],
)
def test_a_bad_config_is_refused_naming_the_entry(tmp_path, old, new, message):
    folder = _copy(tmp_path)
    text = (folder / CONFIG).read_text()
    assert old in text
    (folder / CONFIG).write_text(text.replace(old, new, 1))
    with pytest.raises(CheckpointError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_official(folder)


class _WritesAFile:
    """Unpickled, it runs ``exec`` and writes ``path``."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return (exec, (f"open({str(self.path)!r}, 'w').write('ran')",))


@pytest.mark.parametrize("legacy", [True, False], ids=["legacy-format", "zip-format"])
def test_a_pickled_object_is_refused_and_never_runs(tmp_path, legacy):
    folder = _copy(tmp_path)
    marker = tmp_path / "marker"
    payload = torch.load(folder / CHECKPOINT, weights_only=True, map_location="cpu")
    payload["model_state_dict"]["dfnet.lin0.weight"] = _WritesAFile(marker)
    torch.save(payload, folder / CHECKPOINT, _use_new_zipfile_serialization=not legacy)
    with pytest.raises(CheckpointError) as err:
        load_prior(f"official:{folder}")
    assert "'exec'" in str(err.value) and "nothing in the file was run" in str(err.value) and "\n" not in str(err.value)
    assert not marker.exists()
    # the payload is live: an unrestricted unpickler would have run it
    live = tmp_path / "live"
    payload["model_state_dict"]["dfnet.lin0.weight"] = _WritesAFile(live)
    torch.save(payload, tmp_path / "live.tar", _use_new_zipfile_serialization=not legacy)
    torch.load(tmp_path / "live.tar", weights_only=False)
    assert live.read_text() == "ran" and not marker.exists()


def test_missing_folder_and_files_are_refused(tmp_path):
    with pytest.raises(CheckpointError, match="no such folder"):
        load_prior(f"official:{tmp_path / 'nope'}")
    folder = _copy(tmp_path)
    (folder / CHECKPOINT).unlink()
    with pytest.raises(CheckpointError, match="checkpoint_epoch_best.tar"):
        load_official(folder)
    (folder / CHECKPOINT).write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable torch checkpoint"):
        load_official(folder)
    torch.save({"epoch": 1}, folder / CHECKPOINT)
    with pytest.raises(CheckpointError, match="no 'model_state_dict'"):
        load_official(folder)
    (folder / CONFIG).unlink()
    with pytest.raises(CheckpointError, match="config.yaml"):
        load_official(folder)


# ------------------------------------------------------------------ a field for every task
@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    folder = tmp_path_factory.mktemp("amass")
    body = write_body_model_file(folder / "smplh.npz", model="smplh")
    return load_amass(write_amass_file(folder / "clip_poses.npz", model="smplh", frames=6, seed=4), body_model=body)


def test_amass_poses_go_in_without_conversion(model, clip):
    poses = model.select(clip)
    assert poses.shape == (6, 21, 4)
    aa = torch.from_numpy(np.array(clip.poses[:, 3:66])).reshape(6, 21, 3).double()
    from nrdf_manifolds.math import from_axis_angle, joint_distance

    assert float(joint_distance(poses.double(), from_axis_angle(aa)).max()) < 1e-3


@pytest.mark.parametrize("preset", ["default", "polyak", "paper", "paper-generation", "official-code"])
def test_project_runs_with_every_preset(model, clip, preset):
    from nrdf_manifolds.optim import project
    from nrdf_manifolds.optim.settings import PRESETS

    assert set(PRESETS) == {"default", "polyak", "paper", "paper-generation", "official-code"}
    poses = model.select(clip)
    result = project(model, poses, settings=preset, max_steps=20)
    with torch.no_grad():
        before = model(poses)
    assert torch.isfinite(result.poses).all() and torch.isfinite(result.distances).all()
    assert float(result.distances.mean()) < float(before.mean())
    torch.testing.assert_close(torch.linalg.vector_norm(result.poses, dim=-1), torch.ones(6, 21), atol=1e-5, rtol=0)


def test_rdfgrad_generate_denoise_and_ik_take_it(model, clip):
    import geoopt

    from nrdf_manifolds import ProductQuaternionExact, RDFGrad
    from nrdf_manifolds.tasks import denoise, generate, solve_ik

    x = geoopt.ManifoldParameter(model.select(clip).clone(), manifold=ProductQuaternionExact(21))
    opt = RDFGrad([x])

    def closure():
        opt.zero_grad()
        f = model(x)
        f.sum().backward()
        return f

    first = opt.step(closure).detach().clone()
    for _ in range(5):
        last = opt.step(closure)
    assert float(last.detach().mean()) < float(first.mean())

    made = generate(model, 4, init="reference", generator=torch.Generator().manual_seed(0), max_steps=10)
    assert made.poses.shape == (4, 21, 4) and torch.isfinite(made.distances).all()

    result = denoise(clip, model, max_steps=10)
    assert result.joint_names == OFFICIAL_JOINTS and float(result.distances.mean()) < float(result.distances_before.mean())
    hands = [j for j, n in enumerate(clip.skeleton.names) if n not in OFFICIAL_JOINTS]
    torch.testing.assert_close(result.output.quaternions[:, hands], clip.quaternions[:, hands], rtol=0, atol=0)

    observed = clip.positions()[0]
    visible = np.zeros(len(clip.skeleton.names), dtype=bool)
    visible[:22] = True
    ik = solve_ik(observed, visible, model, clip.skeleton, hypotheses=2, max_steps=5, generator=torch.Generator().manual_seed(0))
    assert ik.poses.shape[0] == 2 and torch.isfinite(ik.mpjpe_cm).all()


def test_the_papers_ik_settings_exist_for_smpl_skeletons(clip):
    from nrdf_manifolds.tasks.ik import visibility_mask

    names = clip.skeleton.names
    arm = visibility_mask(clip.skeleton, "occluded-arm")
    assert not arm[names.index("left_elbow")] and arm[names.index("right_elbow")]
    ends = visibility_mask(clip.skeleton, "end-effectors")
    assert [n for n, v in zip(names, ends) if v] == ["left_ankle", "right_ankle", "left_wrist", "right_wrist"]
    legs = visibility_mask(clip.skeleton, "occluded-legs")
    assert not legs[names.index("left_knee")] and legs[names.index("head")]


def test_wrong_shapes_are_refused_and_w0_gradients_are_finite(model):
    from nrdf_manifolds.errors import PoseError

    with pytest.raises(PoseError, match=r"SMPL's 21 body joints: `poses` should have shape \(\.\.\., K=21, 4\)"):
        model(torch.zeros(3, 20, 4))
    with pytest.raises(PoseError, match="floating-point"):
        model(torch.zeros(3, 21, 4, dtype=torch.int64))
    with pytest.raises(PoseError, match="lacks 1 of the official prior.s 21 joints: left_hip"):
        model.check_joints(OFFICIAL_JOINTS[1:])
    at_zero = torch.from_numpy(REFERENCE["official_input"][250:270]).float()  # w = 0 on every joint
    assert (at_zero[..., 0] == 0).all()
    f, g = model.distance_and_grad(at_zero)
    assert f.shape == (20,) and g.shape == (20, 21, 4) and torch.isfinite(f).all() and torch.isfinite(g).all()
    assert model.recenter(-at_zero[:, :, [1, 0, 2, 3]])[..., 0].min() >= 0
