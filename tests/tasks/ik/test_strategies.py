"""The IK prior strategies one hook at a time, on a tiny real case (2 hypotheses of a held-out body
pose, the shipped body prior): what each kind puts in stage 1, the loss and the after-step."""

from __future__ import annotations

import geoopt
import numpy as np
import pytest
import torch

from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.errors import PoseError
from nrdf_manifolds.math.quaternion import canonicalize, qmul, qnormalize
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.tasks.ik import (
    CostPrior,
    LatentPrior,
    NoPrior,
    RDFGradPrior,
    visibility_mask,
)
from nrdf_manifolds.tasks.ik.problem import IKProblem, joint_index, skeleton_scale
from nrdf_manifolds.tasks.ik.state import IKState
from nrdf_manifolds.tasks.ik.strategies import PriorStrategy, resolve_prior

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def body():
    return NRDF.from_pretrained("body")


@pytest.fixture(scope="module")
def poses(body):
    """Two held-out real body-val poses ``(2, K, 4)``."""
    return body.select(PoseSet.from_asset("body-val").subset([42, 1000]))


def _problem(body, seed: int = 0, stage1_steps: int = 5) -> IKProblem:
    sk = body.skeleton
    observed = PoseSet.from_asset("body-val").positions(42)
    visible = torch.from_numpy(visibility_mask(sk, "occluded-arm"))
    return IKProblem(
        model=body,
        skeleton=sk,
        index=joint_index(sk, body.joint_names),
        visible=visible,
        target=observed.repeat_interleave(2, dim=0)[:, visible],
        hypotheses=2,
        max_steps=5,
        stop=3.0,
        lr=0.02,
        stage1_steps=stage1_steps,
        generator=torch.Generator().manual_seed(seed),
        scale=skeleton_scale(sk),
    )


def _state(problem: IKProblem, strategy: PriorStrategy, variable: torch.Tensor) -> IKState:
    R0, t0 = torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(2, 1), torch.zeros(2, 3)
    return IKState.begin(problem, variable, strategy.variable_lr(problem), R0, t0, strategy.prior_optimiser(variable))


class _ToyVAE:
    """decode(z) turns the reference pose by small rotations linear in z."""

    def __init__(self, reference: torch.Tensor, latent_dim: int = 6):
        self.reference, self.latent_dim = reference, latent_dim
        self.mix = torch.randn(latent_dim, reference.shape[0] * 3, generator=torch.Generator().manual_seed(0)) * 0.1

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        v = (z @ self.mix).reshape(*z.shape[:-1], -1, 3)
        return qmul(self.reference, qnormalize(torch.cat((torch.ones_like(v[..., :1]), v), -1)))


def test_no_prior_starts_unprojected_and_adds_nothing(body, poses):
    problem, strategy = _problem(body), NoPrior()
    start, variable = strategy.initial_poses(problem)
    expected = canonicalize(qnormalize(_problem(body).starting_poses()))  # the same seed: stage 1 moves nothing
    torch.testing.assert_close(start, expected, atol=0, rtol=0)
    assert isinstance(variable, geoopt.ManifoldParameter) and variable is not start
    state = _state(problem, strategy, variable)
    assert strategy.prior_term(state, poses) is None and strategy.final_values(state, poses) is None
    assert strategy.prior_optimiser(variable) is None and strategy.value_at_stop(state) is None
    before = variable.detach().clone()
    strategy.after_step(state)
    torch.testing.assert_close(variable.detach(), before, atol=0, rtol=0)
    assert isinstance(strategy.with_weight(2.0), NoPrior) and strategy.projection_settings() is None


