"""fit_motion on a real clip: exact recovery without a prior, the temporal term, every prior kind."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from nrdf_manifolds import NRDF, PoseSet, load_bvh
from nrdf_manifolds.baselines.direction import GradientPredictionPrior
from nrdf_manifolds.baselines.gan import GANSettings, fit_gan
from nrdf_manifolds.baselines.gmm import GMMSettings, fit_gmm
from nrdf_manifolds.baselines.vae import VAESettings, fit_vae
from nrdf_manifolds.errors import PoseError, SettingError
from nrdf_manifolds.math.quaternion import qnormalize
from nrdf_manifolds.math.sphere import sphere_exp
from nrdf_manifolds.tasks.fit import DEFAULT_FIT, FitSettings, Joints3D, Keypoints2D, PinholeCamera, Rotations, fit_motion
from nrdf_manifolds.tasks.fit.clips import clip_variables, local_root_rotation

CLIP = Path(__file__).resolve().parents[2] / "data" / "clips" / "dataset-1_walk_normal_001.bvh"
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def body():
    return NRDF.from_pretrained("body")


@pytest.fixture(scope="module")
def clip(body):
    return clip_variables(load_bvh(CLIP), body.skeleton, body.joint_names)


def _jitter(poses: torch.Tensor, sigma: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    v = sigma * torch.randn(poses.shape, generator=g)
    v = v - (v * poses).sum(-1, keepdim=True) * poses
    return qnormalize(sphere_exp(poses, v))


def _cameras(positions: torch.Tensor):
    centre = positions.reshape(-1, 3).mean(0)
    eyes = [centre + torch.tensor([400.0, 20.0, 0.0], dtype=torch.float64), centre + torch.tensor([0.0, 20.0, 400.0], dtype=torch.float64)]
    return [PinholeCamera.look_at(e, centre) for e in eyes]


def test_clip_variables_give_the_files_positions_back(body, clip):
    x = body.skeleton.forward_kinematics(
        body.skeleton.fill_rotations(clip.poses, body.joint_names).double(), clip.root_positions.double(), clip.root_rotations.double()
    )
    assert float((x - clip.positions).norm(dim=-1).max()) < 1e-3  # cm
    motion = load_bvh(CLIP)
    back = local_root_rotation(motion, body.skeleton.names[0], clip.root_rotations)
    assert torch.allclose(back.abs(), motion.quaternions[:, motion.skeleton.index("Hips")].abs(), atol=1e-5)


@pytest.mark.slow  # 400 iterations on two cameras (seconds)
def test_clean_keypoints_recover_a_known_pose_without_a_prior(body, clip):
    T = 3
    truth = clip.positions[:T]
    terms = [
        Keypoints2D.of(cam, range(len(body.skeleton)), cam.project(truth), torch.ones(T, len(body.skeleton))) for cam in _cameras(truth)
    ]
    start = _jitter(clip.poses[:T], 0.1, 0)
    res = fit_motion(
        body,
        terms,
        strategy="none",
        init_rotations=start,
        root_rotations=clip.root_rotations[:T],
        root_positions=clip.root_positions[:T],
        max_steps=400,
        tol=0.0,
        lr=0.01,
    )
    before = (
        (
            body.skeleton.forward_kinematics(
                body.skeleton.fill_rotations(start, body.joint_names).double(),
                clip.root_positions[:T].double(),
                clip.root_rotations[:T].double(),
            )
            - truth
        )
        .norm(dim=-1)
        .mean()
    )
    after = (res.positions.double() - truth).norm(dim=-1).mean()
    assert float(before) > 3.0 and float(after) < 0.3  # cm
    assert res.poses.shape == (T, body.num_joints, 4) and res.iterations == 400
    assert torch.equal(res.root_positions, clip.root_positions[:T])  # given: held


@pytest.mark.slow  # seconds (a training or a whole clip's fit): CI runs it with -m slow
def test_the_root_is_solved_from_a_shifted_start(body, clip):
    T = 3
    truth = clip.positions[:T]
    terms = [Joints3D.of(range(len(body.skeleton)), truth)]
    res = fit_motion(
        body,
        terms,
        strategy="none",
        init_rotations=clip.poses[:T],
        init_root_rotations=clip.root_rotations[:T],
        init_root_positions=clip.root_positions[:T] + torch.tensor([10.0, -5.0, 8.0]),
        max_steps=300,
        tol=0.0,
    )
    assert float((res.root_positions - clip.root_positions[:T]).norm(dim=-1).max()) < 0.5


def test_the_temporal_term_smooths_a_jittered_clip(body, clip):
    T = 40
    noisy = _jitter(clip.poses[:T], 0.08, 1)
    obs = [Rotations.of(noisy)]
    kw = dict(
        strategy="none", init_rotations=noisy, root_rotations=clip.root_rotations[:T], root_positions=clip.root_positions[:T], max_steps=150
    )

    def accel(x):
        return float((x[2:] - 2 * x[1:-1] + x[:-2]).norm(dim=-1).mean())

    free = fit_motion(body, obs, temporal_weight=0.0, **kw)
    smooth = fit_motion(body, obs, temporal_weight=10.0, **kw)
    truth_acc = accel(clip.positions[:T])
    assert accel(free.positions.double()) > 2 * truth_acc  # without it the jitter stays
    assert accel(smooth.positions.double()) < 0.5 * accel(free.positions.double())


@pytest.fixture(scope="module")
def train_poses(body):
    return body.select(PoseSet.from_asset("body-train"))[::20]


@pytest.mark.slow  # trains a small GMM and VAE (seconds)
def test_every_prior_kind_runs_or_is_refused(body, clip, train_poses):
    T = 4
    truth = clip.positions[:T]
    cam = _cameras(truth)[0]
    terms = [Keypoints2D.of(cam, range(len(body.skeleton)), cam.project(truth), torch.ones(T, len(body.skeleton)))]
    start = _jitter(clip.poses[:T], 0.15, 2)
    kw = dict(init_rotations=start, root_rotations=clip.root_rotations[:T], root_positions=clip.root_positions[:T], max_steps=20)
    gmm = fit_gmm(train_poses, GMMSettings(n_components=2, max_iter=20), joint_names=body.joint_names)
    vae = fit_vae(train_poses, VAESettings(latent_dim=8, hidden=32, epochs=1), joint_names=body.joint_names, progress=False)
    gan = fit_gan(
        train_poses,
        GANSettings(latent_dim=8, hidden=32, joint_features=8, disc_hidden=32, epochs=1),
        joint_names=body.joint_names,
        progress=False,
    )
    for prior, scheme, name in [
        ("none", "hybrid", "none"),
        (None, "hybrid", "nrdf"),
        (None, "penalty", "nrdf"),
        (gmm, "hybrid", "gmmprior"),
        (vae, "hybrid", "vaeprior"),
        (gan, "hybrid", "ganprior"),
    ]:
        res = fit_motion(body, terms, strategy=prior, scheme=scheme, **kw)
        assert res.prior == name and torch.isfinite(res.poses).all() and res.iterations == 20
        assert (res.prior_values is None) == (name in ("none", "vaeprior"))  # a GAN without an encoder enters by its critic's cost
    direction = GradientPredictionPrior(body.joint_names)
    with pytest.raises(TypeError, match="not a cost"):
        fit_motion(body, terms, strategy=direction, **kw)


def test_bad_inputs_are_refused_with_one_clear_error(body, clip):
    T = 3
    truth = clip.positions[:T]
    cam = _cameras(truth)[0]
    term = Keypoints2D.of(cam, range(len(body.skeleton)), cam.project(truth), torch.ones(T, len(body.skeleton)))
    with pytest.raises(PoseError, match="at least one observation"):
        fit_motion(body, [])
    with pytest.raises(PoseError, match="different numbers of frames"):
        fit_motion(body, [term, Rotations.of(clip.poses[: T + 1])])
    with pytest.raises(PoseError, match="init_rotations should have shape"):
        fit_motion(body, [term], init_rotations=clip.poses[: T + 1])
    with pytest.raises(PoseError, match="root_rotations should hold unit"):
        fit_motion(body, [term], root_rotations=2 * clip.root_rotations[:T])
    with pytest.raises(SettingError, match="scheme"):
        fit_motion(body, [term], scheme="alternate")
    with pytest.raises(SettingError, match="lr"):
        FitSettings(lr=float("nan"))
    assert DEFAULT_FIT == FitSettings()
