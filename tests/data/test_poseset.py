"""Pose sets on real data: construction, re-centring, resampling, files and the shipped assets."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import MOCAP_DATA

from nrdf_manifolds.data import load_bvh
from nrdf_manifolds.data.poseset import (
    ASSETS,
    PoseSet,
    angle_percentiles,
    read_splits,
    resample,
    select_joints,
)
from nrdf_manifolds.errors import PoseSetError
from nrdf_manifolds.files import arrays_digest
from nrdf_manifolds.math import joint_distance, pose_distance

CLIPS = Path(__file__).resolve().parent / "clips"
BODY_CLIPS = [CLIPS / "dataset-1_walk_normal_001.bvh", CLIPS / "dataset-1_bow_normal_001.bvh"]
HAND_CLIP = CLIPS / "cube_med2_rightHand_first200.bvh"
SHARED = MOCAP_DATA
ASSET_DIR = Path(__file__).resolve().parents[2] / "nrdf_manifolds" / "assets"


@pytest.fixture(scope="module")
def body() -> PoseSet:
    return PoseSet.from_bvh(BODY_CLIPS, split="train")


def test_built_from_clips(body):
    frames = [load_bvh(p).num_frames for p in BODY_CLIPS]
    assert len(body) == sum(frames) and body.num_joints == 20
    assert body.quaternions.dtype == torch.float32 and body.quaternions.shape == (sum(frames), 20, 4)
    assert body.clips == tuple(p.stem for p in BODY_CLIPS)
    assert np.bincount(body.clip_ids).tolist() == frames
    assert body.frame_ids[: frames[0]].tolist() == list(range(frames[0]))
    assert "Hips" not in body.joint_names and "joint_Root" not in body.skeleton.names
    assert body.skeleton.names[0] == "Hips"  # the fixed file root is dropped, Hips is the root
    motion = load_bvh(BODY_CLIPS[0])
    torch.testing.assert_close(select_joints(motion, body.joint_names), body.quaternions[: frames[0]])


def test_recentering_is_an_isometry_and_leaves_the_cut_locus(body):
    centred = body.recenter()
    assert centred.recentered and not body.recentered
    g = torch.Generator().manual_seed(0)
    i, j = torch.randint(len(body), (2, 500), generator=g)
    for norm in ("l1", "l2"):
        torch.testing.assert_close(
            pose_distance(centred.quaternions[i], centred.quaternions[j], norm),
            pose_distance(body.quaternions[i], body.quaternions[j], norm),
            atol=2e-5,
            rtol=1e-5,
        )
    torch.testing.assert_close(
        joint_distance(centred.local_quaternions(), body.quaternions),
        torch.zeros(len(body), 20),
        atol=5e-4,
        rtol=0,
    )
    leg = body.joint_names.index("UpperLeg_L")
    before, after = angle_percentiles(body.quaternions), angle_percentiles(centred.quaternions)
    assert before[leg, 0] > 150 and after[leg, 0] < 60  # medians, degrees
    assert float(centred.quaternions[..., 0].min()) > 0.0  # nothing left at w = 0 ... or below
    assert "UpperLeg_L" in centred.angle_report()


def test_recenter_with_a_given_reference(body):
    ref = body.recenter().reference
    again = body.recenter(ref)
    torch.testing.assert_close(again.quaternions, body.recenter().quaternions)
    with pytest.raises(PoseSetError, match=r"\(20, 4\)"):
        body.recenter(torch.randn(3, 4))


def test_save_load_round_trip(body, tmp_path):
    centred = body.recenter()
    path = centred.save(tmp_path / "set.npz")
    back = PoseSet.load(path)
    torch.testing.assert_close(back.quaternions, centred.quaternions)
    torch.testing.assert_close(back.reference, centred.reference)
    torch.testing.assert_close(back.display_rotation, centred.display_rotation)
    assert back.joint_names == centred.joint_names and back.clips == centred.clips and back.recentered
    assert back.skeleton.names == centred.skeleton.names and back.skeleton.parents == centred.skeleton.parents
    np.testing.assert_array_equal(back.clip_ids, centred.clip_ids)
    assert back.fps == 30 and back.split == "train"
    # No pickled object in the archive: everything loads with allow_pickle=False.
    with np.load(path, allow_pickle=False) as data:
        assert all(data[k].dtype != object for k in data.files)


def _edit(path: Path, out: Path, rehash: bool = True, **changes) -> Path:
    """A copy of a pose set file with arrays changed; ``rehash`` recomputes its checksum (an edit
    by a tool that knows the format), so that what remains to refuse it are the invariants."""
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    for key, fn in changes.items():
        arrays[key] = fn(arrays[key])
    if rehash:
        try:
            meta = json.loads(str(arrays["meta"]))
        except ValueError:
            meta = None  # the edit broke the JSON: nothing to rehash
        if isinstance(meta, dict):
            meta["sha256"] = arrays_digest({k: v for k, v in arrays.items() if k != "meta"}, meta)
            arrays["meta"] = np.array(json.dumps(meta))
    np.savez(out, **arrays)
    return out


@pytest.mark.parametrize(
    "edit, message",
    [
        ({"quaternions": lambda q: q * 2}, "not unit"),
        ({"quaternions": lambda q: q[:, :5]}, r"shape \(N, K=20, 4\)"),
        ({"quaternions": lambda q: np.where(np.arange(q.size).reshape(q.shape) == 7, np.nan, q)}, "NaN"),
        ({"clip_ids": lambda c: c + 100}, "clip_ids"),
        ({"meta": lambda m: np.array(str(m).replace('"parents": [-1, 0', '"parents": [-1, 2'))}, "parent"),
        ({"meta": lambda m: np.array(str(m)[:-10])}, "corrupted metadata"),
        ({"meta": lambda m: np.array(str(m).replace("nrdf_manifolds.PoseSet", "other"))}, "not a pose set"),
    ],
    ids=["non-unit", "shape", "nan", "clip ids", "cycle", "truncated json", "format"],
)
def test_edited_files_are_rejected_with_a_clear_error(body, tmp_path, edit, message):
    good = body.save(tmp_path / "good.npz")
    # metadata that is not a pose set's is refused before its checksum is looked at
    first = message if message in ("corrupted metadata", "not a pose set") else "edited .checksum does not match"
    with pytest.raises(PoseSetError, match=first):
        PoseSet.load(_edit(good, tmp_path / "edited.npz", rehash=False, **edit))
    bad = _edit(good, tmp_path / "bad.npz", **edit)
    with pytest.raises(PoseSetError, match=message):
        PoseSet.load(bad)


def _flip_recentered(m):
    return np.array(str(m).replace('"recentered": true', '"recentered": false'))


def test_a_flipped_recentered_flag_or_a_missing_checksum_is_refused(body, tmp_path):
    """With ``recentered`` flipped, the stored rotations would be read as BVH
    rotations (every pose drawn and projected wrong)."""
    good = body.recenter().save(tmp_path / "good.npz")
    with pytest.raises(PoseSetError, match="edited .checksum does not match"):
        PoseSet.load(_edit(good, tmp_path / "flipped.npz", rehash=False, meta=_flip_recentered))
    with pytest.raises(PoseSetError, match="reference is not the identity but the set is not re-centred"):
        PoseSet.load(_edit(good, tmp_path / "flipped-rehashed.npz", meta=_flip_recentered))
    no_sum = _edit(
        good,
        tmp_path / "old.npz",
        rehash=False,
        meta=lambda m: np.array(json.dumps({k: v for k, v in json.loads(str(m)).items() if k != "sha256"})),
    )
    with pytest.raises(PoseSetError, match="no checksum"):
        PoseSet.load(no_sum)
    assert PoseSet.load(good).recentered


def test_truncated_missing_and_foreign_files(body, tmp_path):
    good = body.save(tmp_path / "good.npz")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(PoseSetError, match="not a readable pose set"):
        PoseSet.load(truncated)
    with pytest.raises(PoseSetError, match="no such pose set"):
        PoseSet.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(PoseSetError, match="missing arrays"):
        PoseSet.load(tmp_path / "other.npz")


def test_failed_save_keeps_the_old_file(body, tmp_path, monkeypatch):
    path = body.save(tmp_path / "set.npz")
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(RuntimeError):
        body.subset([0, 1]).save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["set.npz"]


def test_resample_hand_clip():
    motion = load_bvh(HAND_CLIP)
    assert motion.fps == 120
    q = motion.quaternions
    quarter = resample(q, 120, 30)
    assert quarter.shape[0] == (q.shape[0] - 1) // 4 + 1
    torch.testing.assert_close(joint_distance(quarter, q[::4]), torch.zeros(quarter.shape[:2]), atol=1e-3, rtol=0)
    doubled = resample(q[:10], 120, 240)
    assert doubled.shape[0] == 19
    mid = joint_distance(doubled[1::2], q[:9])
    torch.testing.assert_close(mid, joint_distance(q[:9], q[1:10]) / 2, atol=1e-3, rtol=0)
    hand = PoseSet.from_bvh([HAND_CLIP], fps=30)
    assert hand.num_joints == 16 and len(hand) == quarter.shape[0] and hand.fps == 30


def test_from_motions_rejects_mixed_skeletons():
    with pytest.raises(PoseSetError, match="skeleton differs"):
        PoseSet.from_bvh([BODY_CLIPS[0], HAND_CLIP])


def test_read_splits(tmp_path):
    (tmp_path / "s.tsv").write_text("file\tsplit\na.bvh\ttrain\nb.bvh\tval\n")
    assert read_splits(tmp_path / "s.tsv") == {"a.bvh": "train", "b.bvh": "val"}
    (tmp_path / "bad.tsv").write_text("name,split\n")
    with pytest.raises(PoseSetError, match="'file' and 'split'"):
        read_splits(tmp_path / "bad.tsv")


@pytest.mark.parametrize("name", ASSETS)
def test_shipped_assets_load_and_are_consistent(name):
    poses = PoseSet.from_asset(name)
    kind, split = name.split("-")
    assert poses.split == split and poses.recentered and poses.fps == 30
    assert poses.num_joints == (20 if kind == "body" else 16)
    assert poses.skeleton.kind == kind and len(poses) > 900
    train = PoseSet.from_asset(f"{kind}-train")
    torch.testing.assert_close(poses.reference, train.reference)  # one frame for all sets of a kind
    assert angle_percentiles(poses.quaternions)[:, 0].max() < 60


def test_assets_stay_small_and_carry_attribution():
    total = sum((ASSET_DIR / f"{n}.npz").stat().st_size for n in ASSETS)
    assert total < 25e6
    text = (ASSET_DIR / "ATTRIBUTION.md").read_text()
    assert "CC BY-NC" in text and "Bandai Namco" in text and "ManipNet" in text


def test_unknown_asset():
    with pytest.raises(PoseSetError, match="shipped: body-train"):
        PoseSet.from_asset("cat-train")


def test_body_train_asset_matches_its_source_clips():
    # The repository's two Bandai clips are in bandai-1's training split: the asset holds their
    # frames, re-centred, and gives their rotations back.
    poses = PoseSet.from_asset("body-train")
    assert len(poses.clips) == 130 and poses.split == "train"
    for path in BODY_CLIPS:
        c = poses.clips.index(path.stem)
        motion = load_bvh(path)
        local = poses.subset(np.flatnonzero(poses.clip_ids == c)).local_quaternions()
        assert local.shape[0] == motion.num_frames
        torch.testing.assert_close(
            joint_distance(local, select_joints(motion, poses.joint_names)),
            torch.zeros(local.shape[:2]),
            atol=5e-4,
            rtol=0,
        )
    assert json.dumps(poses.provenance)  # provenance is plain JSON
    assert zipfile.is_zipfile(ASSET_DIR / "body-train.npz")


def test_concatenate_keeps_poses_clips_and_order():
    a = PoseSet.from_bvh(BODY_CLIPS[:1], split="train", recenter=True)
    b = PoseSet.from_bvh(BODY_CLIPS[1:], split="val").recenter(a.reference)
    both = PoseSet.concatenate([a, b])
    assert len(both) == len(a) + len(b) and both.split == "train+val" and both.clips == a.clips + b.clips
    torch.testing.assert_close(both.quaternions, torch.cat([a.quaternions, b.quaternions]), rtol=0, atol=0)
    assert both.clip_ids.tolist() == a.clip_ids.tolist() + (b.clip_ids + len(a.clips)).tolist()
    assert both.provenance["concatenated"] == [dict(a.provenance), dict(b.provenance)]
    assert both.frame_ids.tolist() == a.frame_ids.tolist() + b.frame_ids.tolist()
    assert PoseSet.concatenate([a]) is a


def test_concatenate_refuses_mismatched_sets(body):
    hand = PoseSet.from_bvh([HAND_CLIP], split="train")
    with pytest.raises(PoseSetError, match="different joints"):
        PoseSet.concatenate([body, hand])
    with pytest.raises(PoseSetError, match="re-centred differently"):
        PoseSet.concatenate([body, body.recenter()])
    with pytest.raises(PoseSetError, match="frame rates"):
        PoseSet.concatenate([body, resample_set(body)])
    with pytest.raises(PoseSetError, match="at least one"):
        PoseSet.concatenate([])


def resample_set(s: PoseSet) -> PoseSet:
    from dataclasses import replace

    return replace(s, fps=s.fps / 2)


def test_complex_poses_or_float_indices_are_refused_not_cast(body):
    """A cast to float32 / int32 would keep the real part of complex rotations (with a mere
    warning) and turn NaN clip ids into arbitrary ones."""
    fields = {k: getattr(body, k) for k in ("skeleton", "joint_names", "clips", "clip_ids", "frame_ids", "fps")}
    with pytest.raises(PoseSetError, match="quaternions must be real"):
        PoseSet(quaternions=body.quaternions.numpy() + 0j, **fields)
    with pytest.raises(PoseSetError, match="clip_ids must be integers"):
        PoseSet(quaternions=body.quaternions, **{**fields, "clip_ids": body.clip_ids.astype(np.float64)})
    with pytest.raises(PoseSetError, match="display_rotation should be one finite unit quaternion"):
        PoseSet(quaternions=body.quaternions, **fields, display_rotation=torch.full((4,), float("nan")))


def test_the_readers_take_a_single_path(tmp_path):
    """One path, as str or Path, is one file (not read character by character)."""
    from conftest import write_amass_file

    for given in (BODY_CLIPS[0], str(BODY_CLIPS[0])):
        one = PoseSet.from_bvh(given)
        assert one.clips == (BODY_CLIPS[0].stem,) and len(one) == load_bvh(BODY_CLIPS[0]).num_frames
    clip = write_amass_file(tmp_path / "clip.npz", frames=5)
    for given in (clip, str(clip)):
        amass = PoseSet.from_amass(given)
        assert amass.clips == ("clip",) and len(amass) == 5 and amass.num_joints == 21
