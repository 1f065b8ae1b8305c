"""``nrdf fit`` end to end on keypoints made from a real clip, and its refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from nrdf_manifolds.cli import main
from nrdf_manifolds.data import load_bvh
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.tasks.fit.clips import clip_variables
from nrdf_manifolds.tasks.fit.synthetic import random_camera, synthetic_keypoints

pytestmark = pytest.mark.usefixtures("one_torch_thread")

WALK = Path(__file__).resolve().parents[1] / "data" / "clips" / "dataset-1_walk_normal_001.bvh"
T = 6


@pytest.fixture(scope="module")
def scene():
    body = NRDF.from_pretrained("body")
    clip = clip_variables(load_bvh(WALK), body.skeleton, body.joint_names)
    g = torch.Generator().manual_seed(3)
    truth = clip.positions[:T]
    cam = random_camera(truth, (300.0, 500.0), generator=g)
    kp, conf = synthetic_keypoints(truth, cam, noise_px=2.0, outliers=0.05, missing=0.1, generator=g)
    return body, clip, cam, kp, conf


def _write(path: Path, body, clip, cam, kp, conf, **extra) -> Path:
    arrays = {
        "keypoints": kp.numpy(),
        "confidence": conf.numpy(),
        "joints": np.array(body.skeleton.names),
        "intrinsics": cam.intrinsics.numpy(),
        "extrinsics": cam.extrinsics.numpy(),
        "root_rotation": clip.root_rotations[:T].numpy(),
        "root_translation": clip.root_positions[:T].numpy(),
        "init_rotations": clip.poses[:T].numpy(),
    }
    arrays.update(extra)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    np.savez(path, **arrays)
    return path


def test_fit_writes_the_fit_a_bvh_and_a_figure(tmp_path, scene, capsys):
    body, clip, cam, kp, conf = scene
    src = _write(tmp_path / "kp.npz", body, clip, cam, kp, conf)
    out, png = tmp_path / "fit.npz", tmp_path / "fit.png"
    assert main(["fit", str(src), "--out", str(out), "--png", str(png), "--bvh-template", str(WALK), "--max-steps", "40", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "px" in printed and "wrote" in printed and str(out.with_suffix(".bvh")) in printed
    with np.load(out) as f:
        assert f["rotations"].shape == (T, body.num_joints, 4) and f["positions"].shape == (T, len(body.skeleton), 3)
        assert tuple(f["joints"]) == body.skeleton.names and np.isfinite(f["reprojection_px"]).all()
        err = np.linalg.norm(f["positions"] - clip.positions[:T].numpy(), axis=-1).mean()
        np.testing.assert_allclose(f["root_translation"], clip.root_positions[:T].numpy(), atol=1e-4)  # given: held
    assert err < 5.0  # cm: from the true pose with small pixel noise the fit stays near it
    assert png.stat().st_size > 10_000
    motion = load_bvh(out.with_suffix(".bvh"))
    back = clip_variables(motion, body.skeleton, body.joint_names)
    with np.load(out) as f:
        np.testing.assert_allclose(back.positions.numpy(), f["positions"], atol=1e-2)  # the BVH is the fit


@pytest.mark.parametrize(
    "change, message",
    [
        ({"confidence": np.full((T, 21), 1.5)}, r"confidence should lie in \[0, 1\]"),
        ({"intrinsics": np.zeros((3, 3))}, "singular"),
        ({"joints": np.array(["Hips"] + ["Nope"] * 20)}, "twice"),
        ({"joints": np.array(["Hips", "Elbow_Z"] + [f"x{i}" for i in range(19)])}, "20 of the 21 keypoint joints are not in"),
        ({"keypoints": np.full((T, 21, 3), 1.0)}, r"keypoints should have shape \(N, 21, 2\)"),
        ({"root_rotation": np.zeros((T, 4))}, "unit quaternions"),
        ({"extra": np.zeros(3)}, "unknown arrays"),
    ],
)
def test_bad_keypoint_files_are_refused_in_one_line_and_nothing_is_written(tmp_path, scene, capsys, change, message):
    body, clip, cam, kp, conf = scene
    src = _write(tmp_path / "kp.npz", body, clip, cam, kp, conf, **change)
    out = tmp_path / "fit.npz"
    assert main(["fit", str(src), "--out", str(out), "--png", str(tmp_path / "f.png"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "nrdf fit: error:" in err
    assert __import__("re").search(message, err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kp.npz"]


def test_a_failing_figure_leaves_no_fit_behind(tmp_path, scene, monkeypatch, capsys):
    body, clip, cam, kp, conf = scene
    src = _write(tmp_path / "kp.npz", body, clip, cam, kp, conf)
    import nrdf_manifolds.viz as viz

    def broken(*a, **k):
        raise OSError(28, "No space left on device", str(tmp_path / "fit.png"))

    monkeypatch.setattr(viz, "save_figure", broken)
    assert (
        main(["fit", str(src), "--out", str(tmp_path / "fit.npz"), "--png", str(tmp_path / "fit.png"), "--max-steps", "2", "--quiet"]) == 2
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kp.npz"]
