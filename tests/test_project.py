"""project(): every method through its standard solver on the shipped body prior."""

from __future__ import annotations

import pytest
import torch

from nrdf_manifolds import PoseSet, ProductQuaternion
from nrdf_manifolds.errors import PoseError
from nrdf_manifolds.math import qmul
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.project import METHODS, project
from nrdf_manifolds.sampling import sample

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # small tensors; see conftest


@pytest.fixture(scope="module")
def setup():
    prior = NRDF.from_pretrained("body")
    val = PoseSet.from_asset("body-val")
    s = sample(val.quaternions, 12, generator=torch.Generator().manual_seed(3))
    return prior, qmul(val.reference, s.poses)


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


def test_polyak_rdfgrad_converges_in_few_steps(setup):
    prior, noisy = setup
    result = project(prior, noisy, method="rdfgrad", step="polyak", max_steps=60)
    assert float(result.distances.max()) < 0.01
    assert float(result.steps.float().mean()) < 15


def test_bad_input(setup):
    prior, noisy = setup
    with pytest.raises(ValueError, match="unknown projection method"):
        project(prior, noisy, method="newton")
    with pytest.raises(PoseError, match=r"K=20"):
        project(prior, noisy[:, :16])
