"""RDFGrad on exact distance fields (docs/deviations.md, "The label norm decides whether RDFGrad works"): one step on L2, Polyak on L1."""

from __future__ import annotations

import copy
import math

import geoopt
import pytest
import torch

from nrdf_manifolds import ProductQuaternion, ProductQuaternionExact
from nrdf_manifolds.math import pose_distance, qexp, qmul
from nrdf_manifolds.optim import ProjectionSettings, RDFGrad
from nrdf_manifolds.optim.rdfgrad import moved_poses

K = 8


def _rotations(n: int, max_deg: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    axis = torch.nn.functional.normalize(torch.randn(n, K, 3, generator=g, dtype=torch.float64), dim=-1)
    angle = math.radians(max_deg) * torch.rand(n, K, 1, generator=g, dtype=torch.float64)
    return qexp(axis * angle / 2)


def _run(param, opt, target, norm, steps):
    history = []

    def closure():
        opt.zero_grad()
        f = pose_distance(param, target, norm)
        f.sum().backward()
        return f

    for _ in range(steps):
        history.append(opt.step(closure).detach().clone())
    return history


@pytest.mark.parametrize("rgrad", ["exact", "prop2"])
def test_one_step_lands_on_an_exact_l2_field(rgrad):
    start, target = _rotations(5, 60, 0), _rotations(5, 60, 1)
    x = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternion(K, rgrad=rgrad))
    opt = RDFGrad([x], lr=1.0)
    history = _run(x, opt, target, "l2", 2)
    if rgrad == "exact":  # the exact gradient points along the geodesic: one step suffices
        assert float(history[1].max()) < 1e-6
    else:  # Prop. 2 is rotated off the geodesic: a descent, not a landing
        assert float(history[1].max()) < float(history[0].min())
    ProductQuaternion(K).assert_check_point_on_manifold(x)


def test_every_pose_gets_its_own_step():
    start = _rotations(4, 90, 2)
    target = _rotations(4, 90, 3)
    x = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternion(K, rgrad="exact"))
    history = _run(x, RDFGrad([x]), target, "l2", 1)
    assert float(history[0].std()) > 0.05  # different distances ...
    assert float(pose_distance(x.detach(), target, "l2").max()) < 1e-6  # ... each corrected in one step


def test_l1_field_needs_the_polyak_step():
    start, target = _rotations(6, 90, 4), _rotations(6, 90, 5)
    eq8 = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(K, rgrad="exact"))
    polyak = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(K, rgrad="exact"))
    h8 = _run(eq8, RDFGrad([eq8], lr=1.0, step_rule="rdfgrad", tol=0, zero_tol=0), target, "l1", 30)
    hp = _run(polyak, RDFGrad([polyak], step_rule="polyak", tol=0, zero_tol=0), target, "l1", 200)
    assert float(h8[-1].mean()) > 0.5 * float(h8[0].mean())  # Eq. 8 overshoots by sqrt(K)
    assert float(hp[-1].max()) < 1e-3


def test_converged_poses_stop_moving_and_count_their_steps():
    start, target = _rotations(3, 60, 6), _rotations(3, 60, 7)
    start[0] = target[0]  # already on the zero set
    x = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternion(K, rgrad="exact"))
    opt = RDFGrad([x], tol=1e-5)
    _run(x, opt, target, "l2", 4)
    frozen = x.detach().clone()
    _run(x, opt, target, "l2", 2)
    assert torch.equal(x.detach(), frozen)
    assert not bool(opt.active(x).any())
    # one step lands on the exact L2 field's zero set, where the pose stops (f < tol); the one on
    # it from the start never moves
    assert opt.steps_taken(x).tolist() == [0, 1, 1]
    # the paper's rule alone: a second, zero-length step to observe |f_k - f_(k-1)| < tol
    y = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternion(K, rgrad="exact"))
    paper_rule = RDFGrad([y], tol=1e-5, stop_on_zero=False)
    _run(y, paper_rule, target, "l2", 6)
    assert paper_rule.steps_taken(y).tolist() == [1, 2, 2]
    torch.testing.assert_close(y.detach(), x.detach(), atol=1e-9, rtol=0)


