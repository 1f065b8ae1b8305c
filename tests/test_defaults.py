"""Every layer takes its projection settings from one place (``optim.settings``).

The library's defaults are replaced by distinctive settings; each layer called without options
must then run with them. A layer that hard-codes its own step rule, gradient variant, step scale
or stopping rule fails here.
"""

from __future__ import annotations

import json

import geoopt
import pytest
import torch

from nrdf_manifolds import NRDF, PoseSet, ProductQuaternionExact, RDFGrad, generate, project, solve_ik
from nrdf_manifolds.cli import main
from nrdf_manifolds.optim import settings as S
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.tasks.ik import visibility_mask

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CUSTOM = S.ProjectionSettings(step="rdfgrad", rgrad="prop2", lr=0.7, tol=1e-3, stop_on_zero=False, max_steps=7)


@pytest.fixture
def custom(monkeypatch):
    monkeypatch.setitem(S.PRESETS, "default", CUSTOM)
    return CUSTOM


@pytest.fixture(scope="module")
def setup():
    prior = NRDF.from_pretrained("body")
    val = PoseSet.from_asset("body-val")
    noisy = val.to_local(sample(val.quaternions, 4, generator=torch.Generator().manual_seed(0)).poses)
    return prior, val, noisy


def test_rdfgrad(custom):
    x = geoopt.ManifoldParameter(torch.nn.functional.normalize(torch.randn(2, 3, 4), dim=-1), manifold=ProductQuaternionExact(3))
    assert RDFGrad([x]).defaults == dict(lr=custom.lr, step=custom.step, per_joint=custom.per_joint, tol=custom.tol, stop_on_zero=False)


def test_project_and_generate(custom, setup):
    prior, val, noisy = setup
    result = project(prior, noisy)
    assert result.settings == custom and int(result.steps.max()) <= custom.max_steps
    out = generate(prior, 3, generator=torch.Generator().manual_seed(1), data=val.local_quaternions())
    assert out.settings == custom


def test_solve_ik(custom, setup):
    prior, val, _ = setup
    positions = val.positions([0])[0].numpy()
    result = solve_ik(positions, visibility_mask(prior.skeleton, "end-effectors"), prior, hypotheses=2, max_iters=2)
    assert result.settings == custom


def test_the_commands(custom, setup, tmp_path, capsys):
    prior, val, noisy = setup
    poses = tmp_path / "poses.npz"
    val.subset(list(range(3))).save(poses)
    assert main(["denoise", str(poses), "--out", str(tmp_path / "d.npz"), "--quiet"]) == 0
    assert "step rdfgrad, rgrad prop2, lr 0.7, tol 0.001, max 7 steps" in capsys.readouterr().out
    assert main(["generate", "--n", "2", "--out", str(tmp_path / "s.npz"), "--quiet"]) == 0
    assert PoseSet.load(tmp_path / "s.npz").provenance["generated"]["settings"] == custom.to_dict()
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["denoise", "--help"])
    assert "(default: rdfgrad)" in " ".join(capsys.readouterr().out.split())  # the help shows the shared default


@pytest.mark.slow  # the whole demo (projection, generation, IK and its figures): seconds
def test_the_demo(custom, tmp_path):
    demo = tmp_path / "demo"
    assert main(["demo", "--out", str(demo), "--poses", "3", "--generate", "2", "--hypotheses", "2", "--quiet"]) == 0
    assert json.loads((demo / "results.json").read_text())["projection_settings"] == custom.to_dict()
