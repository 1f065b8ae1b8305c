"""``tasks.denoise``: a clip, a pose set or a tensor in, the same kind out, in the input's frame."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

import nrdf_manifolds.tasks.denoising as denoising
from nrdf_manifolds import denoise, load_prior
from nrdf_manifolds.data import Motion, PoseSet, load_bvh, write_bvh
from nrdf_manifolds.errors import CheckpointError, NRDFError
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.math import canonicalize
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.optim import project

pytestmark = pytest.mark.usefixtures("one_torch_thread")

WALK = Path(__file__).resolve().parents[1] / "data" / "clips" / "dataset-1_walk_normal_001.bvh"


@pytest.fixture(scope="module")
def body() -> NRDF:
    return load_prior("body")


def _corrupt(prior: NRDF, clean: torch.Tensor, seed: int = 0) -> torch.Tensor:
    noisy = sample(
        prior.recenter(clean),
        clean.shape[0],
        generator=torch.Generator().manual_seed(seed),
        sources=torch.arange(clean.shape[0]),
        sigma=0.3,
    )
    return prior.uncenter(noisy.poses)


@pytest.mark.slow  # seconds (a training or a whole clip's fit): CI runs it with -m slow
def test_a_clip_comes_back_as_a_clip_with_only_the_prior_joints_changed(body, tmp_path):
    motion = load_bvh(WALK)
    noisy = _corrupt(body, body.select(motion)[:12])
    clip = motion.with_rotations(torch.cat((noisy, body.select(motion)[12:])), list(body.joint_names))
    out = denoise(clip, body)
    assert isinstance(out.output, Motion) and out.poses.shape == (motion.num_frames, 20, 4)
    assert float(out.distances[:12].median()) < 0.1 * float(out.distances_before[:12].median())
    others = [j for j, n in enumerate(motion.names) if n not in body.joint_names]
    assert torch.equal(out.output.quaternions[:, others], clip.quaternions[:, others])
    assert torch.equal(out.output.root_positions, clip.root_positions)
    # the returned clip holds the projected rotations, and saving it is write_bvh of them
    torch.testing.assert_close(body.select(out.output), canonicalize(out.poses), atol=1e-6, rtol=0)
    saved = out.save(tmp_path / "a.bvh")
    write_bvh(clip, tmp_path / "b.bvh", quaternions=out.poses, joints=list(body.joint_names))
    assert saved.read_bytes() == (tmp_path / "b.bvh").read_bytes()


def test_the_same_poses_as_project_with_the_defaults(body):
    clean = body.select(load_bvh(WALK))[:16]
    noisy = _corrupt(body, clean, seed=1)
    out = denoise(noisy, body)
    ref = project(body, noisy)
    assert torch.equal(out.poses, ref.poses.float())
    assert torch.equal(out.steps, ref.steps) and out.method == "rdfgrad" and out.settings == ref.settings
    assert isinstance(out.output, torch.Tensor)


def test_a_pose_set_comes_back_in_its_stored_frame(tmp_path):
    hand = load_prior("hand")
    val = PoseSet.from_asset("hand-val").subset(slice(0, 20))
    noisy = replace(val, quaternions=val.to_stored(_corrupt(hand, val.local_quaternions())))
    out = denoise(noisy, hand, max_steps=30)
    assert isinstance(out.output, PoseSet) and out.output.recentered
    torch.testing.assert_close(out.output.local_quaternions(), canonicalize(out.poses), atol=2e-6, rtol=0)
    path = out.save(tmp_path / "d.npz")
    assert len(PoseSet.load(path)) == 20
    with pytest.raises(NRDFError, match="a pose set is written, use a .npz name"):
        out.save(tmp_path / "d.bvh")


def test_paths_are_read_by_extension_and_bad_inputs_named(body, tmp_path):
    out = denoise(str(WALK), "body", max_steps=2)
    assert isinstance(out.output, Motion)
    with pytest.raises(NRDFError, match="no such input file"):
        denoise(tmp_path / "none.bvh", body)
    (tmp_path / "x.txt").write_text("1")
    with pytest.raises(NRDFError, match=r"reads a BVH clip \(.bvh\) or a pose set \(.npz\)"):
        denoise(tmp_path / "x.txt", body)
    with pytest.raises(NRDFError, match="the model takes 20"):
        denoise(PoseSet.from_asset("hand-val"), body)
    with pytest.raises(NRDFError, match="no poses"):
        denoise(torch.zeros(0, 20, 4), body)
    with pytest.raises(TypeError, match="alhpa"):
        denoise(torch.zeros(0, 20, 4), body, alhpa=5.0)
    with pytest.raises(TypeError, match="momentum= applies to method 'rsgd'"):
        denoise(body.select(load_bvh(WALK))[:2], body, momentum=0.5)


def test_pymanopt_methods_project_a_few_poses_per_call(body, monkeypatch):
    sizes = []

    def recording(model, poses, **options):
        sizes.append(poses.shape[0])
        return project(model, poses, **options)

    monkeypatch.setattr(denoising, "project", recording)
    poses = body.select(load_bvh(WALK))[:20]
    denoise(poses, body, method="pymanopt-sd", max_steps=1)
    assert sizes == [8, 8, 4]
    sizes.clear()
    denoise(poses, body, max_steps=1, batch_size=7)
    assert sizes == [7, 7, 6]


def test_load_prior_takes_a_name_or_a_folder(tmp_path, body):
    folder = body.save(tmp_path / "mine")
    again = load_prior(folder)
    assert again.joint_names == body.joint_names and again.skeleton.names == body.skeleton.names  # save() keeps the skeleton
    assert all(torch.equal(a, b) for a, b in zip(again.state_dict().values(), body.state_dict().values()))
    assert load_prior(str(folder)).num_joints == 20
    with pytest.raises(CheckpointError, match="not a shipped prior"):
        load_prior("bodyy")
