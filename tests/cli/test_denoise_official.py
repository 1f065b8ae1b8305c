"""``nrdf denoise --model official:FOLDER`` on an AMASS-format clip (synthetic: no AMASS file may be
shipped) with the reference fixture's weights: a valid AMASS file in which only the 21 body joints'
axis-angle changed; ``nrdf generate`` and ``nrdf ik`` with it."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import write_amass_file

from nrdf_manifolds.cli import main
from nrdf_manifolds.data import load_amass
from nrdf_manifolds.model import load_prior

pytestmark = pytest.mark.usefixtures("one_torch_thread")

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "official"


@pytest.mark.parametrize("model", ["smplh", "smplx"])
def test_denoise_an_amass_clip_with_the_official_prior(tmp_path, capsys, model):
    src = write_amass_file(tmp_path / "clip_poses.npz", model=model, frames=10, seed=7)
    out = tmp_path / "denoised.npz"
    assert main(["denoise", str(src), "--model", f"official:{FIXTURE}", "--out", str(out), "--quiet", "--max-steps", "20"]) == 0
    assert "median f" in capsys.readouterr().out
    before, after = np.load(src, allow_pickle=False), np.load(out, allow_pickle=False)
    assert sorted(before.files) == sorted(after.files)
    for name in before.files:
        if name not in ("poses", "pose_body"):
            assert before[name].tobytes() == after[name].tobytes() and before[name].dtype == after[name].dtype, name
    p0, p1 = before["poses"], after["poses"]
    assert p1.shape == p0.shape and p1.dtype == p0.dtype
    assert p0[:, :3].tobytes() == p1[:, :3].tobytes()  # root orientation
    assert p0[:, 66:].tobytes() == p1[:, 66:].tobytes()  # hands (SMPL-H), jaw, eyes and hands (SMPL-X)
    assert not np.array_equal(p0[:, 3:66], p1[:, 3:66])
    if model == "smplx":
        assert np.array_equal(after["pose_body"], p1[:, 3:66])  # the release's copy kept consistent
    with zipfile.ZipFile(out) as zf:
        assert zf.testzip() is None
    prior = load_prior(f"official:{FIXTURE}")
    with torch.no_grad():
        f0 = prior(prior.select(load_amass(src)))
        f1 = prior(prior.select(load_amass(out)))
    assert float(f1.median()) < 0.5 * float(f0.median())


def test_a_bad_official_folder_is_one_error_line(tmp_path, capsys):
    src = write_amass_file(tmp_path / "clip_poses.npz", model="smplh", frames=3, seed=1)
    out = tmp_path / "denoised.npz"
    assert main(["denoise", str(src), "--model", f"official:{tmp_path / 'missing'}", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("nrdf denoise: error:") and "no such folder" in err[0]
    assert not out.exists()


def test_generate_and_ik_take_the_official_prior(tmp_path, capsys):
    from nrdf_manifolds.data.poseset import PoseSet
    from nrdf_manifolds.model.official import OFFICIAL_JOINTS

    out = tmp_path / "generated.npz"
    assert (
        main(
            [
                "generate",
                "--model",
                f"official:{FIXTURE}",
                "--init",
                "reference",
                "--n",
                "4",
                "--max-steps",
                "5",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    made = PoseSet.load(out)
    assert made.joint_names == OFFICIAL_JOINTS and made.quaternions.shape == (4, 21, 4)
    capsys.readouterr()
    # IK needs joint positions; the prior records no SMPL offsets, so the command says so in one line
    obs = tmp_path / "obs.npz"
    np.savez(obs, positions=np.zeros((22, 3)), visible=np.ones(22, dtype=bool))
    assert main(["ik", "--model", f"official:{FIXTURE}", "--observed", str(obs), "--out", str(tmp_path / "ik.npz"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("nrdf ik: error:") and "pass --body-model" in err[0]
    # with an SMPL body model's offsets (a synthetic one: SMPL's cannot be shipped) IK solves
    from conftest import write_body_model_file

    from nrdf_manifolds.cli.ik import _body_model_skeleton
    from nrdf_manifolds.math.quaternion import identity

    body = write_body_model_file(tmp_path / "smpl.npz", model="smpl")
    skeleton = _body_model_skeleton(body, None)
    rest = skeleton.forward_kinematics(identity(len(skeleton), dtype=torch.float64)).numpy()
    np.savez(obs, positions=rest, visible=np.ones(22, dtype=bool))
    out = tmp_path / "ik.npz"
    assert (
        main(
            [
                "ik",
                "--model",
                f"official:{FIXTURE}",
                "--body-model",
                str(body),
                "--observed",
                str(obs),
                "--out",
                str(out),
                "--hypotheses",
                "2",
                "--max-steps",
                "20",
                "--unit-cm",
                "100",
                "--quiet",
            ]
        )
        == 0
    )
    assert PoseSet.load(out).quaternions.shape == (2, 21, 4)
