"""One manifold contract, in the manner of geoopt's own manifold tests, over both adapters
(``nrdf_manifolds.geoopt`` on torch, ``nrdf_manifolds.pymanopt`` on numpy), both gradient variants
(Prop. 2 and exact) and both float dtypes, on poses hypothesis draws where the formulas are most
fragile: at the identity and its antipode, on and near ``w = 0`` (the cut between the two
hemispheres), with second poses at, next to or a half turn from the first one's antipode, and with
zero-length and tiny tangent vectors.

Every property holds on every draw: projx idempotent, proju tangent and idempotent, expmap and
retr land on the manifold, expmap inverts logmap (up to each joint's sign), dist symmetric,
invariant to antipodes and equal to the length of the log, egrad2rgrad and transp tangent, and no
NaN or inf anywhere (values, and the geoopt adapter's gradients).
"""

from __future__ import annotations

from typing import Callable, Dict, List

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import nrdf_manifolds.geoopt as nrdf_geoopt
import nrdf_manifolds.pymanopt as nrdf_pymanopt

K = 3  # joints per pose: enough for mixed special joints in one pose, small enough to stay fast
#: Few examples per property (the fast suite runs every combination); derandomized, so a failure
#: in CI reproduces anywhere with the same draw.
CONTRACT = settings(max_examples=15, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


class Adapter:
    """One adapter's maps, on one pose ``(K, 4)`` in and float64 torch out, so one set of
    properties checks both libraries."""

    def __init__(self, library: str, rgrad: str, dtype: torch.dtype, exact_retr: bool = False):
        self.library, self.rgrad, self.dtype = library, rgrad, dtype
        module = nrdf_geoopt if library == "geoopt" else nrdf_pymanopt
        cls = module.ProductQuaternionExact if exact_retr else module.ProductQuaternion
        self.m = cls(K, rgrad=rgrad)
        self.atol = 1e-9 if dtype == torch.float64 else 2e-5

    def __repr__(self) -> str:
        return f"{self.library}-{self.rgrad}-{str(self.dtype).split('.')[-1]}"

    def _in(self, a: np.ndarray):
        if self.library == "geoopt":
            return torch.as_tensor(a, dtype=self.dtype)
        return np.asarray(a, dtype=torch.empty((), dtype=self.dtype).numpy().dtype)

    def call(self, name: str, *arrays: np.ndarray) -> torch.Tensor:
        names = {
            "proju": "projection",
            "expmap": "exp",
            "retr": "retraction",
            "logmap": "log",
            "egrad2rgrad": "euclidean_to_riemannian_gradient",
            "transp": "transport",
        }
        fn = getattr(self.m, name if self.library == "geoopt" else names.get(name, name))
        out = fn(*(self._in(a) for a in arrays))
        return torch.as_tensor(np.asarray(out) if not isinstance(out, torch.Tensor) else out).double()

    def projx(self, a: np.ndarray) -> torch.Tensor:
        if self.library == "geoopt":
            return self.call("projx", a)
        return torch.as_tensor(a / np.linalg.norm(a, axis=-1, keepdims=True))  # pymanopt has no projx

    def dist(self, a: np.ndarray, b: np.ndarray) -> float:
        return float(self.call("dist", a, b))


ADAPTERS = [
    Adapter(lib, rgrad, dtype) for lib in ("geoopt", "pymanopt") for rgrad in ("prop2", "exact") for dtype in (torch.float32, torch.float64)
]
each_adapter = pytest.mark.parametrize("ad", ADAPTERS, ids=repr)


# ------------------------------------------------------------------ what hypothesis draws
def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 1e-3 else np.array([1.0, 0.0, 0.0, 0.0])


@st.composite
def joints(draw) -> np.ndarray:
    """One unit quaternion ``w, x, y, z``: the identity, its antipode, exactly or nearly ``w = 0``, or any."""
    kind = draw(st.sampled_from(["identity", "minus identity", "w=0", "near w=0", "any"]))
    v = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
    if kind == "identity":
        return np.array([1.0, 0.0, 0.0, 0.0])
    if kind == "minus identity":
        return np.array([-1.0, 0.0, 0.0, 0.0])
    if kind in ("w=0", "near w=0"):
        w = 0.0 if kind == "w=0" else draw(st.sampled_from([1e-12, -1e-12, 1e-7, -1e-7, 1e-4, -1e-4]))
        axis = _unit(np.concatenate([[0.0], v[1:]]))[1:]
        if not axis.any():
            axis = np.array([0.0, 0.0, 1.0])
        return np.concatenate([[w], np.sqrt(1 - w * w) * axis / np.linalg.norm(axis)])
    return _unit(v)


poses = st.lists(joints(), min_size=K, max_size=K).map(np.stack)


@st.composite
def pose_pairs(draw):
    """``(x, y)``: y is x, its antipode, x with some joints flipped, next to the antipode, a half
    turn away (each joint of y orthogonal to x's: the cut locus of the log), or another pose."""
    x = draw(poses)
    kind = draw(st.sampled_from(["same", "antipode", "some flipped", "near antipode", "half turn", "other"]))
    if kind == "same":
        return x, x.copy()
    if kind == "antipode":
        return x, -x
    if kind == "some flipped":
        signs = np.array(draw(st.lists(st.sampled_from([-1.0, 1.0]), min_size=K, max_size=K)))
        return x, x * signs[:, None]
    if kind == "near antipode":
        y = -x + draw(st.sampled_from([1e-9, 1e-6, 1e-3])) * np.array([0.3, -0.5, 0.2, 0.7])
        return x, y / np.linalg.norm(y, axis=-1, keepdims=True)
    if kind == "half turn":  # x_j (0, a): the rotation by 180 degrees about a after x_j
        a = _unit(np.concatenate([[0.0], np.array(draw(st.lists(st.floats(-1, 1), min_size=3, max_size=3)))]))
        a = a if a[0] == 0 else np.array([0.0, 0.0, 1.0, 0.0])
        w, v = x[:, :1], x[:, 1:]
        y = np.concatenate([-(v * a[1:]).sum(-1, keepdims=True), w * a[1:] + np.cross(v, a[1:])], axis=-1)
        return x, y
    return x, draw(poses)


@st.composite
def tangents(draw, scales=(0.0, 1e-12, 1e-6, 0.3, 1.5, 3.0)) -> np.ndarray:
    """An ambient vector ``(K, 4)``: zero, tiny, or up to a few radians long (projected later)."""
    v = np.array(draw(st.lists(st.floats(-1, 1), min_size=4 * K, max_size=4 * K))).reshape(K, 4)
    return draw(st.sampled_from(scales)) * v


def _tangent_at(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    return v - (x * v).sum(-1, keepdims=True) * x


def _finite(*tensors: torch.Tensor) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in tensors)


def _unit_joints(q: torch.Tensor, atol: float) -> bool:
    return bool(torch.allclose(q.norm(dim=-1), torch.ones(q.shape[:-1], dtype=q.dtype), atol=atol))


def _tangent(x: torch.Tensor, u: torch.Tensor, atol: float) -> bool:
    return bool(((x * u).sum(-1).abs() <= atol * (1 + u.norm(dim=-1))).all())


def _same_up_to_sign(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.minimum((a - b).norm(dim=-1), (a + b).norm(dim=-1)).max()


# ------------------------------------------------------------------ the contract
@each_adapter
@CONTRACT
@given(x=poses, noise=tangents())
def test_projx_is_idempotent_and_proju_tangent_and_idempotent(ad, x, noise):
    off = x * 1.7 + 0.1 * noise  # off the manifold, scaled
    p = ad.projx(off.astype(np.float64))
    assert _finite(p) and _unit_joints(p, ad.atol)
    torch.testing.assert_close(ad.projx(p.numpy()), p, atol=ad.atol, rtol=0)
    u = ad.call("proju", x, noise)
    assert _finite(u) and _tangent(torch.as_tensor(x), u, ad.atol)
    torch.testing.assert_close(ad.call("proju", x, u.numpy()), u, atol=ad.atol, rtol=0)


@each_adapter
@CONTRACT
@given(x=poses, v=tangents())
def test_expmap_and_retr_land_on_the_manifold(ad, x, v):
    u = _tangent_at(x, v)
    for name in ("expmap", "retr"):
        y = ad.call(name, x, u)
        assert _finite(y) and _unit_joints(y, ad.atol), name
    if not u.any():  # a zero-length step stays where it is
        torch.testing.assert_close(ad.call("expmap", x, u), torch.as_tensor(x), atol=ad.atol, rtol=0)
        torch.testing.assert_close(ad.call("retr", x, u), torch.as_tensor(x), atol=ad.atol, rtol=0)
    exact = Adapter(ad.library, ad.rgrad, ad.dtype, exact_retr=True)  # ProductQuaternionExact: retr is expmap
    torch.testing.assert_close(exact.call("retr", x, u), ad.call("expmap", x, u), atol=ad.atol, rtol=0)


@each_adapter
@CONTRACT
@given(pair=pose_pairs())
def test_logmap_is_tangent_and_expmap_inverts_it(ad, pair):
    x, y = pair
    u = ad.call("logmap", x, y)
    assert _finite(u) and _tangent(torch.as_tensor(x), u, ad.atol)
    assert bool((u.norm(dim=-1) <= np.pi / 2 + ad.atol).all())  # the shortest arc to y or -y
    back = ad.call("expmap", x, u.numpy())
    # float32 loses about sqrt(eps) of the angle where a joint of y is next to x or -x
    tol = 10 * ad.atol if ad.dtype == torch.float64 else 2e-3
    assert float(_same_up_to_sign(back, torch.as_tensor(y))) < tol


@each_adapter
@CONTRACT
@given(pair=pose_pairs(), signs=st.lists(st.sampled_from([-1.0, 1.0]), min_size=K, max_size=K))
def test_dist_is_symmetric_antipodal_and_the_length_of_the_log(ad, pair, signs):
    x, y = pair
    d = ad.dist(x, y)
    assert np.isfinite(d) and 0 <= d <= np.sqrt(K) * np.pi / 2 + ad.atol
    tol = 10 * ad.atol if ad.dtype == torch.float64 else 2e-3
    assert abs(ad.dist(y, x) - d) < tol
    assert abs(ad.dist(x, y * np.array(signs)[:, None]) - d) < tol  # q and -q are one rotation
    assert abs(ad.dist(x, -y) - d) < tol
    assert abs(float(ad.call("logmap", x, y).norm()) - d) < tol
    assert ad.dist(x, x) < tol and ad.dist(x, -x) < tol


@each_adapter
@CONTRACT
@given(x=poses, g=tangents(scales=(0.0, 1e-12, 1.0, 100.0)))
def test_egrad2rgrad_is_a_tangent_descent_direction(ad, x, g):
    r = ad.call("egrad2rgrad", x, g)
    xt = torch.as_tensor(x)
    assert _finite(r) and _tangent(xt, r, ad.atol * max(1.0, float(np.abs(g).max())))
    # both variants are descent directions: <r, g> >= 0 (zero only where the tangent part of g is)
    assert float((r * torch.as_tensor(g)).sum()) >= -ad.atol * max(1.0, float((g * g).sum()))
    if not g.any():
        assert not bool(r.any())


@each_adapter
@CONTRACT
@given(pair=pose_pairs(), v=tangents())
def test_transp_lands_in_the_target_tangent_space(ad, pair, v):
    x, y = pair
    w = ad.call("transp", x, y, _tangent_at(x, v))
    assert _finite(w) and _tangent(torch.as_tensor(y), w, ad.atol)


# ------------------------------------------------------------------ gradients (geoopt: autograd)
GEOOPT = [ad for ad in ADAPTERS if ad.library == "geoopt"]


def _grads(fn: Callable[..., torch.Tensor], *arrays: np.ndarray, dtype: torch.dtype) -> List[torch.Tensor]:
    leaves = [torch.as_tensor(a, dtype=dtype).requires_grad_(True) for a in arrays]
    fn(*leaves).sum().backward()
    return [leaf.grad if leaf.grad is not None else torch.zeros_like(leaf) for leaf in leaves]


@pytest.mark.parametrize("ad", GEOOPT, ids=repr)
@CONTRACT
@given(pair=pose_pairs(), v=tangents())
def test_gradients_are_finite_at_identity_antipodes_w0_and_zero_tangents(ad, pair, v):
    x, y = pair
    u = _tangent_at(x, v)
    m = ad.m
    maps: Dict[str, Callable[..., torch.Tensor]] = {
        "expmap": lambda a, b: m.expmap(a, b),
        "retr": lambda a, b: m.retr(a, b),
        "proju": lambda a, b: m.proju(a, b),
        "egrad2rgrad": lambda a, b: m.egrad2rgrad(a, b),
        "norm": lambda a, b: m.norm(a, b),
    }
    for name, fn in maps.items():
        assert _finite(*_grads(fn, x, u, dtype=ad.dtype)), name
    # the squared distance is the loss to use: smooth where x = y, x = -y, and a half turn apart
    assert _finite(*_grads(lambda a, b: m.dist2(a, b), x, y, dtype=ad.dtype)), "dist2"


def test_both_entry_points_export_the_same_names():
    import nrdf_manifolds

    assert nrdf_geoopt.__all__ == nrdf_pymanopt.__all__ == ["RGRAD_VARIANTS", "ProductQuaternion", "ProductQuaternionExact"]
    assert nrdf_geoopt.ProductQuaternion is nrdf_manifolds.ProductQuaternion  # the top-level name is the geoopt one
    assert nrdf_geoopt.ProductQuaternionExact is nrdf_manifolds.ProductQuaternionExact
    assert nrdf_geoopt.RGRAD_VARIANTS == nrdf_pymanopt.RGRAD_VARIANTS == ("prop2", "exact")
    for module in (nrdf_geoopt, nrdf_pymanopt):
        for rgrad in module.RGRAD_VARIANTS:
            assert module.ProductQuaternionExact(K, rgrad=rgrad).rgrad == rgrad
    assert issubclass(nrdf_pymanopt.ProductQuaternionExact, nrdf_pymanopt.ProductQuaternion)
    assert str(nrdf_pymanopt.ProductQuaternionExact(K)) == f"ProductQuaternionExact(K={K}, rgrad='exact')"