@pytest.mark.parametrize("options", [dict(step_rule="rdfgrad", per_joint=True), dict(step_rule="polyak-secant")])
def test_zero_gradient_gives_no_nan(options):
    target = _rotations(2, 30, 8)
    x = geoopt.ManifoldParameter(target.clone(), manifold=ProductQuaternion(K, rgrad="prop2"))
    _run(x, RDFGrad([x], **options), target, "l2", 3)
    assert torch.isfinite(x).all()


@pytest.mark.parametrize("rule", ["polyak", "polyak-secant"])
def test_state_dict_round_trip(rule):
    start, target = _rotations(3, 90, 9), _rotations(3, 90, 10)
    a = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternion(K, rgrad="exact"))
    opt_a = RDFGrad([a], step_rule=rule, lr=0.5)
    _run(a, opt_a, target, "l1", 3)
    b = geoopt.ManifoldParameter(a.detach().clone(), manifold=a.manifold)
    opt_b = RDFGrad([b], step_rule=rule, lr=0.5)
    opt_b.load_state_dict(copy.deepcopy(opt_a.state_dict()))
    _run(a, opt_a, target, "l1", 3)
    _run(b, opt_b, target, "l1", 3)
    assert torch.equal(a.detach(), b.detach())
    assert torch.equal(opt_a.steps_taken(a), opt_b.steps_taken(b))


def test_bad_use_is_rejected():
    x = geoopt.ManifoldParameter(_rotations(2, 30, 11), manifold=ProductQuaternion(K))
    with pytest.raises(TypeError, match="ManifoldParameter"):
        RDFGrad([torch.nn.Parameter(torch.randn(2, K, 4))])
    with pytest.raises(ValueError, match=r"lr \(the step scale alpha\) must be a finite number > 0"):
        RDFGrad([x], lr=0)
    with pytest.raises(ValueError, match="per_joint"):
        RDFGrad([x], step_rule="polyak", per_joint=True)
    with pytest.raises(ValueError, match="needs a closure"):
        RDFGrad([x]).step()
    opt = RDFGrad([x])

    def bad_closure():
        opt.zero_grad()
        f = pose_distance(x, x.detach(), "l2").sum()
        f.backward()
        return f

    with pytest.raises(ValueError, match=r"one per pose"):
        opt.step(bad_closure)


# ------------------------------------------------------------------ the torch.optim idiom
def test_defaults_come_from_the_shared_settings():
    from nrdf_manifolds.optim.settings import default_settings

    x = geoopt.ManifoldParameter(_rotations(2, 30, 12), manifold=ProductQuaternion(K))
    d = default_settings()
    assert RDFGrad([x]).defaults == dict(
        lr=d.lr, step_rule=d.step_rule, per_joint=d.per_joint, tol=d.tol, stop_on_zero=d.stop_on_zero, zero_tol=d.zero_tol
    )


def test_lr_is_the_step_scale_and_a_scheduler_drives_it():
    """``lr`` scales Eq. 8's step, and ``torch.optim.lr_scheduler`` changes it between steps."""
    start, target = _rotations(3, 60, 13), _rotations(3, 60, 14)
    x = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(K))
    opt = RDFGrad([x], lr=0.5, step_rule="rdfgrad", tol=0)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=0.5)
    d = [pose_distance(x.detach(), target, "l2")]
    for _ in range(3):
        _run(x, opt, target, "l2", 1)
        sched.step()
        d.append(pose_distance(x.detach(), target, "l2"))
    # on an exact L2 field each step removes the fraction lr of the distance: 0.5, 0.25, 0.125
    for k, lr in enumerate((0.5, 0.25, 0.125)):
        torch.testing.assert_close(d[k + 1], (1 - lr) * d[k], rtol=1e-9, atol=1e-12)
    assert opt.param_groups[0]["lr"] == pytest.approx(0.0625)


