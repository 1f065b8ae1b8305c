"""The geoopt adapter: the manifold contract, parametrised over batch shapes, dtypes and rgrad."""

from __future__ import annotations

import copy
import io
import math
import pickle

import geoopt
import pytest
import torch

from nrdf_manifolds import RGRAD_VARIANTS, ProductQuaternion, ProductQuaternionExact
from nrdf_manifolds.math import qmul

K = 6
RGRADS = list(RGRAD_VARIANTS)


@pytest.fixture(params=RGRADS)
def manifold(request) -> ProductQuaternion:
    return ProductQuaternion(K, rgrad=request.param)


def _point(manifold, batch, dtype, gen):
    return manifold.random(*batch, K, 4, dtype=dtype, generator=gen)


def _tangent(manifold, x, gen, scale=1.0):
    return manifold.proju(x, scale * torch.randn(x.shape, generator=gen, dtype=x.dtype))


def _flip_some(x, gen):
    signs = torch.where(torch.rand(x.shape[:-1] + (1,), generator=gen) < 0.5, -1.0, 1.0).to(x)
    return x * signs


TOL = {torch.float32: dict(atol=5e-5, rtol=1e-4), torch.float64: dict(atol=1e-10, rtol=1e-9)}


def test_projx_is_idempotent_and_lands_on_the_manifold(manifold, batch, dtype, gen):
    raw = torch.randn(*batch, K, 4, generator=gen, dtype=dtype) * 3
    x = manifold.projx(raw)
    manifold.assert_check_point_on_manifold(x)
    torch.testing.assert_close(manifold.projx(x), x, **TOL[dtype])