def test_rdfgrad_prior_projects_the_starts_and_steps_alpha_of_the_distance(body, poses):
    problem = _problem(body)
    raw = problem.starting_poses()
    strategy = RDFGradPrior(body, weight=0.5, step_rule="rdfgrad")
    start, variable = strategy.initial_poses(_problem(body))
    with torch.no_grad():
        assert float(body(start).max()) < 0.5 * float(body(raw).min())  # stage 1: towards the zero set
    # Stage 2's after-step: one RDFGrad step (Eq. 8) of the pose alone, along the field's
    # gradient by the geodesic length alpha * f (on the product of unit spheres), which lowers f;
    # from the unprojected starts, far from the zero set (the data poses lie on it, f ~ 0).
    state = _state(problem, strategy, geoopt.ManifoldParameter(raw.clone(), manifold=variable.manifold))
    with torch.no_grad():
        f0 = body(raw)
    strategy.after_step(state)
    with torch.no_grad():
        f1 = body(state.variable)
    cos = (raw.double() * state.variable.detach().double()).sum(-1).clamp(-1, 1)
    torch.testing.assert_close(torch.acos(cos).pow(2).sum(-1).sqrt(), 0.5 * f0.double(), atol=0, rtol=1e-4)
    assert bool((f1 < 0.75 * f0).all())
    torch.testing.assert_close(torch.linalg.vector_norm(state.variable.detach(), dim=-1), torch.ones(2, body.num_joints))
    assert strategy.prior_term(state, raw) is None  # the field is not in the loss
    torch.testing.assert_close(strategy.final_values(state, poses), body(poses).detach())
    assert strategy.projection_settings().step_rule == "rdfgrad"
    # At weight 0 there is no RDFGrad step at all.
    none = RDFGradPrior(body, weight=0.0)
    assert none.prior_optimiser(variable) is None


def test_rdfgrad_prior_stage_2_takes_polyak_steps_under_the_secant_default(body):
    """The secant gain reads the field's shape off a path of field steps alone: stage 1 (project) uses
    the default rule, stage 2's after-steps between data steps the plain Polyak one."""
    from nrdf_manifolds.optim.settings import default_settings

    strategy = RDFGradPrior(body)
    assert strategy.projection_settings().step_rule == default_settings().step_rule == "polyak-secant"
    variable = geoopt.ManifoldParameter(torch.zeros(1, body.num_joints, 4) + torch.tensor([1.0, 0, 0, 0]), manifold=geoopt.Sphere())
    assert strategy.prior_optimiser(variable).param_groups[0]["step_rule"] == "polyak"
    assert RDFGradPrior(body, step_rule="rdfgrad").prior_optimiser(variable).param_groups[0]["step_rule"] == "rdfgrad"


def test_cost_prior_adds_its_cost_and_renormalises_euclidean_steps(body, poses):
    problem = _problem(body)
    toy = CostPrior(lambda x: (x[..., 0] - 1).pow(2).sum(-1), weight=0.1)
    state = _state(problem, toy, toy.pose_variable(poses, problem))
    torch.testing.assert_close(toy.prior_term(state, poses), (poses[..., 0] - 1).pow(2).sum(-1))
    torch.testing.assert_close(toy.final_values(state, poses), toy.value(poses))
    # Stage 1 without a method: RiemannianAdam steps on the cost alone lower it.
    starts = problem.starting_poses()
    moved = toy.stage1(problem, starts)
    assert float(toy.value(moved).sum()) < float(toy.value(starts).sum())
    # Euclidean: a plain tensor, put back on unit quaternions after every step.
    euclid = CostPrior(body, weight=0.1, euclidean=True)
    variable = euclid.pose_variable(poses, problem)
    assert not isinstance(variable, geoopt.ManifoldParameter) and variable.requires_grad
    state = _state(problem, euclid, variable)
    with torch.no_grad():
        variable.mul_(3.0)
    euclid.after_step(state)
    torch.testing.assert_close(variable.detach(), poses)

    # An object's cost() method wins over calling it.
    class WithCost:
        def cost(self, x):
            return x[..., 1].sum(-1)

        def __call__(self, x):
            raise AssertionError("called instead of cost()")

    torch.testing.assert_close(CostPrior(WithCost()).value(poses), poses[..., 1].sum(-1))


