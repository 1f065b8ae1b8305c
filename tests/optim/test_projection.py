"""project(): every method through its standard solver on the shipped body prior."""

from __future__ import annotations

import pytest
import torch

from nrdf_manifolds import PoseSet, ProductQuaternion
from nrdf_manifolds.errors import PoseError
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.math.distance import pose_distance
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.optim.projection import METHODS, project

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # small tensors; see conftest


@pytest.fixture(scope="module")
def setup():
    prior = NRDF.from_pretrained("body")
    val = PoseSet.from_asset("body-val")
    s = sample(val.quaternions, 12, generator=torch.Generator().manual_seed(3))
    return prior, val.to_local(s.poses)


@pytest.mark.parametrize("method", METHODS)
def test_every_method_projects_onto_the_zero_set(setup, method):
    prior, noisy = setup
    with torch.no_grad():
        before = prior(noisy)
    result = project(prior, noisy, method=method, max_steps=40)
    assert result.poses.shape == noisy.shape and result.distances.shape == (12,) and result.steps.shape == (12,)
    ProductQuaternion(20).assert_check_point_on_manifold(result.poses, atol=1e-4, rtol=0)
    assert float(result.distances.median()) < 0.2 * float(before.median())
    assert result.history.shape[1] == 12 and int(result.steps.max()) <= 40
    assert all(p.grad is None and p.requires_grad for p in prior.parameters())


@pytest.mark.parametrize("rule", ["polyak", "polyak-secant"])
def test_polyak_rdfgrad_converges_in_few_steps(setup, rule):
    prior, noisy = setup
    result = project(prior, noisy, method="rdfgrad", step_rule=rule, max_steps=60)
    assert float(result.distances.max()) < 0.01
    assert float(result.steps.float().mean()) < 15


@pytest.mark.parametrize("rule", ["polyak", "polyak-secant"])
def test_project_takes_the_optimizers_steps_as_its_batch_empties(setup, rule):
    """project() steps only the poses still moving (its per-pose state gathered and scattered by
    row); RDFGrad steps every pose of the batch: the same iterates and step counts."""
    import geoopt

    from nrdf_manifolds import ProductQuaternionExact, RDFGrad
    from nrdf_manifolds.math import canonicalize, qnormalize

    prior, noisy = setup
    result = project(prior, noisy, step_rule=rule, max_steps=12)
    x = geoopt.ManifoldParameter(canonicalize(qnormalize(noisy.clone())), manifold=ProductQuaternionExact(20))
    opt = RDFGrad([x], step_rule=rule)

    def closure():
        opt.zero_grad()
        f = prior(x)
        f.sum().backward()
        return f

    for _ in range(12):
        opt.step(closure)
    assert int(result.steps.max()) > 3 and len(set(result.steps.tolist())) > 2  # poses stop at different steps
    assert torch.equal(opt.steps_taken(x), result.steps)
    torch.testing.assert_close(x.detach(), result.poses, atol=1e-5, rtol=0)


def test_bad_input(setup):
    prior, noisy = setup
    with pytest.raises(ValueError, match="unknown projection method"):
        project(prior, noisy, method="newton")
    with pytest.raises(PoseError, match=r"K=20"):
        project(prior, noisy[:, :16])


# Each rule checked where it promises descent. Line searches (pymanopt): every step. Steps
# normalised by the field's value (RDFGrad, Pose-NDF's SGD + renorm) shrink with f, so they
# descend until f is near the field's accuracy at the data (a few hundredths of a radian):
# checked while f > 0.02. Plain learning rates (RSGD, RAdam) descend only where lr times the
# field's curvature is small; near the data the learned field is steep in the directions the data
# never varies in (|grad f| up to ~10, feature standardisation), so they overshoot there:
# checked while f > 0.1, at lr 0.002 (at 0.005 the shipped body prior overshoots on one pose).
MONOTONE = [
    ("rdfgrad", dict(step_rule="polyak"), 0.02),
    ("rdfgrad", dict(step_rule="polyak", lr=0.5), 0.02),
    ("rdfgrad", dict(step_rule="rdfgrad", lr=0.2), 0.02),
    ("sgd-renorm", dict(lr=0.2), 0.02),
    ("rsgd", dict(lr=0.002), 0.1),
    ("radam", dict(lr=0.002), 0.1),
    ("pymanopt-sd", {}, 1e-12),  # line searches: every step descends, down to the flat zero set
    ("pymanopt-cg", {}, 1e-12),
]