def test_param_groups_carry_their_own_options():
    a = geoopt.ManifoldParameter(_rotations(2, 60, 15), manifold=ProductQuaternionExact(K))
    b = geoopt.ManifoldParameter(_rotations(2, 60, 16), manifold=ProductQuaternionExact(K))
    target = _rotations(2, 60, 17)
    opt = RDFGrad([{"params": [a], "lr": 1.0}, {"params": [b], "lr": 0.5}], step_rule="rdfgrad", tol=0)
    d0 = pose_distance(b.detach(), target, "l2")

    def closure():
        opt.zero_grad()
        fa, fb = pose_distance(a, target, "l2"), pose_distance(b, target, "l2")
        (fa.sum() + fb.sum()).backward()
        return [fa, fb]

    opt.step(closure)
    assert float(pose_distance(a.detach(), target, "l2").max()) < 1e-9
    torch.testing.assert_close(pose_distance(b.detach(), target, "l2"), 0.5 * d0, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="param group"):
        opt.param_groups[1]["lr"] = float("nan")
        opt.step(closure)


@pytest.mark.parametrize(
    "options,match",
    [
        (dict(lr=float("inf")), "lr"),
        (dict(lr=float("nan")), "lr"),
        (dict(tol=float("nan")), "tol"),
        (dict(tol=-1.0), "tol"),
    ],
)
def test_non_finite_options_are_refused(options, match):
    x = geoopt.ManifoldParameter(_rotations(2, 30, 18), manifold=ProductQuaternion(K))
    with pytest.raises(ValueError, match=match):
        RDFGrad([x], **options)


def test_a_zero_quaternion_or_a_nan_distance_is_named_not_spread():
    start, target = _rotations(3, 60, 19), _rotations(3, 60, 20)
    start[1, 2] = 0.0  # one joint of pose 1 is not a rotation
    x = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(K))
    opt = RDFGrad([x])
    with pytest.raises(ValueError, match=r"poses 1 have a joint that is not a unit quaternion"):
        _run(x, opt, target, "l2", 1)
    assert torch.equal(x.detach(), start)  # nothing moved
    y = geoopt.ManifoldParameter(_rotations(3, 60, 21), manifold=ProductQuaternionExact(K))
    opt = RDFGrad([y])

    def nan_closure():
        opt.zero_grad()
        f = pose_distance(y, target, "l2") * torch.tensor([1.0, float("nan"), 1.0], dtype=torch.float64)
        f.sum().backward()
        return f

    with pytest.raises(ValueError, match=r"non-finite distances for poses 1"):
        opt.step(nan_closure)


def test_steps_of_a_nan_free_run_at_identity_antipodes_and_w0():
    """No NaN in the iterates at the identity, at antipodal targets and at w = 0."""
    ident = torch.zeros(3, K, 4, dtype=torch.float64)
    ident[..., 0] = 1
    w0 = torch.nn.functional.normalize(
        torch.cat((torch.zeros(3, K, 1, dtype=torch.float64), torch.randn(3, K, 3, dtype=torch.float64)), -1), dim=-1
    )
    for start, target in ((ident, ident), (ident, -ident), (w0, ident), (ident, w0), (w0, -w0)):
        x = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(K))
        opt = RDFGrad([x], tol=0)
        history = _run(x, opt, target, "l2", 3)
        assert all(bool(torch.isfinite(h).all()) for h in history)
        assert bool(torch.isfinite(x).all())