def test_proju_and_egrad2rgrad_are_tangent(manifold, batch, dtype, gen):
    x = _point(manifold, batch, dtype, gen)
    g = torch.randn(x.shape, generator=gen, dtype=dtype)
    for v in (manifold.proju(x, g), manifold.egrad2rgrad(x, g)):
        manifold.assert_check_vector_on_tangent(x, v, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(manifold.proju(x, manifold.proju(x, g)), manifold.proju(x, g), **TOL[dtype])


def test_egrad2rgrad_variants(manifold, dtype, gen):
    x = _point(manifold, (50,), dtype, gen)
    g = torch.randn(x.shape, generator=gen, dtype=dtype)
    rg = manifold.egrad2rgrad(x, g)
    exact = manifold.proju(x, g)
    torch.testing.assert_close(manifold.norm(x, rg), manifold.norm(x, exact), **TOL[dtype])
    assert bool((manifold.inner(x, rg, exact) > 0).all())
    if manifold.rgrad == "exact":
        torch.testing.assert_close(rg, exact)
    else:
        assert float((rg - exact).abs().max()) > 1e-2


def test_expmap_of_logmap_recovers_y_up_to_sign(manifold, batch, dtype, gen):
    x = _point(manifold, batch, dtype, gen)
    y = _point(manifold, batch, dtype, gen)
    back = manifold.expmap(x, manifold.logmap(x, y))
    torch.testing.assert_close((back * y).sum(-1).abs(), torch.ones(y.shape[:-1], dtype=dtype), **TOL[dtype])
    torch.testing.assert_close(manifold.logmap(x, x), torch.zeros_like(x), **TOL[dtype])


def test_dist_along_expmap_equals_norm_inside_injectivity_radius(manifold, batch, dtype, gen):
    x = _point(manifold, batch, dtype, gen)
    u = _tangent(manifold, x, gen)
    # every joint's |u_j| < pi/2
    u = u / u.norm(dim=-1, keepdim=True) * (math.pi / 2 - 0.05) * torch.rand(u.shape[:-1] + (1,), generator=gen, dtype=dtype)
    y = manifold.expmap(x, u)
    torch.testing.assert_close(manifold.dist(x, y), manifold.norm(x, u), **TOL[dtype])
    torch.testing.assert_close(manifold.dist2(x, y), manifold.norm(x, u) ** 2, **TOL[dtype])


def test_dist_is_invariant_to_flipping_joints(manifold, batch, dtype, gen):
    x = _point(manifold, batch, dtype, gen)
    y = _point(manifold, batch, dtype, gen)
    d = manifold.dist(x, y)
    torch.testing.assert_close(manifold.dist(_flip_some(x, gen), y), d, **TOL[dtype])
    torch.testing.assert_close(manifold.dist(x, _flip_some(y, gen)), d, **TOL[dtype])
    torch.testing.assert_close(manifold.dist(y, x), d, **TOL[dtype])


def test_batched_results_equal_per_item_results(manifold, dtype, gen):
    x = _point(manifold, (4,), dtype, gen)
    y = _point(manifold, (4,), dtype, gen)
    g = torch.randn(x.shape, generator=gen, dtype=dtype)
    u = _tangent(manifold, x, gen)
    ops = {
        "expmap": lambda a, b, c, v: manifold.expmap(a, v),
        "retr": lambda a, b, c, v: manifold.retr(a, v),
        "logmap": lambda a, b, c, v: manifold.logmap(a, b),
        "egrad2rgrad": lambda a, b, c, v: manifold.egrad2rgrad(a, c),
        "dist": lambda a, b, c, v: manifold.dist(a, b),
        "inner": lambda a, b, c, v: manifold.inner(a, v, c),
        "transp": lambda a, b, c, v: manifold.transp(a, b, v),
    }
    for name, op in ops.items():
        batched = op(x, y, g, u)
        for i in range(4):
            torch.testing.assert_close(batched[i], op(x[i], y[i], g[i], u[i]), msg=name, **TOL[dtype])


def test_metric_shapes_and_keepdim(manifold, gen):
    x = _point(manifold, (3, 2), torch.float64, gen)
    u = _tangent(manifold, x, gen)
    assert manifold.inner(x, u).shape == (3, 2)
    assert manifold.inner(x, u, keepdim=True).shape == (3, 2, 1, 1)
    assert manifold.norm(x, u, keepdim=True).shape == (3, 2, 1, 1)
    assert manifold.dist(x, x, keepdim=True).shape == (3, 2, 1, 1)
    assert manifold.dist2(x, x, keepdim=True).shape == (3, 2, 1, 1)
    assert manifold.component_inner(x, u).shape == (3, 2, K, 1)
    torch.testing.assert_close(manifold.component_inner(x, u).sum((-2, -1)), manifold.inner(x, u))
    torch.testing.assert_close(manifold.norm(x, u) ** 2, manifold.inner(x, u))


def test_retractions_and_transports_stay_on_the_manifold(manifold, dtype, gen):
    x = _point(manifold, (10,), dtype, gen)
    u = _tangent(manifold, x, gen, scale=0.7)
    v = _tangent(manifold, x, gen)
    for y, w in (manifold.retr_transp(x, u, v), manifold.expmap_transp(x, u, v)):
        manifold.assert_check_point_on_manifold(y)
        manifold.assert_check_vector_on_tangent(y, w, atol=1e-5, rtol=1e-5)
    y = manifold.retr(x, u)
    manifold.assert_check_vector_on_tangent(y, manifold.transp(x, y, v), atol=1e-5, rtol=1e-5)
    # The retraction agrees with the exponential to second order.
    small = 1e-3 * u
    assert float((manifold.retr(x, small) - manifold.expmap(x, small)).abs().max()) < 1e-6


def test_expmap_projects_non_tangent_input(manifold, gen):
    # geoopt's RiemannianSGD seeds momentum with the raw Euclidean gradient: the first step's
    # vector is not tangent, and the point must still stay on the manifold.
    x = _point(manifold, (5,), torch.float64, gen)
    raw = torch.randn(x.shape, generator=gen, dtype=torch.float64)
    manifold.assert_check_point_on_manifold(manifold.expmap(x, raw), atol=1e-12, rtol=0)
    manifold.assert_check_point_on_manifold(manifold.retr(x, raw), atol=1e-12, rtol=0)


def test_exact_variant_retracts_with_the_exponential(gen):
    for rgrad in RGRADS:
        m = ProductQuaternionExact(K, rgrad=rgrad)
        x = _point(m, (5,), torch.float64, gen)
        u = _tangent(m, x, gen)
        v = _tangent(m, x, gen)
        torch.testing.assert_close(m.retr(x, u), m.expmap(x, u))
        y, w = m.retr_transp(x, u, v)
        torch.testing.assert_close(y, m.expmap(x, u))
        torch.testing.assert_close(w, m.proju(y, v))
        assert "exact" in repr(m) and isinstance(m, ProductQuaternion)


def test_expmap_matches_the_papers_lie_form(gen):
    m = ProductQuaternion(K)
    x = _point(m, (5,), torch.float64, gen)
    xi = torch.randn(5, K, 3, generator=gen, dtype=torch.float64)
    from nrdf_manifolds.math import qexp

    body = torch.cat((torch.zeros(5, K, 1, dtype=torch.float64), xi), -1)  # pure quaternion
    torch.testing.assert_close(m.expmap(x, qmul(x, body)), qmul(x, qexp(xi)))


def test_random_and_origin(manifold, gen):
    r = manifold.random(7, K, 4, generator=gen)
    assert isinstance(r, geoopt.ManifoldTensor) and r.shape == (7, K, 4) and r.manifold is manifold
    manifold.assert_check_point_on_manifold(r)
    o = manifold.origin(2, K, 4, dtype=torch.float64)
    assert o.dtype == torch.float64
    torch.testing.assert_close(o[..., 0], torch.ones(2, K, dtype=torch.float64))
    assert float(o[..., 1:].abs().max()) == 0
    with pytest.raises(ValueError, match=r"K=6, 4"):
        manifold.random(7, K + 1, 4)


# ---------------------------------------------------------------------- numerics
SPECIAL = {
    "identity": lambda x: torch.zeros_like(x).index_fill_(-1, torch.tensor([0]), 1.0),
    "antipode": lambda x: -x,
    "w=0": lambda x: torch.nn.functional.normalize(x * torch.tensor([0.0, 1, 1, 1]).to(x), dim=-1),
}


@pytest.mark.parametrize("where", ["identity", "antipode", "w=0", "zero tangent"])
def test_values_and_gradients_are_finite_at_special_points(manifold, where, dtype, gen):
    base = _point(manifold, (3,), dtype, gen).detach()
    if where == "identity":
        x, y = SPECIAL["identity"](base), SPECIAL["identity"](base)
    elif where == "antipode":
        x, y = base, -base
    elif where == "w=0":
        x = SPECIAL["w=0"](base)
        y = x.clone()
    else:
        x, y = base, base.clone()
    u = torch.zeros_like(x) if where in ("zero tangent", "identity") else _tangent(manifold, x, gen, 0.3)
    x = x.clone().requires_grad_()
    y = y.clone().requires_grad_()
    u = u.clone().requires_grad_()
    outputs = {
        "expmap": manifold.expmap(x, u),
        "logmap": manifold.logmap(x, y),
        "dist": manifold.dist(x, y),
        "dist2": manifold.dist2(x, y),
        "egrad2rgrad": manifold.egrad2rgrad(x, u + 0.1),
        "norm": manifold.norm(x, u),
    }
    for name, out in outputs.items():
        assert torch.isfinite(out).all(), name
        grads = torch.autograd.grad(out.sum(), (x, y, u), allow_unused=True)
        for g in grads:
            assert g is None or torch.isfinite(g).all(), name


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "shape, message",
    [((4, K + 1, 4), r"K=6, 4\).*\(4, 7, 4\)"), ((4, K, 3), r"K=6, 4\).*\(4, 6, 3\)"), ((4,), r"K=6, 4\)")],
)
def test_wrong_shapes_are_rejected_with_the_expected_shape(shape, message):
    m = ProductQuaternion(K)
    with pytest.raises(ValueError, match=message):
        geoopt.ManifoldParameter(torch.randn(shape), manifold=m)
    with pytest.raises(ValueError, match=message):
        m.assert_check_point(torch.randn(shape))


