"""Pose generation with the shipped priors (paper Sec. 4.2): valid, on the zero set, reproducible."""

from __future__ import annotations

import pytest
import torch

from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.errors import PoseError
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.tasks import INITS, Generated, generate

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def body():
    model = NRDF.from_pretrained("body")
    return model, model.select(PoseSet.from_asset("body-train").subset(slice(0, 24128, 20)))


def _unit(poses: torch.Tensor) -> None:
    assert torch.isfinite(poses).all()
    torch.testing.assert_close(poses.norm(dim=-1), torch.ones(poses.shape[:-1]), atol=1e-5, rtol=0)
    assert bool((poses[..., 0] >= 0).all())


def test_generated_poses_lie_on_the_zero_set_of_the_shipped_prior(body):
    model, data = body
    out = generate(model, 24, generator=torch.Generator().manual_seed(0), data=data, batch_size=10)
    assert isinstance(out, Generated) and len(out) == 24
    assert out.poses.shape == out.initial.shape == (24, 20, 4) and out.distances.shape == out.steps.shape == (24,)
    _unit(out.poses)
    with torch.no_grad():
        before, after = model(out.initial), model(out.poses)
    torch.testing.assert_close(after, out.distances, atol=1e-5, rtol=0)
    assert float(after.median()) < 0.01 and float(after.max()) < 0.05
    assert float(before.median()) > 10 * float(after.median()) + 0.05  # the starts were away from it
    assert bool((out.steps > 0).any())


def test_same_seed_same_poses_other_seed_other_poses(body):
    model, data = body
    a = generate(model, 8, generator=torch.Generator().manual_seed(5), data=data, max_steps=30)
    b = generate(model, 8, generator=torch.Generator().manual_seed(5), data=data, max_steps=30)
    c = generate(model, 8, generator=torch.Generator().manual_seed(6), data=data, max_steps=30)
    torch.testing.assert_close(a.poses, b.poses, atol=0, rtol=0)
    assert not torch.allclose(a.poses, c.poses, atol=1e-2)


@pytest.mark.parametrize("init", [i for i in INITS if i != "data"])
def test_data_free_inits_and_other_projections(init):
    model = NRDF.from_pretrained("hand")
    out = generate(model, 6, generator=torch.Generator().manual_seed(1), init=init, max_steps=40)
    _unit(out.poses)
    with torch.no_grad():
        assert float(model(out.poses).mean()) < float(model(out.initial).mean())
    sgd = generate(model, 6, generator=torch.Generator().manual_seed(1), init=init, method="sgd-renorm", max_steps=20)
    _unit(sgd.poses)


def test_bad_arguments_are_rejected(body):
    model, data = body
    with pytest.raises(ValueError, match="pass data"):
        generate(model, 4)
    with pytest.raises(ValueError, match="unknown init"):
        generate(model, 4, init="gauss")
    with pytest.raises(ValueError, match="positive int"):
        generate(model, 0, data=data)
    with pytest.raises(ValueError, match="takes no sigma"):
        generate(model, 4, init="uniform", sigma=1.0)
    with pytest.raises(ValueError, match="takes no data"):
        generate(model, 4, init="reference", data=data)
    with pytest.raises(PoseError, match="20"):
        generate(model, 4, data=data[:, :10])
    with pytest.raises(ValueError, match="unknown projection method"):
        generate(model, 4, data=data, method="newton")