@pytest.mark.parametrize("method,options,floor", MONOTONE, ids=[f"{m}-{'-'.join(map(str, o.values()))}" for m, o, _ in MONOTONE])
def test_each_method_descends_within_its_rule(setup, method, options, floor):
    prior, noisy = setup
    h = project(prior, noisy, method=method, max_steps=30, **options).history.double()
    before, after = h[:-1], h[1:]
    checked = (before > floor) & ~torch.isnan(after)
    assert int(checked.sum()) >= int((h[0] > floor).sum())  # the rule is exercised on every pose not already on the zero set
    assert float((after - before)[checked].max()) <= 1e-6
    first, last = h[0], torch.stack([c[~torch.isnan(c)][-1] for c in h.T])
    assert bool(((last < first) | (first <= floor)).all())


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
@pytest.mark.parametrize("rgrad", ["exact", "prop2"])
@pytest.mark.parametrize("step", ["rdfgrad", "polyak", "polyak-secant"])
def test_rdfgrad_iterates_stay_unit_without_renormalising(setup, dtype, rgrad, step):
    """Exp-map steps keep |q| = 1 over 60 steps (tol 0: no pose stops): float64 to 1e-12, float32
    to 3e-7, a few roundings of one cast (RDFGrad evaluates the step in float64 from the projected
    base point, so casts do not accumulate; in float32 rounding alone drifted 2.3e-6 in 60 steps)."""
    import geoopt

    from nrdf_manifolds import ProductQuaternionExact, RDFGrad
    from nrdf_manifolds.math import qnormalize

    prior, noisy = setup
    x = geoopt.ManifoldParameter(qnormalize(noisy.to(dtype)), manifold=ProductQuaternionExact(20, rgrad=rgrad))
    opt = RDFGrad([x], step_rule=step, tol=0.0, zero_tol=0.0)

    def closure():
        opt.zero_grad()
        f = prior(x.float()).to(dtype)
        f.sum().backward()
        return f

    worst = 0.0
    for _ in range(60):
        opt.step(closure)
        worst = max(worst, float((torch.linalg.vector_norm(x.detach(), dim=-1) - 1).abs().max()))
    assert worst < (3e-7 if dtype == torch.float32 else 1e-12)
    assert bool(torch.isfinite(x).all()) and int(opt.steps_taken(x).max()) > 5


def test_steps_differ_across_the_batch_and_converged_poses_stop(setup):
    prior, noisy = setup
    on_manifold = PoseSet.from_asset("body-train").local_quaternions()[:4]
    poses = torch.cat([noisy, on_manifold])
    result = project(prior, poses, method="rdfgrad", step_rule="polyak", max_steps=60)
    steps = result.steps
    assert len(set(steps.tolist())) > 2
    # a stopped pose has NaN history afterwards and its final distance is the last one recorded
    for b in range(poses.shape[0]):
        col = result.history[:, b]
        seen = col[~torch.isnan(col)]
        assert len(seen) == int(steps[b]) + 1 or int(steps[b]) == 60
        assert bool(torch.isnan(col[len(seen) :]).all())
    # training poses sit at f ~ 1e-4: they stop early, barely move (measured 0.004-0.021 rad)
    # and never produce NaN
    assert bool(torch.isfinite(result.poses).all()) and bool((steps[-4:] <= 20).all())
    assert float(pose_distance(result.poses[-4:], on_manifold, "l2").max()) < 0.05


def test_zero_field_and_zero_gradient_give_no_nan(setup):
    _, noisy = setup

    class Flat(torch.nn.Module):
        """f = 0 everywhere: every pose already on the manifold, with g = 0."""

        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(()))

        def forward(self, x):
            return self.w * x.sum(dim=(-2, -1))

    for method in ("rdfgrad", "sgd-renorm", "rsgd", "radam"):
        result = project(Flat(), noisy, method=method, max_steps=5)
        assert bool(torch.isfinite(result.poses).all()) and bool(torch.isfinite(result.distances).all())
        torch.testing.assert_close(result.poses.abs(), noisy.abs(), atol=1e-5, rtol=0)  # start normalised only


@pytest.mark.parametrize("method,options", [("rdfgrad", dict(step_rule="rdfgrad", lr=1.0)), ("rsgd", dict(lr=0.1)), ("sgd-renorm", {})])
def test_keep_best_returns_each_poses_lowest_iterate(setup, method, options):
    prior, noisy = setup
    last = project(prior, noisy, method=method, max_steps=25, **options)
    best = project(prior, noisy, method=method, max_steps=25, keep_best=True, **options)
    lowest = torch.stack([c[~torch.isnan(c)].min() for c in last.history.T]).to(best.distances)
    torch.testing.assert_close(best.distances, lowest, atol=1e-6, rtol=0)
    with torch.no_grad():
        torch.testing.assert_close(prior(best.poses.float()).to(best.distances), best.distances, atol=1e-5, rtol=0)
    assert bool((best.distances <= last.distances + 1e-7).all()) and bool(
        (best.distances < last.history[0].to(best.distances) + 1e-7).all()
    )
    torch.testing.assert_close(best.steps, last.steps)


