"""Samplers of noisy training poses on real motion capture: Alg. 1 (Prop. 3), Pose-NDF, FM-Dis, Gaussian."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from scipy import stats

from nrdf_manifolds.data import load_bvh
from nrdf_manifolds.errors import PoseError
from nrdf_manifolds.labels.sampling import METHODS, POSENDF_SIGMAS, Samples, sample
from nrdf_manifolds.math import pose_distance, qconj, qmul, qnormalize, sphere_log

CLIPS = Path(__file__).resolve().parents[1] / "data" / "clips"
BODY_CLIPS = sorted(CLIPS.glob("dataset-1_*.bvh"))


def _body_poses(path: Path) -> torch.Tensor:
    motion = load_bvh(path)
    idx = [motion.skeleton.index(n) for n in motion.skeleton.prior_joints()]
    return torch.as_tensor(motion.quaternions[:, idx])


@pytest.fixture(scope="module")
def poses() -> torch.Tensor:
    """The shipped body clips' 20 prior joints in float64, (333, 20, 4); UpperLeg sits at w = 0.

    Renormalised in float64 (the file's float32 joints are unit only to 1e-7), as the sampler does,
    so that closed forms can be compared to 1e-12."""
    return qnormalize(torch.cat([_body_poses(p) for p in BODY_CLIPS]).double())


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ---------------------------------------------------------------------------------- alg1
@pytest.mark.parametrize(
    "distribution, reference",
    [("halfnormal", stats.halfnorm(scale=math.pi / 4)), ("exponential", stats.expon(scale=math.pi / 4))],
)
def test_alg1_distance_equals_h_and_follows_P(poses, distribution, reference):
    s = sample(poses, 20000, distribution=distribution, generator=_gen(1), return_direction=True)
    assert s.poses.shape == (20000, 20, 4) and s.poses.dtype == torch.float64
    steps = s.h[:, None] * s.direction.norm(dim=-1)
    inside = (steps < math.pi / 2).all(-1)
    assert inside.float().mean() > 0.99  # the exponential's tail reaches h ~ 3, where a joint may exceed pi/2
    # Prop. 3: the geodesic distance to the source, recomputed here, is h.
    recomputed = pose_distance(s.poses, poses[s.source], "l2")
    assert torch.allclose(recomputed, s.distances, atol=1e-12, rtol=0)
    assert (s.distances - s.h)[inside].abs().max() < 1e-5
    assert stats.kstest(s.h.numpy(), reference.cdf).pvalue > 0.01
    # p(d) = P (Prop. 3) on all samples: past pi/2 a joint's distance only falls back slowly.
    assert stats.kstest(s.distances.numpy(), reference.cdf).pvalue > 0.01
    assert torch.allclose(s.poses.norm(dim=-1), torch.ones(()).double(), atol=1e-12)


def test_alg1_direction_is_uniform_on_the_tangent_sphere(poses):
    n, K = 20000, poses.shape[1]
    s = sample(poses, n, method="alg1", generator=_gen(2), return_direction=True)
    theta, v = poses[s.source], s.direction
    assert torch.allclose(v.flatten(1).norm(dim=1), torch.ones(n).double(), atol=1e-12)
    body = qmul(qconj(theta), v)  # tangent vectors at theta as pure quaternions (3 coordinates)
    assert body[..., 0].abs().max() < 1e-12
    coords = body[..., 1:].reshape(n, 3 * K)
    assert coords.mean(0).abs().max() < 5 / math.sqrt(3 * K * n)
    cov = torch.cov(coords.T)
    assert (cov - torch.eye(3 * K).double() / (3 * K)).abs().max() < 0.15 / (3 * K)
    # The direction also reproduces the sample: Log_theta(theta_hat) = h v inside the injectivity
    # radius (every joint's step below pi/2).
    inside = (s.h[:, None] * v.norm(dim=-1) < math.pi / 2).all(-1)
    step = s.h[:, None, None] * v
    assert torch.allclose(sphere_log(theta, s.poses)[inside], step[inside], atol=1e-9)


def test_alg1_beyond_the_injectivity_radius_the_distance_is_smaller_than_h(poses):
    s = sample(poses, 2000, distribution="uniform", sigma=20.0, generator=_gen(3), return_direction=True)
    outside = (s.h[:, None] * s.direction.norm(dim=-1) > math.pi / 2).any(-1)
    assert outside.sum() > 100
    assert (s.distances[outside] < s.h[outside] - 1e-6).all()
    assert (s.distances <= s.h + 1e-9).all()


def test_alg1_takes_a_torch_distribution_deterministically(poses):
    dist = torch.distributions.HalfNormal(0.5)
    rng_state = torch.get_rng_state()
    a = sample(poses, 5000, distribution=dist, generator=_gen(4))
    b = sample(poses, 5000, distribution=dist, generator=_gen(4))
    assert torch.equal(torch.get_rng_state(), rng_state)  # the global RNG is left alone
    assert torch.equal(a.poses, b.poses) and torch.equal(a.h, b.h)
    assert stats.kstest(a.distances.numpy(), stats.halfnorm(scale=0.5).cdf).pvalue > 0.01
    with pytest.raises(ValueError, match="negative"):
        sample(poses, 100, distribution=torch.distributions.Normal(0.0, 1.0), generator=_gen(0))
    with pytest.raises(ValueError, match="named distributions only"):
        sample(poses, 10, distribution=dist, sigma=0.3)
    with pytest.raises(ValueError, match="scalar"):
        sample(poses, 10, distribution=torch.distributions.HalfNormal(torch.ones(2)))


def test_alg1_explicit_sources_and_float32(poses):
    p32 = poses.float()
    src = torch.arange(len(p32)).repeat(3)
    s = sample(p32, len(src), sigma=0.1, sources=src, generator=_gen(5))
    assert torch.equal(s.source, src) and s.poses.dtype == torch.float32
    assert (s.distances - s.h).abs().max() < 1e-5
    with pytest.raises(ValueError, match="sources"):
        sample(p32, 3, sources=torch.tensor([0, 1, 333]))
    with pytest.raises(ValueError, match="shape"):
        sample(p32, 3, sources=torch.tensor([0, 1]))


# ---------------------------------------------------------------------------------- baselines
def test_posendf_noise_model(poses):
    n = 5000
    s = sample(poses, n, method="posendf", generator=_gen(6))
    assert s.poses.shape == (n, 20, 4) and s.source.dtype == torch.int64
    assert torch.allclose(s.poses.norm(dim=-1), torch.ones(()).double(), atol=1e-12)
    assert (s.poses[..., 0] >= 0).all()  # flipped to w >= 0, as Pose-NDF does
    assert torch.allclose(pose_distance(s.poses, poses[s.source], "l2"), s.distances, atol=1e-12)
    # Fixed equal shares of the five sigmas, shuffled; larger sigma, larger distance.
    values, counts = torch.unique(s.sigma, return_counts=True)
    assert torch.allclose(values, torch.tensor(POSENDF_SIGMAS).double())
    assert counts.tolist() == [n // 5] * 5
    assert s.sigma[:50].unique().numel() > 1
    means = [float(s.distances[s.sigma == v].mean()) for v in values]
    assert means == sorted(means) and means[0] < 0.05
    # Positive uniform noise moves each joint towards the positive orthant: with shared noise
    # every sample of one sigma and one source is the same pose.
    zeros = torch.zeros(1000, dtype=torch.long)
    shared = sample(poses, 1000, method="posendf", shared_noise=True, sources=zeros, generator=_gen(7))
    for v in shared.sigma.unique():
        group = shared.poses[shared.sigma == v]
        assert torch.equal(group, group[:1].expand_as(group))
    normal = sample(poses, 1000, method="posendf", noise="normal", weights=(0, 0, 0, 0, 1), generator=_gen(8))
    assert (normal.sigma == 0.5).all()
    with pytest.raises(ValueError, match="weights"):
        sample(poses, 10, method="posendf", weights=(1, 1))
    with pytest.raises(ValueError, match="noise"):
        sample(poses, 10, method="posendf", noise="laplace")


def test_flow_matching_label_is_one_minus_t_times_the_start_distance(poses):
    s = sample(poses, 5000, method="flow-matching", generator=_gen(9), return_start=True)
    theta1 = poses[s.source]
    assert s.poses.shape == (5000, 20, 4) and s.t.min() >= 0 and s.t.max() < 1
    assert torch.allclose(s.poses.norm(dim=-1), torch.ones(()).double(), atol=1e-12)
    expected = (1 - s.t) * pose_distance(s.start, theta1, "l2")
    assert torch.allclose(s.distances, expected, atol=1e-9)
    # Every norm scales the same way along the per-joint geodesics.
    l1 = pose_distance(s.poses, theta1, "l1")
    assert torch.allclose(l1, (1 - s.t) * pose_distance(s.start, theta1, "l1"), atol=1e-9)
    assert stats.kstest(s.t.numpy(), "uniform").pvalue > 0.01


def test_gaussian_poses_have_no_source(poses):
    s = sample(poses, 20000, method="gaussian", generator=_gen(10))
    assert s.distances is None and (s.source == -1).all() and s.source.dtype == torch.int64
    assert torch.allclose(s.poses.norm(dim=-1), torch.ones(()).double(), atol=1e-12)
    # Uniform per joint: the second moment E[q q^T] is I / 4.
    second = torch.einsum("nki,nkj->ij", s.poses, s.poses) / (20000 * 20)
    assert (second - torch.eye(4).double() / 4).abs().max() < 0.01
    with pytest.raises(TypeError, match=r"method='gaussian'\) does not take \['sigma'\]"):
        sample(poses, 10, method="gaussian", sigma=1.0)


# ---------------------------------------------------------------------------------- common
@pytest.mark.parametrize("method", METHODS)
def test_deterministic_for_a_seed(poses, method):
    a, b, c = (sample(poses, 300, method=method, generator=_gen(seed)) for seed in (11, 11, 12))
    assert isinstance(a, Samples) and len(a) == 300
    assert torch.equal(a.poses, b.poses) and torch.equal(a.source, b.source)
    assert not torch.equal(a.poses, c.poses)
    assert torch.isfinite(a.poses).all()
    if a.distances is not None:
        assert torch.isfinite(a.distances).all() and torch.equal(a.distances, b.distances)
    assert sample(poses, 0, method=method).poses.shape == (0, 20, 4)


def test_bad_input_is_named(poses):
    with pytest.raises(PoseError, match="poses"):
        sample(torch.randn(5, 20, 3), 10)
    with pytest.raises(PoseError, match="non-unit"):
        sample(2 * poses, 10)
    with pytest.raises(PoseError, match=r"\(N, K, 4\)"):
        sample(poses[0], 10)
    with pytest.raises(ValueError, match="unknown sampling method"):
        sample(poses, 10, method="diffusion")
    with pytest.raises(TypeError, match="unexpected keyword argument 'sigmaa'"):
        sample(poses, 10, sigmaa=0.3)
    with pytest.raises(TypeError, match=r"does not take \['sigmas'\]"):
        sample(poses, 10, sigmas=(0.1,))  # a Pose-NDF option given to Alg. 1
    with pytest.raises(ValueError, match="sigma"):
        sample(poses, 10, sigma=0.0)
    with pytest.raises(ValueError, match="distribution"):
        sample(poses, 10, distribution="cauchy")
    with pytest.raises(ValueError, match="`n`"):
        sample(poses, -1)