def test_nan_and_non_unit_points_name_the_failing_check():
    m = ProductQuaternion(K)
    with pytest.raises(ValueError, match="NaN or infinite"):
        m.assert_check_point_on_manifold(torch.full((2, K, 4), float("nan")))
    with pytest.raises(ValueError, match="non-unit quaternions"):
        m.assert_check_point_on_manifold(torch.randn(2, K, 4) * 2)
    x = m.random(2, K, 4)
    with pytest.raises(ValueError, match="not tangent"):
        m.assert_check_vector_on_tangent(x, x.clone())
    ok, reason = m.check_point_on_manifold(torch.randn(2, K, 4) * 2, explain=True)
    assert not ok and "non-unit" in reason


@pytest.mark.parametrize("K_bad, exc", [(0, ValueError), (-2, ValueError), (2.5, TypeError), ("3", TypeError), (True, TypeError)])
def test_bad_constructor_arguments(K_bad, exc):
    with pytest.raises(exc, match="K"):
        ProductQuaternion(K_bad)


def test_unknown_rgrad_is_rejected():
    with pytest.raises(ValueError, match=r"rgrad must be one of \('prop2', 'exact'\)"):
        ProductQuaternion(3, rgrad="riemannian")


# ---------------------------------------------------------------------- geoopt integration
def test_manifold_parameter_proj_and_repr():
    m = ProductQuaternion(K)
    # In-place projection of a leaf that requires grad needs no_grad (torch rule, as for
    # geoopt's own manifolds).
    with torch.no_grad():
        p = geoopt.ManifoldParameter(torch.randn(8, K, 4), manifold=m).proj_()
    m.assert_check_point_on_manifold(p)
    assert p.requires_grad and "ProductQuaternion(K=6, rgrad='exact')" in repr(p)


