"""BVH reading and writing on real motion capture: conventions, physics, round trips, bad files."""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path
from typing import List

import numpy as np
import pytest
import torch
from conftest import MOCAP_DATA
from scipy.spatial.transform import Rotation

from nrdf_manifolds.data import Motion, load_bvh, write_bvh
from nrdf_manifolds.errors import BvhError
from nrdf_manifolds.math.quaternion import qrotate, random_quaternion

CLIPS = Path(__file__).resolve().parent / "clips"
DATA = MOCAP_DATA
WALK_CLIP = CLIPS / "dataset-1_walk_normal_001.bvh"
BOW_CLIP = CLIPS / "dataset-1_bow_normal_001.bvh"
HAND_CLIP = CLIPS / "cube_med2_rightHand_first200.bvh"
SHIPPED = sorted(CLIPS.glob("*.bvh"))
# The full data set is used when it sits beside the repository; the shipped clips always.
DATA_FILES = sorted(DATA.glob("*/*.bvh")) if DATA.is_dir() else []
ALL_FILES = SHIPPED + DATA_FILES
# Every file's own checks: the shipped clips and every 8th data file in the fast suite, the rest
# with -m slow (CI runs both), so every clip is still read and checked by CI.
EVERY_FILE = SHIPPED + [p if k % 8 == 0 else pytest.param(p, marks=pytest.mark.slow) for k, p in enumerate(DATA_FILES)]
WALK_FILES = [WALK_CLIP] + [p for p in DATA_FILES if re.match(r"dataset-\d_walk", p.name)]
BODY_FILES = [p for p in ALL_FILES if p.name.startswith("dataset-")]

# Two bouncy walks (happy, active) leave the floor with both feet for a few frames: the lowest
# joint rises ~3.5 cm, so the std of its height is 1.03 and 1.11 cm with the right Euler
# convention (extrinsic angles give 8.1 and 14.9 cm). Every other walk clip stays under 1 cm.
FLOOR_STD_CM = {"dataset-1_walk_happy_002.bvh": 1.5, "dataset-2_walk-turn-right_active_001.bvh": 1.5}


def _id(path: Path) -> str:
    return f"{path.parent.name}/{path.name}"


@functools.lru_cache(maxsize=None)
def _load(path: Path) -> Motion:
    return load_bvh(path)