def test_a_step_that_overflows_blames_the_step_scale():
    """Finite before a step of lr = 1e300, non-finite after: a SettingError naming lr (the poses
    were fine; at the first evaluation the same problem is the poses', a PoseError)."""
    from nrdf_manifolds.errors import PoseError, SettingError

    target = _rotations(3, 60, 22)
    x = geoopt.ManifoldParameter(_rotations(3, 60, 23).float(), manifold=ProductQuaternionExact(K))
    opt = RDFGrad([x], lr=1e300, step_rule="rdfgrad")

    def closure():
        opt.zero_grad()
        f = pose_distance(x, target.float(), "l2")
        f.sum().backward()
        return f

    with pytest.raises(SettingError, match=r"after a step of lr=1e\+300: the step scale is too large"):
        for _ in range(3):
            opt.step(closure)
    assert not issubclass(SettingError, PoseError) and issubclass(SettingError, ValueError)


@pytest.mark.parametrize(
    "options", [{}, dict(step_rule="polyak"), dict(step_rule="rdfgrad", per_joint=True, lr=0.5), dict(step_rule="rdfgrad", tol=1e-3)]
)
def test_the_functional_core_is_the_optimizers_step(options):
    # project() steps with step_poses (no torch.optim.Optimizer to build): the same iterates, bit for bit
    from nrdf_manifolds.optim.rdfgrad import step_poses
    from nrdf_manifolds.optim.settings import resolve_settings

    target, start = _rotations(6, 40, 10), _rotations(6, 170, 11)
    a = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(K))
    b = geoopt.ManifoldParameter(start.clone(), manifold=ProductQuaternionExact(K))
    opt, state, settings = RDFGrad([a], **options), {}, resolve_settings(None, **options)
    _run(a, opt, target, "l2", 6)
    for _ in range(6):
        with torch.enable_grad():
            f = pose_distance(b, target, "l2")
            (grad,) = torch.autograd.grad(f.sum(), b)
        step_poses(b, grad, f.detach(), state, settings)
    assert torch.equal(a.detach(), b.detach()) and torch.equal(opt.steps_taken(a), state["steps"])
    assert int(state["steps"].max()) >= 1


# ------------------------------------------------------------------ the secant gain
def _squared_distance_run(rule: str, steps: int) -> torch.Tensor:
    # f = d^2 (p = 2 in f = c d^p): the Polyak step covers d / 2, the secant gain the rest
    target = _rotations(4, 30, 12)
    axis = torch.nn.functional.normalize(torch.randn(4, K, 3, generator=torch.Generator().manual_seed(13), dtype=torch.float64), dim=-1)
    start = qmul(target, qexp(axis * 0.08 / math.sqrt(K)))  # each pose 0.08 rad (L2) from its target
    x = geoopt.ManifoldParameter(start, manifold=ProductQuaternionExact(K))
    opt = RDFGrad([x], step_rule=rule, tol=0.0, zero_tol=0.0)

    def closure():
        opt.zero_grad()
        f = pose_distance(x, target, "l2") ** 2
        f.sum().backward()
        return f

    for _ in range(steps):
        opt.step(closure)
    return pose_distance(x.detach(), target, "l2")


def test_the_secant_gain_lands_on_a_field_quadratic_in_the_distance():
    polyak, secant = _squared_distance_run("polyak", 2), _squared_distance_run("polyak-secant", 2)
    torch.testing.assert_close(polyak, torch.full_like(polyak, 0.02), atol=1e-6, rtol=0)  # 0.08 halved twice
    assert float(secant.max()) < 1e-6  # the second step's gain is 2: it covers the whole distance


def test_the_secant_gain_damps_an_overshoot_and_keeps_the_polyak_step_far_away():
    from nrdf_manifolds.optim.rdfgrad import secant_gain
    from nrdf_manifolds.optim.settings import OVERSHOOT_GAIN, SECANT_BELOW

    first: dict = {}
    assert torch.equal(secant_gain(torch.tensor([0.01, 0.3]), first), torch.ones(2))  # no previous step: Polyak
    memory = {"polyak_length": torch.tensor([0.04, 0.04, 0.3, float("inf")]), "moved_length": torch.tensor([0.04, 0.04, 0.3, 0.0])}
    gain = secant_gain(torch.tensor([0.02, 0.05, 0.2, 0.01]), memory)
    # shrank below SECANT_BELOW: L / (r_prev - r) = 0.04 / 0.02 = 2; grew: damped; shrank far away, or no
    # previous length (a pose that did not move): the Polyak step
    assert SECANT_BELOW > 0.04
    torch.testing.assert_close(gain, torch.tensor([2.0, OVERSHOOT_GAIN, 1.0, 1.0]))
    assert torch.equal(memory["polyak_length"], torch.tensor([0.02, 0.05, 0.2, 0.01]))