# ------------------------------------------------------------------ options are explicit and checked
def test_an_option_with_a_typo_or_for_another_method_is_refused(setup):
    prior, noisy = setup
    with pytest.raises(TypeError, match="alhpa"):
        project(prior, noisy, method="rdfgrad", alhpa=5.0)
    with pytest.raises(TypeError, match="step_rule= applies to method 'rdfgrad'"):
        project(prior, noisy, method="sgd-renorm", step_rule="polyak")
    with pytest.raises(TypeError, match="momentum= applies to method 'rsgd'"):
        project(prior, noisy, method="radam", momentum=0.9)
    with pytest.raises(TypeError, match="rgrad= applies"):
        project(prior, noisy, method="sgd-renorm", rgrad="exact")


@pytest.mark.parametrize(
    "options,match",
    [
        (dict(tol=float("nan")), "tol"),
        (dict(tol=-1.0), "tol"),
        (dict(max_steps=-1), "max_steps"),
        (dict(lr=float("nan")), "lr"),
        (dict(method="rsgd", lr=float("nan")), "lr"),
        (dict(lr=float("inf")), "lr"),
        (dict(method="rsgd", momentum=float("nan")), "momentum"),
    ],
)
def test_non_finite_and_out_of_range_options_are_refused(setup, options, match):
    prior, noisy = setup
    with pytest.raises(ValueError, match=match):
        project(prior, noisy, **options)


def test_integer_poses_and_empty_batches(setup):
    prior, noisy = setup
    with pytest.raises(PoseError, match="floating-point"):
        project(prior, torch.zeros(2, 20, 4, dtype=torch.int64))
    for method in METHODS:
        result = project(prior, noisy[:0], method=method)
        assert result.poses.shape == (0, 20, 4) and result.steps.shape == (0,) and result.distances.shape == (0,)
    zero = project(prior, noisy, max_steps=0)  # no step: the starts, evaluated
    assert int(zero.steps.max()) == 0 and zero.history.shape == (1, 12)


def test_the_result_records_the_settings_it_ran_with(setup):
    prior, noisy = setup
    from nrdf_manifolds.optim.settings import BASELINE_LR, PRESETS, default_settings

    assert project(prior, noisy[:2], max_steps=3).settings == default_settings().replace(max_steps=3)
    assert project(prior, noisy[:2], settings="paper", max_steps=3).settings == PRESETS["paper"].replace(max_steps=3)
    assert project(prior, noisy[:2], method="rsgd", max_steps=3).settings.lr == BASELINE_LR["rsgd"]


class _FlatZeroSet(torch.nn.Module):
    """max(0, d(x, y) - r) to a pose y: exactly 0, with an exactly zero gradient, within r of y."""

    def __init__(self, y: torch.Tensor, r: float = 0.3):
        super().__init__()
        self.register_buffer("y", y)
        self.r = r
        self.num_joints = y.shape[0]
        self.anchor = torch.nn.Parameter(torch.zeros(()), requires_grad=False)  # project() reads the dtype

    def forward(self, x):
        return torch.relu(pose_distance(x, self.y.to(x)) - self.r)


@pytest.mark.parametrize("method", METHODS)
def test_every_method_stops_cleanly_on_a_flat_zero_set(method):
    """pymanopt's line searches and conjugate-gradient update divide by quantities that vanish
    where the field is exactly flat; every method must still end finite, on the zero set."""
    g = torch.Generator().manual_seed(5)
    y = torch.nn.functional.normalize(torch.randn(6, 4, generator=g, dtype=torch.float64), dim=-1)
    field = _FlatZeroSet(y).double()
    x = torch.nn.functional.normalize(y + 0.6 * torch.randn(4, 6, 4, generator=g, dtype=torch.float64), dim=-1)
    result = project(field, x, method=method, max_steps=200, zero_tol=1e-5, **({"lr": 0.05} if method in ("rsgd", "radam") else {}))
    assert bool(torch.isfinite(result.poses).all()) and bool(torch.isfinite(result.distances).all())
    assert float(result.distances.max()) < 1e-3


def test_the_first_projection_builds_no_optimizer():
    # A torch.optim.Optimizer's first construction imports torch._dynamo (seconds): project()
    # with the defaults must not pay it. A fresh interpreter, as for a script or a command.
    import subprocess
    import sys

    code = (
        "import sys, torch\n"
        "from nrdf_manifolds import NRDF, project\n"
        "prior = NRDF.from_pretrained('hand')\n"
        "x = prior.uncenter(prior.reference.expand(3, -1, -1).clone())\n"
        "x = torch.nn.functional.normalize(x + 0.3 * torch.randn(x.shape, generator=torch.Generator().manual_seed(0)), dim=-1)\n"
        "r = project(prior, x)\n"
        "print(int(r.steps.sum()), 'torch._dynamo' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    steps, dynamo = done.stdout.split()
    assert int(steps) > 0 and dynamo == "False"
