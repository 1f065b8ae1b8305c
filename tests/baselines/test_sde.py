"""The sub-VP SDE's closed forms: its perturbation kernel is the integral of beta, its moments
evolve as the SDE says, and the denoising score matching target is the kernel's exact score."""

from __future__ import annotations

import torch

from nrdf_manifolds.baselines.sde import perturb, subvp_marginal, subvp_sde


def test_subvp_marginal_matches_the_integral_of_beta():
    t = torch.linspace(0, 1, 2001, dtype=torch.float64)
    beta = 0.1 + t * (20.0 - 0.1)
    integral = torch.cat([torch.zeros(1, dtype=torch.float64), torch.cumulative_trapezoid(beta, t)])
    m, s = subvp_marginal(t)
    torch.testing.assert_close(m, torch.exp(-0.5 * integral), atol=1e-9, rtol=0)
    torch.testing.assert_close(s, 1 - torch.exp(-integral), atol=1e-9, rtol=0)
    # The SDE's moments evolve as the kernel says: dm/dt = -beta m / 2 and
    # d(sigma^2)/dt = -beta sigma^2 + g^2 (drift linear in x, diffusion g).
    one = torch.ones(len(t), 1, dtype=torch.float64)
    drift, g = subvp_sde(one, t)
    dm = torch.gradient(m, spacing=(t,))[0]
    dvar = torch.gradient(s * s, spacing=(t,))[0]
    inner = slice(1, -1)
    torch.testing.assert_close(dm[inner], (drift[:, 0] * m)[inner], atol=1e-5, rtol=0)
    torch.testing.assert_close(dvar[inner], (-beta * s * s + g * g)[inner], atol=1e-4, rtol=0)
    # At t = 1 the kernel is N(0, I) to within e^-5.
    m1, s1 = subvp_marginal(torch.tensor(1.0, dtype=torch.float64))
    assert float(m1) < 7e-3 and abs(float(s1) - 1) < 5e-5


def test_the_dsm_target_of_one_data_point_is_its_exact_score(gen):
    x0 = torch.randn(1, 6, generator=gen, dtype=torch.float64).expand(5, 6)
    t = torch.tensor([1e-3, 0.05, 0.2, 0.6, 1.0], dtype=torch.float64)
    z = torch.randn(5, 6, generator=gen, dtype=torch.float64)
    xt, target = perturb(x0, t, z)
    m, s = subvp_marginal(t)
    xt = xt.clone().requires_grad_(True)
    log_p = torch.distributions.Normal(m[:, None] * x0, s[:, None]).log_prob(xt).sum()
    (score,) = torch.autograd.grad(log_p, xt)
    torch.testing.assert_close(target, score)
    torch.testing.assert_close(target, -(xt.detach() - m[:, None] * x0) / s[:, None] ** 2)