@pytest.mark.parametrize("cls", [ProductQuaternion, ProductQuaternionExact])
def test_pickle_and_deepcopy_round_trips(cls, gen):
    m = cls(K, rgrad="exact")
    p = geoopt.ManifoldParameter(m.random(3, K, 4, generator=gen), manifold=m)
    for clone in (pickle.loads(pickle.dumps(p)), copy.deepcopy(p)):
        assert isinstance(clone, geoopt.ManifoldParameter)
        assert type(clone.manifold) is cls and clone.manifold.K == K and clone.manifold.rgrad == "exact"
        torch.testing.assert_close(clone.detach(), p.detach())
        u = torch.randn(3, K, 4, generator=gen)
        torch.testing.assert_close(clone.manifold.egrad2rgrad(clone, u), m.egrad2rgrad(p, u))
    buffer = io.BytesIO()
    torch.save(m, buffer)
    buffer.seek(0)
    assert torch.load(buffer, weights_only=False).K == K


@pytest.mark.parametrize("rgrad", RGRADS)
@pytest.mark.parametrize(
    "make",
    [
        lambda ps: geoopt.optim.RiemannianSGD(ps, lr=0.1),
        lambda ps: geoopt.optim.RiemannianSGD(ps, lr=0.1, momentum=0.9, nesterov=True),
        lambda ps: geoopt.optim.RiemannianAdam(ps, lr=0.01),
    ],
    ids=["rsgd", "rsgd-nesterov", "radam"],
)
def test_optimiser_state_dict_round_trip_reproduces_the_trajectory(make, rgrad, gen):
    m = ProductQuaternion(K, rgrad=rgrad)
    target = m.random(4, K, 4, generator=gen)
    start = m.random(4, K, 4, generator=gen)

    def run(param, opt, steps):
        for _ in range(steps):
            opt.zero_grad()
            m.dist2(param, target).sum().backward()
            opt.step()

    a = geoopt.ManifoldParameter(start.clone(), manifold=m)
    opt_a = make([a])
    run(a, opt_a, 3)
    state = copy.deepcopy(opt_a.state_dict())
    b = geoopt.ManifoldParameter(a.detach().clone(), manifold=m)
    opt_b = make([b])
    opt_b.load_state_dict(state)
    run(a, opt_a, 4)
    run(b, opt_b, 4)
    torch.testing.assert_close(b.detach(), a.detach())
    m.assert_check_point_on_manifold(a)
