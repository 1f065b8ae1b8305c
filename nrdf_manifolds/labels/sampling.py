r"""Noisy training poses around a data set: the paper's Alg. 1 and the baselines it is compared to.

All samplers take data poses ``(N, K, 4)`` (unit quaternions ``w, x, y, z``; ``q ~ -q``) and
return :class:`Samples`. Distances are the Riemannian (``"l2"``) pose distance
:math:`\sqrt{\sum_j d(q_j, p_j)^2}`, :math:`d(q, p) = \arccos|\langle q, p\rangle|`, computed by
:func:`~nrdf_manifolds.math.pose_distance` on the returned poses, never copied from the sampler's
parameters. They are distances to the *source* pose; the NRDF label (distance to the nearest
data pose, Eq. 15) needs a nearest-neighbour search, :class:`nrdf_manifolds.labels.knn.PoseIndex`.

Methods (``sample(..., method=...)``):

``"alg1"``
    The paper's Alg. 1: :math:`h \sim \mathcal P`, ``v`` uniform on the unit sphere of
    :math:`T_\theta (S^3)^K` (3K dimensions), :math:`\hat\theta = \operatorname{Exp}_\theta(h v)`
    (Eq. 37). Prop. 3: :math:`d(\theta, \hat\theta) = h` while every per-joint step
    :math:`h |v_j| < \pi/2`.
``"posendf"``
    Pose-NDF's ambient noise, :math:`\operatorname{normalize}(q + \sigma\epsilon)` per joint, then
    each joint flipped to ``w >= 0``.
``"flow-matching"``
    The paper's FM-Dis baseline (supplement, Eq. 36): :math:`\theta_t =
    \operatorname{Exp}_{\theta_0}(t \operatorname{Log}_{\theta_0}\theta_1)`, :math:`\theta_0`
    uniform, :math:`\theta_1` a data pose, :math:`t \sim U(0, 1)`; label (the target of its loss,
    Eq. 39) :math:`d(\theta_t, \theta_1) = (1 - t)\, d(\theta_0, \theta_1)`.
``"gaussian"``
    The paper's fine-tuning poses (supplement, training details): :math:`\mathcal N(0, I)` in
    :math:`\mathbb R^{4K}` normalised per joint, i.e. uniform (Haar) on every joint. They have no
    source pose: ``source`` is ``-1`` and ``distances`` is ``None``; their labels come from the
    index.

All randomness comes from ``generator`` (a :class:`torch.Generator`), so a seeded generator gives
identical samples; samples are produced in fixed-size chunks to bound memory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Callable, Dict, Optional, Sequence, Tuple, Union

import torch

from ..checks import check_poses
from ..errors import InputError, InputTypeError
from ..math.distance import pose_distance
from ..math.quaternion import canonicalize, qnormalize, random_quaternion
from ..math.sphere import geodesic, project_tangent, sphere_exp
from .choices import SAMPLERS

__all__ = ["METHODS", "DISTRIBUTIONS", "POSENDF_SIGMAS", "POSENDF_WEIGHTS", "Samples", "sample"]

METHODS: Tuple[str, ...] = SAMPLERS
DISTRIBUTIONS: Tuple[str, ...] = ("halfnormal", "exponential", "uniform")
#: Pose-NDF's noise scales and their shares (garvita-tiwari/PoseNDF, data/create_data.py).
POSENDF_SIGMAS: Tuple[float, ...] = (0.01, 0.05, 0.1, 0.25, 0.5)
POSENDF_WEIGHTS: Tuple[float, ...] = (0.2, 0.2, 0.2, 0.2, 0.2)

# Rows per chunk: keeps every (chunk, K, 4) temporary near 20 MB for K = 20, which is both the
# memory bound and faster than whole-batch passes (the temporaries stay in cache).
_CHUNK = 1 << 16


@dataclass(frozen=True, eq=False)
class Samples:
    """Noisy poses and where they came from.

    Attributes:
        poses: ``(n, K, 4)`` unit quaternions ``w, x, y, z``, dtype and device of the data.
        source: ``(n,)`` int64 index into the data poses of the pose each sample was made from;
            ``-1`` for samplers without a source (``"gaussian"``).
        distances: ``(n,)`` Riemannian (``"l2"``) pose distance from ``poses`` to
            ``data[source]``, computed on the returned tensors; ``None`` without a source.
        method: the sampler's name.
        h: ``(n,)`` ``"alg1"`` only: the drawn distances (Alg. 1, line 3).
        direction: ``(n, K, 4)`` ``"alg1"`` with ``return_direction=True``: the unit tangent
            direction ``v`` at the source pose (Frobenius norm 1 over all joints).
        sigma: ``(n,)`` ``"posendf"`` only: the noise scale each sample got.
        t: ``(n,)`` ``"flow-matching"`` only: the interpolation time.
        start: ``(n, K, 4)`` ``"flow-matching"`` with ``return_start=True``: :math:`\\theta_0`.
    """

    poses: torch.Tensor
    source: torch.Tensor
    distances: Optional[torch.Tensor]
    method: str
    h: Optional[torch.Tensor] = None
    direction: Optional[torch.Tensor] = None
    sigma: Optional[torch.Tensor] = None
    t: Optional[torch.Tensor] = None
    start: Optional[torch.Tensor] = None

    def __len__(self) -> int:
        return self.poses.shape[0]

    def __repr__(self) -> str:
        extras = [f.name for f in fields(self)[4:] if getattr(self, f.name) is not None]
        return f"Samples(method={self.method!r}, n={len(self)}, K={self.poses.shape[1]}, extras={extras})"


# ---------------------------------------------------------------------------------- helpers
def _check_options(method: str, options: Dict[str, Any], allowed: Sequence[str]) -> None:
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise InputTypeError(f"sample(method={method!r}) does not take {unknown}; it accepts {sorted(allowed) if allowed else 'none'}")


def _positive(value: Any, name: str) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise InputError(f"`{name}` should be a positive number, got {value!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"`{name}` should be a positive finite number, got {value}")
    return value


def _sources(
    sources: Optional[torch.Tensor],
    n: int,
    N: int,
    device: torch.device,
    generator: Optional[torch.Generator],
) -> torch.Tensor:
    """Explicit source indices, checked, or ``n`` drawn uniformly with replacement."""
    if sources is None:
        return torch.randint(N, (n,), generator=generator, device=device)
    sources = torch.as_tensor(sources, device=device)
    if sources.shape != (n,) or sources.dtype not in (torch.int64, torch.int32, torch.int16, torch.uint8):
        raise InputError(f"`sources` should be an integer tensor of shape ({n},), got {tuple(sources.shape)} {sources.dtype}")
    if n and (int(sources.min()) < 0 or int(sources.max()) >= N):
        raise InputError(f"`sources` should index the {N} data poses, got values in [{int(sources.min())}, {int(sources.max())}]")
    return sources.long()


def _h_sampler(
    distribution: Union[str, torch.distributions.Distribution], sigma: float
) -> Callable[[int, torch.dtype, torch.device, Optional[torch.Generator]], torch.Tensor]:
    """A function drawing ``m`` distances ``h >= 0`` from ``P`` with the given generator.

    Named distributions are drawn directly from the generator (``sigma`` is the half-normal's
    scale, the exponential's mean and the uniform's upper end). ``torch.distributions`` objects
    cannot take a generator, so they sample under a forked global RNG seeded from it: still
    deterministic per generator, and the caller's global RNG state is untouched.
    """
    if isinstance(distribution, torch.distributions.Distribution):
        if distribution.batch_shape != torch.Size() or distribution.event_shape != torch.Size():
            raise InputError(
                "`distribution` should be a scalar distribution (batch_shape and event_shape ()), got "
                f"batch_shape {tuple(distribution.batch_shape)}, "
                f"event_shape {tuple(distribution.event_shape)}"
            )

        def draw(m, dtype, device, gen):
            seed = int(torch.randint(2**62, (), generator=gen, device=device))
            devices = [device] if device.type == "cuda" else []
            with torch.random.fork_rng(devices=devices):
                torch.manual_seed(seed)
                h = distribution.sample((m,))
            h = h.to(dtype=dtype, device=device)
            bad = ~torch.isfinite(h) | (h < 0)
            if bool(bad.any()):
                raise InputError(
                    f"`distribution` {distribution!r} produced {int(bad.sum())} negative or non-finite "
                    "distances; P must be a distribution over [0, inf)"
                )
            return h

        return draw
    if distribution == "halfnormal":
        return lambda m, dtype, device, gen: sigma * torch.randn(m, dtype=dtype, device=device, generator=gen).abs()
    if distribution == "exponential":
        return lambda m, dtype, device, gen: sigma * torch.empty(m, dtype=dtype, device=device).exponential_(generator=gen)
    if distribution == "uniform":
        return lambda m, dtype, device, gen: sigma * torch.rand(m, dtype=dtype, device=device, generator=gen)
    raise InputError(
        f"unknown distribution {distribution!r}; expected one of {DISTRIBUTIONS} or a torch.distributions.Distribution instance"
    )


def _chunks(n: int):
    for start in range(0, n, _CHUNK):
        yield slice(start, min(start + _CHUNK, n))


# ---------------------------------------------------------------------------------- samplers
def _alg1(
    poses: torch.Tensor,
    src: torch.Tensor,
    gen: Optional[torch.Generator],
    distribution: Union[str, torch.distributions.Distribution] = "halfnormal",
    sigma: Optional[float] = None,
    return_direction: bool = False,
) -> Samples:
    if sigma is not None and isinstance(distribution, torch.distributions.Distribution):
        raise InputError(
            "`sigma` scales the named distributions only; set the scale of a torch.distributions "
            f"object on it, got sigma={sigma!r} with {distribution!r}"
        )
    sigma = math.pi / 4 if sigma is None else _positive(sigma, "sigma")
    draw_h = _h_sampler(distribution, sigma)
    n, K, dtype, device = src.shape[0], poses.shape[1], poses.dtype, poses.device
    out = torch.empty(n, K, 4, dtype=dtype, device=device)
    hs = torch.empty(n, dtype=dtype, device=device)
    dist = torch.empty_like(hs)
    directions = torch.empty_like(out) if return_direction else None
    for s in _chunks(n):
        theta = poses[src[s]]
        # A standard normal in R^{4K} projected onto the tangent space is a standard normal in
        # its 3K dimensions, so its direction is uniform on the unit sphere (Alg. 1, lines 4-5).
        v = project_tangent(theta, torch.randn(theta.shape, dtype=dtype, device=device, generator=gen))
        norm = torch.linalg.vector_norm(v, dim=(-2, -1), keepdim=True)
        v = v / norm.clamp_min(torch.finfo(dtype).tiny)
        h = draw_h(theta.shape[0], dtype, device, gen)
        out[s] = sphere_exp(theta, h[:, None, None] * v)  # Alg. 1, line 6
        dist[s] = pose_distance(out[s], theta, "l2")
        hs[s] = h
        if directions is not None:
            directions[s] = v
    return Samples(out, src, dist, "alg1", h=hs, direction=directions)


def _posendf(
    poses: torch.Tensor,
    src: torch.Tensor,
    gen: Optional[torch.Generator],
    sigmas: Sequence[float] = POSENDF_SIGMAS,
    weights: Sequence[float] = POSENDF_WEIGHTS,
    noise: str = "uniform",
    shared_noise: bool = False,
) -> Samples:
    sigma_t = torch.as_tensor([_positive(s, "sigmas") for s in sigmas], dtype=poses.dtype, device=poses.device)
    weight_t = torch.as_tensor([float(w) for w in weights], dtype=torch.float64)
    bad_weights = weight_t.shape != (sigma_t.numel(),) or bool((weight_t < 0).any()) or float(weight_t.sum()) <= 0
    if sigma_t.numel() == 0 or bad_weights:
        raise InputError(
            f"`weights` should be {sigma_t.numel()} non-negative numbers with a positive sum, one per sigma, got {weight_t.tolist()}"
        )
    if noise not in ("uniform", "normal"):
        raise InputError(f"`noise` should be 'uniform' (Pose-NDF's code) or 'normal' (its paper), got {noise!r}")
    n, K, dtype, device = src.shape[0], poses.shape[1], poses.dtype, poses.device
    # Fixed shares as in the reference (counts rint(n * weight)), rounding fixed so they sum to n;
    # the sigma labels are then shuffled so that any prefix of the samples is a mixture.
    share = weight_t / weight_t.sum() * n
    counts = share.floor().long()
    counts[torch.argsort(share - counts, descending=True)[: n - int(counts.sum())]] += 1
    which = torch.repeat_interleave(torch.arange(sigma_t.numel()), counts).to(device)
    which = which[torch.randperm(n, generator=gen, device=device)]
    shared = None
    if shared_noise:
        shared = _posendf_noise((sigma_t.numel(), K, 4), noise, dtype, device, gen)
    out = torch.empty(n, K, 4, dtype=dtype, device=device)
    dist = torch.empty(n, dtype=dtype, device=device)
    for s in _chunks(n):
        theta = poses[src[s]]
        if shared is None:
            eps = _posendf_noise(theta.shape, noise, dtype, device, gen)
        else:
            eps = shared[which[s]]
        out[s] = canonicalize(qnormalize(theta + sigma_t[which[s]][:, None, None] * eps))
        dist[s] = pose_distance(out[s], theta, "l2")
    return Samples(out, src, dist, "posendf", sigma=sigma_t[which])


def _posendf_noise(shape, noise: str, dtype, device, gen) -> torch.Tensor:
    if noise == "uniform":
        return torch.rand(shape, dtype=dtype, device=device, generator=gen)
    return torch.randn(shape, dtype=dtype, device=device, generator=gen)


def _flow_matching(poses: torch.Tensor, src: torch.Tensor, gen: Optional[torch.Generator], return_start: bool = False) -> Samples:
    n, K, dtype, device = src.shape[0], poses.shape[1], poses.dtype, poses.device
    out = torch.empty(n, K, 4, dtype=dtype, device=device)
    ts = torch.empty(n, dtype=dtype, device=device)
    dist = torch.empty_like(ts)
    starts = torch.empty_like(out) if return_start else None
    for s in _chunks(n):
        theta1 = poses[src[s]]
        theta0 = random_quaternion(theta1.shape[0], K, generator=gen, dtype=dtype, device=device)
        t = torch.rand(theta1.shape[0], dtype=dtype, device=device, generator=gen)
        # Per joint the log is the shortest arc (length <= pi/2), so the path is the minimising
        # geodesic of the product and d(theta_t, theta_1) = (1 - t) d(theta_0, theta_1).
        out[s] = geodesic(theta0, theta1, t[:, None, None])
        dist[s] = pose_distance(out[s], theta1, "l2")
        ts[s] = t
        if starts is not None:
            starts[s] = theta0
    return Samples(out, src, dist, "flow-matching", t=ts, start=starts)


def _gaussian(poses: torch.Tensor, n: int, gen: Optional[torch.Generator]) -> Samples:
    K, dtype, device = poses.shape[1], poses.dtype, poses.device
    out = torch.empty(n, K, 4, dtype=dtype, device=device)
    for s in _chunks(n):
        # random_quaternion is exactly N(0, I) in R^4 divided by its norm, per joint.
        out[s] = random_quaternion(s.stop - s.start, K, generator=gen, dtype=dtype, device=device)
    source = torch.full((n,), -1, dtype=torch.int64, device=device)
    return Samples(out, source, None, "gaussian")


_OPTIONS = {
    "alg1": ("distribution", "sigma", "return_direction", "sources"),
    "posendf": ("sigmas", "weights", "noise", "shared_noise", "sources"),
    "flow-matching": ("return_start", "sources"),
    "gaussian": (),
}


def sample(
    poses: torch.Tensor,
    n: int,
    *,
    method: str = "alg1",
    generator: Optional[torch.Generator] = None,
    sources: Optional[torch.Tensor] = None,
    distribution: Union[None, str, torch.distributions.Distribution] = None,
    sigma: Optional[float] = None,
    return_direction: Optional[bool] = None,
    sigmas: Optional[Sequence[float]] = None,
    weights: Optional[Sequence[float]] = None,
    noise: Optional[str] = None,
    shared_noise: Optional[bool] = None,
    return_start: Optional[bool] = None,
) -> Samples:
    r"""Draw ``n`` noisy poses around the data ``poses``.

    Args:
        poses: ``(N, K, 4)`` data poses, unit quaternions ``w, x, y, z`` (either sign); float32
            or float64, any device. The samples have the same dtype and device. Joints are
            renormalised before use (validation accepts norms within 1e-4 of 1).
        n: number of samples (``>= 0``).
        method: ``"alg1"``, ``"posendf"``, ``"flow-matching"`` or ``"gaussian"`` (module docstring).
        generator: source of all randomness; a seeded generator makes the result reproducible.
            The remaining keywords apply per method (one given to a method it does not apply to
            raises ``TypeError``; ``None`` means unset, the method's default):

            * every method with a source: ``sources`` ``(n,)`` int64 indices into ``poses`` to
              use instead of drawing them uniformly with replacement.
            * ``"alg1"``: ``distribution`` = ``"halfnormal"`` (default, the paper's),
              ``"exponential"``, ``"uniform"`` or a scalar ``torch.distributions.Distribution``
              over ``[0, inf)``; ``sigma`` = scale of the named ones (half-normal scale, default
              :math:`\pi/4` as in the paper; exponential mean; uniform upper end);
              ``return_direction`` = keep ``v`` in ``Samples.direction`` (default ``False``,
              it costs another ``(n, K, 4)`` tensor).
            * ``"posendf"``: ``sigmas`` (default ``POSENDF_SIGMAS``), ``weights`` (their shares,
              default equal), ``noise`` = ``"uniform"`` (default) or ``"normal"``,
              ``shared_noise`` (default ``False``); see below.
            * ``"flow-matching"``: ``return_start`` = keep :math:`\theta_0` in ``Samples.start``.

    Returns:
        :class:`Samples`. ``distances`` is the ``"l2"`` pose distance to ``poses[source]``,
        computed on the output; use :func:`~nrdf_manifolds.math.pose_distance` with the other
        norms if needed.

    ``"alg1"`` (Alg. 1 of the paper): ``v`` is a standard normal ``(K, 4)`` projected onto the
    tangent space joint by joint and divided by its Frobenius norm over all joints (uniform on
    the unit sphere of the 3K-dimensional tangent space); :math:`\hat\theta =
    \operatorname{Exp}_\theta(h v)` joint by joint. The output keeps the representative the
    exponential map gives (no flip to ``w >= 0``). ``distances == h`` exactly while every
    per-joint step :math:`h |v_j| < \pi/2` (Prop. 3); beyond it a joint passes its cut locus and
    the distance is smaller than ``h``.

    ``"posendf"`` reproduces the noise of Pose-NDF's data generation (Tiwari et al. 2022, public
    repository garvita-tiwari/PoseNDF, ``data/create_data.py``, ``PoseData.__getitem__``): data
    poses are drawn uniformly with replacement, split into fixed shares per noise scale
    ``sigma`` in ``(0.01, 0.05, 0.1, 0.25, 0.5)`` (0.2 each), then per joint
    :math:`q' = (q + \sigma\epsilon)/\lVert q + \sigma\epsilon\rVert` with
    :math:`\epsilon \sim U[0, 1)^4` (positive uniform noise: the code draws ``rand``, although
    the NRDF paper, Sec. 4.2, describes it as :math:`\mathcal N(0, \sigma I)`; ``noise="normal"``
    gives that reading),
    and every joint flipped to ``w >= 0``. One deviation by default: the reference draws a single
    ``(K, 4)`` noise array per sigma per call and adds it to every pose of that share;
    ``shared_noise=True`` reproduces this, the default draws independent noise per sample.
    Here the sigma labels are shuffled over the samples (the reference emits them in blocks).

    ``"flow-matching"``: :math:`\theta_0` uniform per joint, :math:`\theta_1 =`
    ``poses[source]``, :math:`t \sim U(0,1)`, :math:`\theta_t = \operatorname{Exp}_{\theta_0}(t
    \operatorname{Log}_{\theta_0}\theta_1)`; ``distances`` is :math:`d(\theta_t, \theta_1)`,
    the FM-Dis label without a nearest-neighbour search.

    ``"gaussian"``: uniform poses; ``source`` is all ``-1`` and ``distances`` ``None``.

    Raises:
        PoseError: ``poses`` is not a non-empty ``(N, K, 4)`` tensor of finite unit quaternions.
        ValueError: bad ``n``, method or option value. TypeError: unknown option.
    """
    check_poses(poses, name="poses", ndim=3, min_count=1)
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise InputError(f"`n` should be a non-negative int, got {n!r}")
    if method not in _OPTIONS:
        raise InputError(f"unknown sampling method {method!r}; expected one of {METHODS}")
    given = {
        "sources": sources,
        "distribution": distribution,
        "sigma": sigma,
        "return_direction": return_direction,
        "sigmas": sigmas,
        "weights": weights,
        "noise": noise,
        "shared_noise": shared_noise,
        "return_start": return_start,
    }
    options = {k: v for k, v in given.items() if v is not None}
    _check_options(method, options, _OPTIONS[method])
    # Validation allows |q| - 1 up to 1e-4 (e.g. float32 data cast to float64); the tangent
    # projection and Prop. 3 assume exact unit joints, so renormalise once here.
    return draw_normalised(qnormalize(poses.detach()), n, method, generator, options)


def draw_normalised(poses: torch.Tensor, n: int, method: str, generator: Optional[torch.Generator], options: Dict[str, Any]) -> Samples:
    """:func:`sample` after its checks: ``poses`` already validated and renormalised
    (``qnormalize``), ``options`` already checked for ``method``. For callers that draw many
    batches around the same large data set (the training-set builder), so the data are checked
    and renormalised once rather than per batch; the result is the same as :func:`sample`'s."""
    options = dict(options)
    if method == "gaussian":
        return _gaussian(poses, n, generator)
    src = _sources(options.pop("sources", None), n, poses.shape[0], poses.device, generator)
    if method == "alg1":
        return _alg1(poses, src, generator, **options)
    if method == "posendf":
        return _posendf(poses, src, generator, **options)
    return _flow_matching(poses, src, generator, **options)
