"""AMASS clips and SMPL-family body models: reading, writing back bit for bit, forward kinematics
against SMPL's own transform chain, pose sets, and one clear error per bad input. Every file is
synthetic, written by the test (no AMASS or SMPL file may be shipped)."""

from __future__ import annotations

import pickle
import re
import zipfile

import numpy as np
import pytest
import torch
from conftest import write_amass_file, write_body_model_file
from scipy.spatial.transform import Rotation

from nrdf_manifolds.data import (
    SMPL_BODY_JOINTS,
    AmassMotion,
    PoseSet,
    load_amass,
    load_body_model,
    write_amass,
    write_bvh,
)
from nrdf_manifolds.data.amass import SMPL_JOINTS, SMPL_MODELS, SMPLH_JOINTS, SMPLX_JOINTS, find_amass_files
from nrdf_manifolds.errors import AmassError, BvhError, PoseError
from nrdf_manifolds.math import joint_distance, random_quaternion

PRIOR_JOINTS = list(SMPL_BODY_JOINTS[1:])


def _members(path):
    with zipfile.ZipFile(path) as zf:
        return {i.filename: zf.read(i) for i in zf.infolist()}


@pytest.mark.parametrize("model,joints", [("smpl", SMPL_JOINTS), ("smplh", SMPLH_JOINTS), ("smplx", SMPLX_JOINTS)])
def test_reads_each_model_with_its_joints_and_rotations(tmp_path, model, joints):
    path = write_amass_file(tmp_path / f"{model}.npz", model=model, frames=7)
    motion = load_amass(path)
    raw = np.load(path)
    assert isinstance(motion, AmassMotion) and motion.model == model and motion.file_format == "amass"
    assert motion.names == joints and len(joints) == raw["poses"].shape[1] // 3
    assert motion.skeleton.kind == "smpl" and motion.skeleton.prior_joints() == PRIOR_JOINTS
    assert motion.quaternions.shape == (7, len(joints), 4) and motion.quaternions.dtype == torch.float32
    assert bool((motion.quaternions[..., 0] >= 0).all())
    # scipy's rotation vectors, (x, y, z, w) -> (w, x, y, z), canonical sign
    expected = Rotation.from_rotvec(raw["poses"].reshape(-1, 3)).as_quat()[:, [3, 0, 1, 2]]
    expected *= np.where(expected[:, :1] < 0, -1, 1)
    np.testing.assert_allclose(motion.quaternions.reshape(-1, 4).numpy(), expected, atol=1e-6)
    assert motion.fps == 120.0 and motion.num_frames == 7 and motion.gender == "female"
    np.testing.assert_array_equal(motion.root_positions.numpy(), raw["trans"].astype(np.float32))