def test_polyak_secant_needs_its_memory():
    from nrdf_manifolds.errors import InputTypeError

    x = _rotations(2, 30, 14)
    with pytest.raises(InputTypeError, match="memory="):
        moved_poses(
            ProductQuaternionExact(K),
            x,
            torch.ones_like(x),
            torch.ones(2, dtype=x.dtype),
            torch.ones(2, dtype=torch.bool),
            ProjectionSettings(step_rule="polyak-secant"),
        )


# ------------------------------------------------------------------ any geoopt manifold
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
def test_minimises_a_distance_on_a_sphere_through_the_manifolds_own_maps(dtype):
    """On ``geoopt.Sphere`` RDFGrad steps with the sphere's egrad2rgrad, norm, projx and expmap: the
    chord distance to a target (whose Riemannian gradient is shorter than 1, so the default Polyak
    step overshoots a little) falls to 0 within a few steps, the iterates on the sphere."""
    g = torch.Generator().manual_seed(5)
    sphere = geoopt.Sphere()
    target = torch.nn.functional.normalize(torch.randn(16, 5, generator=g, dtype=torch.float64), dim=-1).to(dtype)
    # starts up to about 100 degrees away from their targets
    start = sphere.projx(target + 1.2 * torch.randn(16, 5, generator=g, dtype=torch.float64).to(dtype))
    x = geoopt.ManifoldParameter(start.clone(), manifold=sphere)
    opt = RDFGrad([x], zero_tol=1e-5)  # below the default threshold, to test the steps' precision

    def closure():
        opt.zero_grad()
        f = torch.linalg.vector_norm(x - target, dim=-1)
        f.sum().backward()
        return f

    first = closure().detach()
    assert float(first.min()) > 0.1
    for _ in range(12):
        opt.step(closure)
    # each point stops once its distance changes by less than tol = 1e-5 (or falls below zero_tol)
    assert float(torch.linalg.vector_norm(x.detach() - target, dim=-1).max()) < 1e-4
    assert torch.allclose(x.detach().norm(dim=-1), torch.ones(16, dtype=dtype), atol=1e-6)
    assert opt.active(x).shape == (16,) and not bool(opt.active(x).any())  # each point stopped on its own


def test_one_step_lands_on_a_euclidean_distance_and_per_joint_needs_product_quaternions():
    g = torch.Generator().manual_seed(6)
    target = torch.randn(4, 3, 2, generator=g, dtype=torch.float64)
    x = geoopt.ManifoldParameter(torch.randn(4, 3, 2, generator=g, dtype=torch.float64), manifold=geoopt.Euclidean(ndim=2))
    opt = RDFGrad([x])

    def closure():
        opt.zero_grad()
        f = torch.linalg.vector_norm(x - target, dim=(-2, -1))  # an exact distance: |grad f| = 1
        f.sum().backward()
        return f

    opt.step(closure)
    assert torch.allclose(x.detach(), target, atol=1e-12)
    # the official code's per-joint normalisation has joints only on a ProductQuaternion
    official = ProjectionSettings.preset("official-code")
    assert official.per_joint
    p = geoopt.Sphere().random_uniform(2, 4)
    with pytest.raises(ValueError, match="per_joint=True normalises each joint of a ProductQuaternion"):
        moved_poses(geoopt.Sphere(), p, torch.randn(2, 4), torch.ones(2), torch.ones(2, dtype=torch.bool), official)
