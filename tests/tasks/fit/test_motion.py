"""Denoising a whole clip with the temporal term against per-frame projection, through denoise()."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from nrdf_manifolds import NRDF, PoseSet, load_bvh
from nrdf_manifolds.data import write_bvh
from nrdf_manifolds.errors import SettingError
from nrdf_manifolds.math.quaternion import qnormalize
from nrdf_manifolds.math.sphere import sphere_exp
from nrdf_manifolds.tasks import denoise
from nrdf_manifolds.tasks.fit import DEFAULT_FIT
from nrdf_manifolds.tasks.fit.clips import clip_variables
from nrdf_manifolds.tasks.fit.motion import has_positions

CLIP = Path(__file__).resolve().parents[2] / "data" / "clips" / "dataset-1_walk_normal_001.bvh"
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _accel(x: torch.Tensor) -> float:
    return float((x[2:] - 2 * x[1:-1] + x[:-2]).norm(dim=-1).mean())


@pytest.fixture(scope="module")
def noisy_clip(tmp_path_factory):
    body = NRDF.from_pretrained("body")
    motion = load_bvh(CLIP)
    clean = clip_variables(motion, body.skeleton, body.joint_names)
    g = torch.Generator().manual_seed(0)
    q = clean.poses
    v = 0.1 * torch.randn(q.shape, generator=g)
    v = v - (v * q).sum(-1, keepdim=True) * q
    noisy = qnormalize(sphere_exp(q, v))
    path = tmp_path_factory.mktemp("clip") / "noisy.bvh"
    write_bvh(motion, path, quaternions=noisy, joints=list(body.joint_names))
    return body, clean, path


@pytest.mark.slow  # two denoisings of a 195-frame clip
def test_the_temporal_term_is_the_default_for_a_clip_and_smooths_it(noisy_clip):
    body, clean, path = noisy_clip
    smooth = denoise(path, body)
    per_frame = denoise(path, body, temporal=0)
    assert smooth.temporal == DEFAULT_FIT.temporal_weight > 0 and per_frame.temporal == 0

    def positions(d):
        v = clip_variables(d.output, body.skeleton, body.joint_names)
        return v.positions

    a_smooth, a_frame = _accel(positions(smooth)), _accel(positions(per_frame))
    assert a_smooth < 0.5 * a_frame  # the per-frame projection keeps the jitter; the temporal term removes most of it
    err_smooth = float((positions(smooth) - clean.positions).norm(dim=-1).mean())
    err_frame = float((positions(per_frame) - clean.positions).norm(dim=-1).mean())
    assert err_smooth < err_frame  # closer to the clean clip as well
    out = load_bvh(path)
    torch.testing.assert_close(smooth.output.root_positions, out.root_positions)  # root motion kept


def test_projection_options_mean_per_pose_projection_and_pose_sets_refuse_the_temporal_term(noisy_clip):
    body, _, path = noisy_clip
    assert denoise(path, body, max_steps=5).temporal == 0
    with pytest.raises(SettingError, match="projection options"):
        denoise(path, body, temporal=1.0, max_steps=5)
    poses = PoseSet.from_asset("body-val")
    with pytest.raises(SettingError, match="not a sequence"):
        denoise(body.select(poses)[:5], body, temporal=1.0)
    assert denoise(body.select(poses)[:5], body).temporal == 0


def test_a_clip_without_joint_positions_has_no_temporal_term(noisy_clip, tmp_path):
    from conftest import write_amass_file

    from nrdf_manifolds.data import load_amass

    body, _, path = noisy_clip
    assert has_positions(load_bvh(path), body)
    amass = load_amass(write_amass_file(tmp_path / "clip.npz", model="smpl"))  # no body model: no offsets
    assert not has_positions(amass, body)


def test_denoise_motion_names_a_model_without_a_skeleton(noisy_clip):
    import copy

    from nrdf_manifolds.errors import PoseError
    from nrdf_manifolds.tasks.fit.motion import denoise_motion

    body, _, path = noisy_clip
    bare = copy.deepcopy(body)
    bare.skeleton = None  # a checkpoint that records no skeleton
    with pytest.raises(PoseError, match="needs the model's skeleton"):
        denoise_motion(bare, load_bvh(path))