def _same_rotation(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Largest distance between a and the nearer of b, -b (q and -q are one rotation)."""
    return torch.minimum((a - b).norm(dim=-1), (a + b).norm(dim=-1)).max()


# ---------------------------------------------------------------------------- every file loads
def test_data_set_found_or_clips_only():
    assert len(SHIPPED) == 3
    if not DATA_FILES:  # shown in the -ra summary: every data-clip test below checks the shipped clips only
        pytest.skip(
            f"the motion capture data set is not on this machine ({DATA}): its 228 clips are not checked here, the repository's "
            "3 are; put the data there or set NRDF_MOCAP_DATA=FOLDER (CI has it and sets NRDF_REQUIRE_MOCAP_DATA=1, which fails "
            "instead of skipping)"
        )
    assert len(DATA_FILES) == 228, "bandai-1 (152) + bandai-2 (70) + hands (6)"


@pytest.mark.parametrize("path", EVERY_FILE, ids=_id)
def test_file_loads(path: Path):
    m = _load(path)
    frames = int(re.search(r"^Frames:\s*(\d+)", path.read_text(), re.M).group(1))
    body = path.name.startswith("dataset-")
    count = 22 if body else 17
    assert m.num_frames == frames > 0
    assert m.quaternions.shape == (frames, count, 4) and m.quaternions.dtype == torch.float32
    assert m.root_positions.shape == (frames, 3)
    assert torch.isfinite(m.quaternions).all() and torch.isfinite(m.root_positions).all()
    assert torch.allclose(m.quaternions.norm(dim=-1), torch.ones(()), atol=1e-6)
    assert (m.quaternions[..., 0] >= 0).all()
    assert m.fps == (30.0 if body else 120.0)
    assert m.skeleton.kind == ("body" if body else "hand")
    assert m.names[m.root_index] == ("Hips" if body else "WRIST")
    assert len(m.skeleton.prior_joints()) == (20 if body else 16)
    assert sorted(m.skeleton.end_sites) == sorted(
        m.skeleton.index(n)
        for n in (
            ("Head", "Hand_L", "Hand_R", "Toes_L", "Toes_R")
            if body
            else ("THUMB_IP_FE", "INDEX_DIP_FE", "MIDDLE_DIP_FE", "RING_DIP_FE", "PINKY_DIP_FE")
        )
    )
    if body:
        # joint_Root never turns (it translates along the floor in four short loops), so the
        # world position of Hips is the sum of their position channels.
        assert m.names[0] == "joint_Root" and m.skeleton.parents[:2] == (-1, 0)
        root, hips = m.channel_columns("joint_Root"), m.channel_columns("Hips")
        assert not m.values[:, [root[f"{a}rotation"] for a in "XYZ"]].any()
        expected = sum(m.values[:, [c[f"{a}position"] for a in "XYZ"]] for c in (root, hips))
        np.testing.assert_allclose(m.root_positions.numpy(), expected, atol=1e-4)


# ---------------------------------------------------------------------------- conventions
def _tiny_bvh(tmp_path: Path, root_channels: str, joint_channels: str, row: str, root_offset="5 5 5") -> Path:
    text = (
        "HIERARCHY\nROOT A\n{\n"
        f"  OFFSET {root_offset}\n  CHANNELS {root_channels}\n"
        "  JOINT B\n  {\n    OFFSET 0 1 0\n"
        f"    CHANNELS {joint_channels}\n"
        "    End Site\n    {\n      OFFSET 0 0 2\n    }\n  }\n}\n"
        f"MOTION\nFrames: 1\nFrame Time: 0.5\n{row}\n"
    )
    path = tmp_path / "tiny.bvh"
    path.write_text(text)
    return path


def test_euler_channels_are_intrinsic_in_listed_order(tmp_path):
    # "Zrotation Xrotation Yrotation" = Rz @ Rx @ Ry on column vectors. Rx(90) maps (0,1,0) to
    # (0,0,1), which Rz(90) leaves alone; the extrinsic reading Ry Rx Rz would give (-1,0,0).
    path = _tiny_bvh(
        tmp_path,
        "6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
        "3 Zrotation Xrotation Yrotation",
        "1 2 3 90 90 0 0 0 0",
    )
    m = load_bvh(path)
    pos = m.positions(torch.float64)[0]
    np.testing.assert_allclose(pos[0], [1, 2, 3], atol=1e-12)  # channels replace the OFFSET
    np.testing.assert_allclose(pos[1], [1, 2, 4], atol=1e-6)
    v = qrotate(m.quaternions[0, 0].double(), torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    np.testing.assert_allclose(v, [0, 0, 1], atol=1e-6)
    assert m.fps == 2.0 and m.root_index == 0 and m.skeleton.end_sites[1].tolist() == [0, 0, 2]


def test_any_channel_order_and_three_channel_root(tmp_path):
    # Root has rotations only (sits at its OFFSET); the joint mixes one position into rotations.
    path = _tiny_bvh(
        tmp_path,
        "3 Yrotation Xrotation Zrotation",
        "4 Xrotation Yposition Zrotation Yrotation",
        "0 0 90 0 3 0 0",
    )
    m = load_bvh(path)
    pos = m.positions(torch.float64)[0]
    np.testing.assert_allclose(pos[0], [5, 5, 5], atol=1e-12)
    # Root Rz(90) turns B's translation (0, 3, 0) (Yposition replaced the OFFSET's 1) to (-3, 0, 0).
    np.testing.assert_allclose(pos[1], [2, 5, 5], atol=1e-6)
    assert m.channels == (
        ("Yrotation", "Xrotation", "Zrotation"),
        ("Xrotation", "Yposition", "Zrotation", "Yrotation"),
    )
    np.testing.assert_allclose(m.root_positions[0], [5, 5, 5])


def _reference_positions(path: Path, frames: List[int]) -> np.ndarray:
    """Independent FK: a minimal parse plus products of scipy single-axis rotation matrices."""
    lines = path.read_text().splitlines()
    joints = []  # [parent, offset, channels]
    stack, last = [], None
    for i, line in enumerate(lines):
        tok = line.split()
        if not tok:
            continue
        if tok[0] in ("ROOT", "JOINT"):
            joints.append([stack[-1] if stack else -1, None, []])
            last = len(joints) - 1
        elif tok[0] == "End":
            last = None
        elif tok[0] == "{":
            stack.append(last)
        elif tok[0] == "}":
            stack.pop()
        elif tok[0] == "OFFSET" and last is not None:
            joints[last][1] = np.array(tok[1:4], dtype=float)
        elif tok[0] == "CHANNELS":
            joints[last][2] = tok[2:]
        elif tok[0] == "MOTION":
            break
    rows = [np.array(lines[i + 3 + f].split(), dtype=float) for f in frames]
    out = np.zeros((len(frames), len(joints), 3))
    for k, row in enumerate(rows):
        col, glob_rot, glob_pos = 0, [], []
        for parent, offset, channels in joints:
            local_rot, local_pos = np.eye(3), offset.copy()
            for ch in channels:
                axis = np.eye(3)["XYZ".index(ch[0])]
                if ch.endswith("position"):
                    local_pos["XYZ".index(ch[0])] = row[col]
                else:
                    local_rot = local_rot @ Rotation.from_rotvec(np.deg2rad(row[col]) * axis).as_matrix()
                col += 1
            parent_rot = glob_rot[parent] if parent >= 0 else np.eye(3)
            parent_pos = glob_pos[parent] if parent >= 0 else np.zeros(3)
            glob_rot.append(parent_rot @ local_rot)
            glob_pos.append(parent_pos + parent_rot @ local_pos)
        out[k] = glob_pos
    return out


@pytest.mark.parametrize("path", [WALK_CLIP, BOW_CLIP, HAND_CLIP] + DATA_FILES[::40] + DATA_FILES[-1:], ids=_id)
def test_fk_matches_independent_scipy_reference(path: Path):
    m = _load(path)
    frames = [0, m.num_frames // 2, m.num_frames - 1]
    expected = _reference_positions(path, frames)
    got = m.positions(torch.float64)[frames].numpy()
    np.testing.assert_allclose(got, expected, atol=1e-6)
    np.testing.assert_allclose(m.positions()[frames].numpy(), expected, atol=1e-3)  # float32


# ---------------------------------------------------------------------------- physical checks
@pytest.mark.parametrize("path", EVERY_FILE, ids=_id)
def test_bone_lengths_constant_over_frames(path: Path):
    m = _load(path)
    sk = m.skeleton
    lengths = sk.bone_lengths(m.positions(torch.float64)).numpy()
    # Bones whose translation comes from moving position channels (Hips, WRIST) change length.
    rigid = [j for j in range(len(sk)) if sk.parents[j] >= 0 and j != m.root_index]
    spread = lengths[:, rigid].max(0) - lengths[:, rigid].min(0)
    scale = lengths[:, rigid].max()
    assert spread.max() < 1e-9 * scale
    # Bandai's constant position channels differ from the OFFSETs by ~1e-5 cm of export noise.
    np.testing.assert_allclose(lengths[0, rigid], sk.bone_lengths()[rigid], atol=1e-4 * scale)


def _lowest_height(m: Motion) -> np.ndarray:
    """Per-frame minimum joint height (Y up), leaving out the fixed file root."""
    pos = m.positions().numpy()
    fixed = [m.skeleton.index("joint_Root")]
    moving = [j for j in range(len(m.skeleton)) if j not in fixed]
    return pos[:, moving, 1].min(axis=1)


@pytest.mark.parametrize("path", WALK_FILES, ids=_id)
def test_walking_feet_touch_the_floor(path: Path):
    m = _load(path)
    low = _lowest_height(m)
    assert low.std() < FLOOR_STD_CM.get(path.name, 1.0), f"lowest joint height std {low.std():.3f} cm"
    assert 0.0 < low.min() < 10.0  # toes a few cm above a floor at y = 0
    pos = m.positions().numpy()
    head, hips, feet = (pos[:, m.skeleton.index(n), 1].mean() for n in ("Head", "Hips", "Foot_L"))
    assert head > hips > feet, "Y is up"


def test_walk_clip_floor_contact_exact_numbers():
    # The shipped walk clip: measured 0.21 cm (5-8 cm for extrinsic readings of the same angles).
    assert _lowest_height(_load(WALK_CLIP)).std() < 0.3


@pytest.mark.parametrize("path", BODY_FILES[::10] + [WALK_CLIP, BOW_CLIP], ids=_id)
def test_left_and_right_limbs_have_equal_lengths(path: Path):
    m = _load(path)
    sk = m.skeleton
    for left, right in (("left_leg", "right_leg"), ("left_arm", "right_arm")):
        assert abs(sk.chain_length(left) - sk.chain_length(right)) < 0.01  # cm
    lengths = sk.bone_lengths(m.positions(torch.float64)).numpy()
    legs = [sum(lengths[:, sk.index(n)] for n in sk.groups[g][1:]) for g in ("left_leg", "right_leg")]
    assert np.abs(legs[0] - legs[1]).max() < 0.01
    assert 85.0 < legs[0].mean() < 100.0  # knee + shin + foot of an adult, in cm


# ---------------------------------------------------------------------------- writer
@pytest.mark.parametrize("path", [WALK_CLIP, HAND_CLIP], ids=_id)
def test_write_unchanged_round_trip(path: Path, tmp_path: Path):
    m = _load(path)
    out = write_bvh(path, tmp_path / "copy.bvh")
    again = load_bvh(out)
    assert again.header == m.header == path.read_text()[: len(m.header)]
    np.testing.assert_array_equal(again.values, m.values)
    assert torch.equal(again.root_positions, m.root_positions)
    assert _same_rotation(again.quaternions, m.quaternions) < 1e-6
    assert os.listdir(tmp_path) == ["copy.bvh"]


@pytest.mark.parametrize("path", [WALK_CLIP, HAND_CLIP], ids=_id)
def test_write_modified_rotations_round_trip(path: Path, tmp_path: Path):
    m = _load(path)
    joints = m.skeleton.prior_joints()
    idx = m.skeleton.indices(joints)
    new = random_quaternion(m.num_frames, len(joints), generator=torch.Generator().manual_seed(0))
    again = load_bvh(write_bvh(m, tmp_path / "modified.bvh", new, joints=joints))
    assert _same_rotation(again.quaternions[:, idx], new) < 1e-5
    kept = [j for j in range(len(m.skeleton)) if j not in idx]
    assert torch.equal(again.quaternions[:, kept], m.quaternions[:, kept])
    assert torch.equal(again.root_positions, m.root_positions)
    changed = {c for j in idx for n, c in m.channel_columns(j).items() if n.endswith("rotation")}
    same = [c for c in range(m.values.shape[1]) if c not in changed]
    np.testing.assert_array_equal(again.values[:, same], m.values[:, same])
    assert again.header == m.header


def test_write_all_joints_in_place_and_by_index(tmp_path: Path):
    target = tmp_path / "walk.bvh"
    target.write_bytes(WALK_CLIP.read_bytes())
    m = load_bvh(target)
    new = random_quaternion(m.num_frames, 1, generator=torch.Generator().manual_seed(1))
    write_bvh(target, target, new, joints=[m.skeleton.index("LowerLeg_L")])
    again = load_bvh(target)
    assert _same_rotation(again.quaternions[:, m.skeleton.index("LowerLeg_L")], new[:, 0]) < 1e-5
    full = write_bvh(again, tmp_path / "full.bvh", -again.quaternions)  # sign does not matter
    assert _same_rotation(load_bvh(full).quaternions, again.quaternions) < 1e-5
    assert sorted(os.listdir(tmp_path)) == ["full.bvh", "walk.bvh"]


def test_write_is_atomic(tmp_path: Path, monkeypatch):
    out = tmp_path / "out.bvh"
    out.write_text("old")

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        write_bvh(_load(WALK_CLIP), out)
    assert out.read_text() == "old"
    assert os.listdir(tmp_path) == ["out.bvh"]  # the temporary file is gone


def test_write_rejects_bad_quaternions(tmp_path: Path):
    m = _load(WALK_CLIP)
    with pytest.raises(ValueError, match=r"\(195, 22, 4\)"):
        write_bvh(m, tmp_path / "x.bvh", torch.ones(195, 21, 4))
    with pytest.raises(ValueError, match="non-zero"):
        write_bvh(m, tmp_path / "x.bvh", torch.zeros(195, 1, 4), joints=["Hips"])
    assert not list(tmp_path.iterdir())


# ---------------------------------------------------------------------------- malformed files
def _lines() -> List[str]:
    return WALK_CLIP.read_text().splitlines(keepends=True)


def _first(lines: List[str], prefix: str) -> int:
    return next(i for i, ln in enumerate(lines) if ln.strip().startswith(prefix))


def _replace_line(lines, i, new):
    return lines[:i] + [new] + lines[i + 1 :]


MOTION_AT = _first(_lines(), "MOTION")  # 0-based index; data starts 3 lines later
DATA_AT = MOTION_AT + 3


def _variants():
    ls = _lines()
    row = ls[DATA_AT + 4].split()
    yield "truncated motion", ls[:-10], len(ls) - 10
    yield "short motion line", _replace_line(ls, DATA_AT + 4, " ".join(row[:-1]) + "\n"), DATA_AT + 5
    yield "long motion line", _replace_line(ls, DATA_AT + 4, " ".join(row + ["0"]) + "\n"), DATA_AT + 5
    yield "non-numeric value", _replace_line(ls, DATA_AT + 7, " ".join(["abc"] + row[1:]) + "\n"), DATA_AT + 8
    yield "nan value", _replace_line(ls, DATA_AT + 9, " ".join(["nan"] + row[1:]) + "\n"), DATA_AT + 10
    yield "extra motion line", ls + [ls[-1]], len(ls) + 1
    ch = _first(ls, "CHANNELS")
    yield "unknown channel", _replace_line(ls, ch, ls[ch].replace("Zrotation", "Qrotation")), ch + 1
    yield "channel count", _replace_line(ls, ch, ls[ch].replace("CHANNELS 6", "CHANNELS 5")), ch + 1
    spine = _first(ls, "JOINT Spine")
    yield "duplicate joint name", _replace_line(ls, spine, ls[spine].replace("Spine", "Hips")), spine + 1
    yield "missing MOTION", ls[:MOTION_AT], MOTION_AT
    yield "missing opening brace", ls[:2] + ls[3:], 3
    last_close = MOTION_AT - 1
    yield "missing closing brace", ls[:last_close] + ls[last_close + 1 :], MOTION_AT
    yield "stray closing brace", ls[:MOTION_AT] + ["}\n"] + ls[MOTION_AT:], MOTION_AT + 1
    off = _first(ls, "OFFSET")
    yield "non-numeric OFFSET", _replace_line(ls, off, "  OFFSET 0 zero 0\n"), off + 1
    yield "bad frame count", _replace_line(ls, MOTION_AT + 1, "Frames: many\n"), MOTION_AT + 2
    yield "missing frame time", _replace_line(ls, MOTION_AT + 2, "\n"), None
    yield "no HIERARCHY", ls[1:], 1
    yield "empty file", [], None


@pytest.mark.parametrize("name,lines,line_no", list(_variants()), ids=[v[0] for v in _variants()])
def test_malformed_file_raises_with_line_number(name, lines, line_no, tmp_path: Path):
    path = tmp_path / "bad.bvh"
    path.write_text("".join(lines))
    with pytest.raises(BvhError) as info:
        load_bvh(path)
    message = str(info.value)
    assert isinstance(info.value, ValueError)
    assert str(path) in message
    found = re.search(r"line (\d+)", message)
    assert found, message
    if line_no is not None:
        assert int(found.group(1)) == line_no, message


# ---------------------------------------------------------------------------- per-joint translations
def test_non_root_position_channels_replace_the_offset_frame_by_frame(tmp_path):
    """A joint with its own translation channels (Bandai's joint_Root, here B)
    is where its channels put it, not at its OFFSET, in every frame."""
    text = (
        "HIERARCHY\nROOT A\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition Zposition\n"
        "  JOINT B\n  {\n    OFFSET 0 10 0\n    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        "    JOINT C\n    {\n      OFFSET 0 5 0\n      CHANNELS 3 Zrotation Xrotation Yrotation\n"
        "      End Site\n      {\n        OFFSET 0 1 0\n      }\n    }\n  }\n}\n"
        "MOTION\nFrames: 2\nFrame Time: 0.5\n"
        "0 0 0 0 10 0 0 0 0 0 0 0\n"
        "100 0 0 7 20 3 90 0 0 0 0 0\n"
    )
    path = tmp_path / "moving.bvh"
    path.write_text(text)
    m = load_bvh(path)
    pos = m.positions(torch.float64)
    np.testing.assert_allclose(pos[1, 0], [100, 0, 0], atol=1e-12)
    np.testing.assert_allclose(pos[1, 1], [107, 20, 3], atol=1e-12)  # B's channels, not A + OFFSET (0, 10, 0)
    np.testing.assert_allclose(pos[1, 2], [102, 20, 3], atol=1e-9)  # B turned 90 deg about z: C's (0, 5, 0) -> (-5, 0, 0)
    assert m.root_index == 1  # B moves under a moving A: B carries the clip (Bandai's Hips)
    np.testing.assert_allclose(m.root_positions, pos[:, 1].float())
    # the rest offsets alone put B 7 cm / 10 cm off: what skeleton.forward_kinematics gives
    rest = m.skeleton.forward_kinematics(m.quaternions.double(), pos[:, 0])
    assert float((rest[1, 1] - pos[1, 1]).norm()) > 12


def test_positions_with_other_rotations_and_root_positions(tmp_path):
    m = load_bvh(WALK_CLIP)
    file = m.positions(torch.float64)
    np.testing.assert_allclose(m.positions(torch.float64, quaternions=m.quaternions, root_positions=m.root_positions), file, atol=1e-3)
    shift = torch.tensor([10.0, 0.0, -5.0])
    moved = m.positions(torch.float64, root_positions=file[:, m.root_index] + shift)
    below = [j for j in range(len(m.skeleton)) if j == m.root_index or m.root_index in m.skeleton.ancestors(j)]
    np.testing.assert_allclose(moved[:, below] - file[:, below], shift.double().expand(m.num_frames, len(below), 3), atol=1e-9)
    others = [j for j in range(len(m.skeleton)) if j not in below]  # joint_Root stays where the file puts it
    assert others == [0] and torch.equal(moved[:, others], file[:, others])
    with pytest.raises(ValueError, match="root_positions must have shape"):
        m.positions(root_positions=shift)


def test_write_bvh_round_trips_root_positions_and_every_translation_channel(tmp_path):
    m = load_bvh(WALK_CLIP)
    # joint_Root translating on its own, as in four Bandai loops: its channels are columns 0-2
    values = m.values.copy()
    values[:, 2] = np.linspace(0, 150, m.num_frames)
    moving = tmp_path / "moving.bvh"
    write_bvh(Motion(**{**m.__dict__, "values": values}), moving)
    src = load_bvh(moving)
    assert src.root_index == 1 and float(src.positions()[:, 0, 2].max()) == pytest.approx(150, abs=1e-3)
    target = src.root_positions.double() + torch.tensor([0.0, 2.0, 30.0])
    out = write_bvh(src, tmp_path / "out.bvh", quaternions=src.quaternions[:, 2:], joints=src.names[2:], root_positions=target)
    back = load_bvh(out)
    torch.testing.assert_close(back.root_positions.double(), target, atol=1e-4, rtol=0)
    positions = [c for j in range(len(src.skeleton)) for n, c in src.channel_columns(j).items() if n.endswith("position")]
    changed = [c for c in positions if not np.array_equal(back.values[:, c], src.values[:, c])]
    assert changed == [6, 7, 8]  # Hips' position channels; every other joint's translation kept exactly
    assert np.array_equal(back.values[:, :6], src.values[:, :6])
    torch.testing.assert_close(back.positions()[:, 1], target.float(), atol=1e-3, rtol=0)


def test_a_joint_without_three_rotation_channels_cannot_be_written(tmp_path):
    from nrdf_manifolds.data.bvh import check_rotation_channels

    path = _tiny_bvh(tmp_path, "6 Xposition Yposition Zposition Zrotation Xrotation Yrotation", "1 Zrotation", "0 0 0 0 0 0 30")
    m = load_bvh(path)
    check_rotation_channels(m, ["A"])
    with pytest.raises(BvhError, match="joint 'B' has 1 rotation channels"):
        check_rotation_channels(m, ["B"])
    with pytest.raises(BvhError, match="joint 'B' has 1 rotation channels"):
        write_bvh(m, tmp_path / "out.bvh", quaternions=m.quaternions[:, 1:], joints=["B"])
    assert not (tmp_path / "out.bvh").exists()


@pytest.mark.parametrize("value, where", [("1e250", "motion value"), ("-1e200", "motion value"), ("1e308", "OFFSET")])
def test_a_value_beyond_any_real_clip_is_refused_at_parse(tmp_path, value, where):
    """Root positions of 1e200 cm parse as float64 but are written back as float32 inf: refused
    with the file and line, as NaN is."""
    text = WALK_CLIP.read_text()
    lines = text.splitlines(keepends=True)
    if where == "OFFSET":
        k = next(i for i, line in enumerate(lines) if line.strip().startswith("OFFSET"))
        lines[k] = f"OFFSET {value} 0 0\n"
    else:
        k = next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 1
        lines[k] = " ".join([value] + lines[k].split()[1:]) + "\n"
    path = tmp_path / "huge.bvh"
    path.write_text("".join(lines))
    with pytest.raises(BvhError, match=rf"huge.bvh, line {k + 1}: out-of-range \(\|v\| > 1e\+09\) {where}"):
        load_bvh(path)


def test_a_bvh_that_is_a_device_or_too_large_is_refused_before_reading(tmp_path, monkeypatch):
    link = tmp_path / "zero.bvh"
    link.symlink_to("/dev/zero")
    with pytest.raises(BvhError, match="zero.bvh: not a regular file"):
        load_bvh(link)
    import nrdf_manifolds.data.bvh as bvh

    monkeypatch.setattr(bvh, "MAX_BYTES", 1000)
    with pytest.raises(BvhError, match="larger than 1000 bytes"):
        load_bvh(WALK_CLIP)