def test_parents_are_smpls_kintree():
    _, names, parents = SMPL_MODELS[72]
    assert parents[:22] == (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
    assert names[:22] == SMPL_BODY_JOINTS and names[20:] == ("left_wrist", "right_wrist", "left_hand", "right_hand")
    _, names, parents = SMPL_MODELS[156]
    assert names[22:25] == ("left_index1", "left_index2", "left_index3") and parents[22:25] == (20, 22, 23)
    assert names[37] == "right_index1" and parents[37] == 21
    _, names, parents = SMPL_MODELS[165]
    assert names[22:25] == ("jaw", "left_eye", "right_eye") and parents[22:26] == (15, 15, 15, 20)


@pytest.mark.parametrize("key", ["mocap_framerate", "mocap_frame_rate"])
@pytest.mark.parametrize(
    "gender", [np.array("male"), np.array(b"male"), np.array(["male"]), np.array([b"male"])], ids=["str", "bytes", "str[1]", "bytes[1]"]
)
def test_frame_rate_keys_and_gender_as_str_or_bytes(tmp_path, key, gender):
    motion = load_amass(write_amass_file(tmp_path / "a.npz", rate_key=key, fps=59.94, gender=gender))
    assert motion.fps == 59.94 and motion.frame_time == pytest.approx(1 / 59.94) and motion.gender == "male"


def test_round_trip_is_bitwise_outside_the_rotated_joints(tmp_path):
    src = write_amass_file(tmp_path / "clip_poses.npz", model="smplh", frames=9, seed=3)
    motion = load_amass(src)
    q = random_quaternion(9, 21, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    out = write_amass(motion, tmp_path / "out.npz", quaternions=q, joints=PRIOR_JOINTS)
    before, after = _members(src), _members(out)
    assert list(after) == list(before)
    assert all(after[k] == before[k] for k in before if k != "poses.npy")  # same bytes, every other array
    a, b = np.load(src), np.load(out, allow_pickle=False)
    assert b["poses"].dtype == a["poses"].dtype and b["poses"].shape == a["poses"].shape
    untouched = np.r_[0:3, 66:156]  # the pelvis and the hands
    assert a["poses"][:, untouched].tobytes() == b["poses"][:, untouched].tobytes()
    again = load_amass(out)
    idx = again.skeleton.indices(PRIOR_JOINTS)
    assert float(joint_distance(again.quaternions[:, idx].double(), q).max()) < 1e-6
    assert np.linalg.norm(b["poses"][:, 3:66].reshape(-1, 3), axis=-1).max() <= np.pi + 1e-12
    # and once more: reading the written file and writing it unchanged keeps every byte
    copy = write_amass(again, tmp_path / "copy.npz")
    assert _members(copy) == after


def test_with_rotations_writes_what_write_amass_writes(tmp_path):
    motion = load_amass(write_amass_file(tmp_path / "a.npz", model="smpl", frames=4))
    q = random_quaternion(4, 2, generator=torch.Generator().manual_seed(1))
    joints = ["left_knee", "right_elbow"]
    one = write_amass(motion, tmp_path / "one.npz", quaternions=q, joints=joints)
    two = write_amass(motion.with_rotations(q, joints), tmp_path / "two.npz")
    assert one.read_bytes() == two.read_bytes()
    replaced = motion.with_rotations(q, joints)
    assert float(joint_distance(replaced.quaternions[:, motion.skeleton.indices(joints)], q).max()) < 1e-6
    assert torch.equal(replaced.quaternions[:, 0], motion.quaternions[:, 0])


def test_smplx_copies_of_poses_columns_follow_and_pickled_arrays_are_copied_unread(tmp_path):
    vids = np.array({"C7": 3832}, dtype=object)  # SMPL-X G files store a dict like this (a pickle)
    src = write_amass_file(tmp_path / "x_stageii.npz", model="smplx", frames=5, extra={"markers_latent_vids": vids})
    with pytest.raises(ValueError):
        np.load(src, allow_pickle=False)["markers_latent_vids"]
    motion = load_amass(src)  # reads the arrays it needs, never the pickle
    q = random_quaternion(5, 21, generator=torch.Generator().manual_seed(2))
    out = write_amass(motion, tmp_path / "out.npz", quaternions=q, joints=PRIOR_JOINTS)
    before, after = _members(src), _members(out)
    assert after["markers_latent_vids.npy"] == before["markers_latent_vids.npy"]
    b = np.load(out, allow_pickle=False)
    assert np.array_equal(b["pose_body"], b["poses"][:, 3:66]) and not np.array_equal(b["pose_body"], np.load(src)["pose_body"])
    for name in ("root_orient.npy", "pose_jaw.npy", "pose_eye.npy", "pose_hand.npy", "trans.npy", "betas.npy"):
        assert after[name] == before[name]


def _smpl_forward_kinematics(model_path, clip_path):
    """SMPL's own recipe, independent of the library's quaternion code: rest joints from the
    regressor, 4x4 transforms [R_j | J_j - J_parent] chained root to leaf (scipy rotation
    matrices), the translation added at the end."""
    bm, clip = np.load(model_path), np.load(clip_path)
    betas = clip["betas"][: bm["shapedirs"].shape[-1]]
    rest = bm["J_regressor"] @ (bm["v_template"] + bm["shapedirs"] @ betas)
    parents = [-1 if p == 4294967295 else int(p) for p in bm["kintree_table"][0]]
    frames = clip["poses"].shape[0]
    out = np.zeros((frames, len(parents), 3))
    for f in range(frames):
        mats = Rotation.from_rotvec(clip["poses"][f].reshape(-1, 3)).as_matrix()
        world = []
        for j, p in enumerate(parents):
            local = np.eye(4)
            local[:3, :3] = mats[j]
            local[:3, 3] = rest[j] - (rest[p] if p >= 0 else 0)
            world.append(local if p < 0 else world[p] @ local)
            out[f, j] = world[j][:3, 3] + clip["trans"][f]
    return out


@pytest.mark.parametrize("model", ["smpl", "smplh"])
def test_forward_kinematics_matches_smpls_transform_chain(tmp_path, model):
    body = write_body_model_file(tmp_path / "model.npz", model=model, betas=10)
    clip = write_amass_file(tmp_path / "clip.npz", model=model, frames=6, seed=5)
    motion = load_amass(clip, body_model=body)
    expected = _smpl_forward_kinematics(body, clip)
    np.testing.assert_allclose(motion.positions(torch.float64).numpy(), expected, atol=1e-10)
    np.testing.assert_allclose(motion.root_positions.numpy(), expected[:, 0], atol=1e-6)
    # the rest joints for the clip's betas: 16 betas in the file, the model's first 10 used
    bm = load_body_model(body)
    rest = bm.joint_positions(np.load(clip)["betas"])
    np.testing.assert_allclose(motion.skeleton.offsets[0], rest[0])
    np.testing.assert_allclose(motion.skeleton.offsets[4], rest[4] - rest[1])
    # other rotations: the identity puts every joint at its rest position plus trans
    still = torch.zeros(6, len(motion.names), 4, dtype=torch.float64)
    still[..., 0] = 1
    np.testing.assert_allclose(motion.positions(torch.float64, quaternions=still)[0].numpy(), rest + np.load(clip)["trans"][0], atol=1e-12)


def test_without_a_body_model_rotations_work_and_positions_say_a_body_model_is_needed(tmp_path):
    motion = load_amass(write_amass_file(tmp_path / "a.npz"))
    assert not motion.skeleton.has_offsets
    with pytest.raises(AmassError, match="body model is required"):
        motion.positions()
    with pytest.raises(PoseError, match="body model is required"):
        motion.skeleton.forward_kinematics(motion.quaternions)
    with pytest.raises(PoseError, match="body model is required"):
        motion.skeleton.bone_lengths()
    poses = PoseSet.from_amass([tmp_path / "a.npz"])
    assert poses.joint_names == tuple(PRIOR_JOINTS) and len(poses) == motion.num_frames
    with pytest.raises(PoseError, match="body model is required"):
        poses.positions([0])
    with pytest.raises(BvhError, match="write_amass"):
        write_bvh(motion, tmp_path / "a.bvh")
    assert not (tmp_path / "a.bvh").exists()


def test_pose_set_mixes_models_resamples_and_keeps_offsets(tmp_path):
    body = write_body_model_file(tmp_path / "model.npz", model="smplh")
    a = write_amass_file(tmp_path / "a.npz", model="smplh", frames=25, fps=120.0, seed=1)
    b = write_amass_file(tmp_path / "b.npz", model="smplh", frames=13, fps=60.0, seed=2)
    poses = PoseSet.from_amass([a, b], body_model=body, fps=30, recenter=True)
    assert poses.num_joints == 21 and poses.clips == ("a", "b") and len(poses) == 7 + 7
    assert poses.skeleton.names == SMPL_BODY_JOINTS and poses.skeleton.has_offsets
    assert poses.positions([0, 3]).shape == (2, 22, 3)
    # the first frame of each clip is the file's rotation, re-centring undone
    first = load_amass(a).quaternions[0, 1:22]
    assert float(joint_distance(poses.local_quaternions()[0], first).max()) < 1e-5
    saved = PoseSet.load(poses.save(tmp_path / "set.npz"))
    np.testing.assert_array_equal(saved.skeleton.offsets, poses.skeleton.offsets)
    # without a body model, the unknown offsets survive saving (as null)
    bare = PoseSet.load(PoseSet.from_amass([a, write_amass_file(tmp_path / "x.npz", model="smplx")]).save(tmp_path / "bare.npz"))
    assert not bare.skeleton.has_offsets and bare.num_joints == 21


def test_find_amass_files_skips_shape_files_and_pose_sets(tmp_path):
    write_amass_file(tmp_path / "CMU" / "01" / "01_01_poses.npz")
    write_amass_file(tmp_path / "CMU" / "02" / "02_01_poses.npz")
    np.savez(tmp_path / "CMU" / "01" / "shape.npz", betas=np.zeros(16), gender=np.array("male"))
    found = find_amass_files(tmp_path)
    assert [p.name for p in found] == ["01_01_poses.npz", "02_01_poses.npz"]


def _bad(tmp_path, case):
    path = tmp_path / "bad.npz"
    good = dict(np.load(write_amass_file(tmp_path / "good.npz", model="smpl", frames=4)))
    if case == "missing poses":
        good.pop("poses")
    elif case == "width 70":
        good["poses"] = good["poses"][:, :70]
    elif case == "NaN":
        good["poses"][2, 5] = np.nan
    elif case == "missing trans":
        good.pop("trans")
    elif case == "no frame rate":
        good.pop("mocap_framerate")
    elif case == "bad trans":
        good["trans"] = good["trans"][:, :2]
    elif case == "pickled poses":
        good["poses"] = np.array([good["poses"]], dtype=object)
    elif case == "a pickle":
        path.write_bytes(pickle.dumps(good))
        return path
    elif case == "not a file":
        return tmp_path
    np.savez(path, **good)
    return path


@pytest.mark.parametrize(
    "case,message",
    [
        ("missing poses", "no array 'poses'"),
        ("width 70", "(F, 72 | 156 | 165)"),
        ("NaN", "'poses' has NaN or infinite values (first at frame 2, column 5)"),
        ("missing trans", "no array 'trans'"),
        ("no frame rate", "mocap_framerate"),
        ("bad trans", "'trans' must be numeric of shape (4, 3)"),
        ("pickled poses", "'poses' holds Python objects"),
        ("a pickle", "not a readable AMASS file (.npz)"),
        ("not a file", "is a folder"),
    ],
)
def test_bad_inputs_give_one_clear_error(tmp_path, case, message):
    path = _bad(tmp_path, case)
    with pytest.raises(AmassError) as info:
        load_amass(path)
    text = str(info.value)
    assert message in text and "\n" not in text and str(path) in text


def test_body_model_errors(tmp_path):
    clip = write_amass_file(tmp_path / "clip.npz", model="smplh")
    smpl = write_body_model_file(tmp_path / "smpl.npz", model="smpl")
    with pytest.raises(AmassError, match="has 24 joints, clip.npz's SMPL-H poses need 52"):
        load_amass(clip, body_model=smpl)
    arrays = dict(np.load(smpl))
    np.savez(tmp_path / "no_reg.npz", **{k: v for k, v in arrays.items() if k != "J_regressor"})
    with pytest.raises(AmassError, match="no array 'J_regressor'"):
        load_body_model(tmp_path / "no_reg.npz")
    np.savez(tmp_path / "sparse.npz", **{**arrays, "J_regressor": np.array(arrays["J_regressor"], dtype=object)})
    with pytest.raises(AmassError, match="'J_regressor' holds Python objects"):
        load_body_model(tmp_path / "sparse.npz")
    tree = arrays["kintree_table"].copy()
    tree[0, 5] = 7
    np.savez(tmp_path / "tree.npz", **{**arrays, "kintree_table": tree})
    with pytest.raises(AmassError, match="parent of joint 5 is 7"):
        load_body_model(tmp_path / "tree.npz")
    tree[0, 5] = 1
    np.savez(tmp_path / "other.npz", **{**arrays, "kintree_table": tree})
    with pytest.raises(AmassError, match=r"joint 5 \(right_knee\) the parent 1, SMPL has 2"):
        load_amass(write_amass_file(tmp_path / "smpl_clip.npz", model="smpl"), body_model=tmp_path / "other.npz")


def test_write_amass_is_atomic_on_bad_rotations(tmp_path):
    motion = load_amass(write_amass_file(tmp_path / "a.npz", model="smpl", frames=3))
    out = tmp_path / "out.npz"
    with pytest.raises(ValueError, match="shape"):
        write_amass(motion, out, quaternions=torch.ones(3, 2, 4), joints=["left_hip"])
    with pytest.raises(ValueError, match="finite"):
        write_amass(motion, out, quaternions=torch.full((3, 1, 4), float("nan")), joints=["left_hip"])
    assert list(tmp_path.iterdir()) == [tmp_path / "a.npz"]


def test_denoising_an_amass_clip_gives_an_amass_clip_back(tmp_path):
    """The plumbing of denoise for a prior of the SMPL body joints (an untrained network: the
    projection's quality is not the point, where its result lands is)."""
    from nrdf_manifolds.model.nrdf import NRDF, NRDFConfig
    from nrdf_manifolds.tasks import denoise

    torch.manual_seed(0)
    body = load_amass(write_amass_file(tmp_path / "a.npz")).skeleton.select(SMPL_BODY_JOINTS)
    parents = tuple(p - 1 for p in body.parents[1:])  # the pelvis' children become roots (-1)
    prior = NRDF(NRDFConfig(joint_names=tuple(PRIOR_JOINTS), parents=parents, decoder=(16,), encoder_hidden=8, encoder_out=4))
    src = tmp_path / "a.npz"
    out = denoise(src, prior, max_steps=3)
    assert isinstance(out.output, AmassMotion) and out.poses.shape == (12, 21, 4)
    saved = out.save(tmp_path / "denoised.npz")
    with pytest.raises(Exception, match=r"\.npz"):
        out.save(tmp_path / "denoised.bvh")
    again = load_amass(saved)
    assert float(joint_distance(again.quaternions[:, 1:22], out.poses).max()) < 1e-5
    before, after = _members(src), _members(saved)
    assert all(after[k] == before[k] for k in before if k != "poses.npy")


@pytest.mark.parametrize(
    "array, value, message",
    [
        ("poses", 1e308, "'poses' has a value of magnitude 1e+308"),
        ("trans", 1e300, "'trans' has a value of magnitude 1e+300"),
        ("betas", 1e30, "'betas' has a value of magnitude 1e+30"),
    ],
)
def test_values_beyond_any_real_clip_are_refused_naming_the_array(tmp_path, array, value, message):
    """Finite but absurd: 1e308 axis-angles made the eigen-solvers fail, 1e300 translations inf."""
    path = write_amass_file(tmp_path / "clip.npz", model="smpl", frames=3)
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    arrays[array] = np.full_like(arrays[array], value)
    np.savez(path, **arrays)
    with pytest.raises(AmassError, match=re.escape(message)):
        load_amass(path)