def test_latent_prior_optimises_the_code(body, poses):
    problem = _problem(body, seed=3)
    vae = _ToyVAE(body.reference)
    strategy = LatentPrior(vae, weight=0.01, lr=0.03, init_scale=0.5)
    start, z = strategy.initial_poses(problem)
    expected_z = torch.randn(2, 6, generator=torch.Generator().manual_seed(3)) * 0.5
    torch.testing.assert_close(z.detach(), expected_z, atol=0, rtol=0)
    torch.testing.assert_close(start, vae.decode(expected_z))
    assert strategy.variable_lr(problem) == 0.03
    state = _state(problem, strategy, z)
    torch.testing.assert_close(strategy.poses(problem, state), start)
    torch.testing.assert_close(strategy.prior_term(state, start), (expected_z**2).sum(-1))
    torch.testing.assert_close(strategy.value_at_stop(state), (expected_z**2).sum(-1))
    state.poses, state.errors = start, torch.tensor([1.0, 5.0])
    state.mark_stops(3.0, 4, strategy.value_at_stop)  # the first hypothesis stops: its |z|^2 is kept
    assert float(strategy.final_values(state, start)[0]) == pytest.approx(float((expected_z[0] ** 2).sum()))


def test_resolve_prior_maps_each_spec_to_its_strategy(body):
    assert isinstance(resolve_prior(None, body, None), RDFGradPrior)
    assert resolve_prior("nrdf", body, 0.5).weight == 0.5
    assert isinstance(resolve_prior("none", body, 0.3), NoPrior)
    vae = resolve_prior(_ToyVAE(body.reference), body, None)
    assert isinstance(vae, LatentPrior) and vae.name == "_toyvae"

    class GMM:
        def cost(self, x):
            return x.sum((-1, -2))

    assert isinstance(resolve_prior(GMM(), body, None), CostPrior)
    spec = CostPrior(body, weight=0.1)
    assert resolve_prior(spec, body, None) is spec and resolve_prior(spec, body, 0.2).weight == 0.2
    assert spec.weight == 0.1  # the weight override is a copy
    with pytest.raises(ValueError, match="unknown prior"):
        resolve_prior("vposer", body, None)
    with pytest.raises(TypeError, match="prior should be"):
        resolve_prior(np.zeros(3), body, None)
    from nrdf_manifolds.baselines import FlowMatchingPrior, GradientPredictionPrior, ScorePrior

    for kind in (GradientPredictionPrior, FlowMatchingPrior, ScorePrior):  # no cost: refused, not minimised
        with pytest.raises(TypeError, match="cannot be an IK prior"):
            resolve_prior(kind(body.joint_names), body, None)

    class Other(GMM):
        joint_names = ("Spine",)

    with pytest.raises(PoseError, match="must be the same, in order"):
        resolve_prior(Other(), body, None)


def test_priors_dispatch_on_the_protocol(body, poses):
    """A prior's role (``OPTIMISED_AS``) picks its strategy: the library's distance fields take part in
    the baselines' protocol (a cost, no denoising of their own, projected by RDFGrad)."""
    from nrdf_manifolds.baselines import FlowMatchingPrior, GANPrior, GMMPrior, GradientPredictionPrior, ScorePrior, VAEPrior
    from nrdf_manifolds.model import OfficialNRDF
    from nrdf_manifolds.tasks.ik.strategies import prior_role

    assert (body.HAS_COST, body.DENOISES, prior_role(body)) == (True, False, "field")
    assert torch.equal(body.cost(poses), body(poses)) and OfficialNRDF.OPTIMISED_AS == "field"
    roles = {
        GMMPrior: "cost",
        VAEPrior: "latent",
        GANPrior: "latent",
        ScorePrior: None,
        GradientPredictionPrior: None,
        FlowMatchingPrior: None,
    }
    assert {kind: kind.OPTIMISED_AS for kind in roles} == roles
    field = resolve_prior(body, body, None)
    assert isinstance(field, RDFGradPrior) and field.field is body
    # fitting given poses: the field's value as a penalty in that scheme, its projection otherwise
    assert isinstance(field.for_refinement("penalty"), CostPrior) and field.for_refinement("hybrid") is field
