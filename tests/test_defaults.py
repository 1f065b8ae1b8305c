"""Every layer takes its projection settings from one place (``optim.settings``).

The library's defaults are replaced by distinctive settings; each layer called without options
must then run with them. A layer that hard-codes its own step rule, gradient variant, step scale,
stopping rule or ``keep_best`` fails here, and so does an entry point that grows a projection
keyword with a default of its own instead of forwarding ``settings`` and ``**overrides``.
"""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import geoopt
import pytest
import torch

from nrdf_manifolds import NRDF, PoseSet, ProductQuaternionExact, RDFGrad, denoise, generate, project, solve_ik
from nrdf_manifolds.cli import main
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.optim import settings as S
from nrdf_manifolds.optim.projection import projection_settings
from nrdf_manifolds.tasks.ik import visibility_mask

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CUSTOM = S.ProjectionSettings(
    step_rule="rdfgrad", rgrad="prop2", lr=0.7, tol=1e-3, stop_on_zero=False, zero_tol=2e-3, max_steps=7, momentum=0.3, keep_best=True
)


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
    assert RDFGrad([x]).defaults == dict(
        lr=custom.lr, step_rule=custom.step_rule, per_joint=custom.per_joint, tol=custom.tol, stop_on_zero=False, zero_tol=custom.zero_tol
    )


def test_project_denoise_and_generate(custom, setup):
    prior, val, noisy = setup
    result = project(prior, noisy)
    assert result.settings == custom and int(result.steps.max()) <= custom.max_steps
    best = project(prior, noisy, keep_best=False)  # keep_best is the custom default: the lowest iterate
    assert bool((result.distances <= best.distances + 1e-6).all())
    out = generate(prior, 3, generator=torch.Generator().manual_seed(1), data=val.local_quaternions())
    assert out.settings == custom
    done = denoise(noisy, prior)
    assert done.settings == custom and done.max_steps == custom.max_steps
    # a baseline solver: its own step scale, every other setting the library's
    rsgd = project(prior, noisy, method="rsgd")
    assert rsgd.settings == custom.replace(lr=S.BASELINE_LR["rsgd"]) and rsgd.settings.momentum == custom.momentum


ENTRY_POINTS = {"project": project, "projection_settings": projection_settings, "denoise": denoise, "generate": generate}


@pytest.mark.parametrize("name", sorted(ENTRY_POINTS))
def test_entry_points_have_no_projection_default_of_their_own(name):
    """Every projection setting reaches project() through ``settings`` and ``**overrides``: none
    is a keyword of its own (with a default that could drift from optim.settings)."""
    params = inspect.signature(ENTRY_POINTS[name]).parameters
    assert set(params) & set(S.SETTING_NAMES) == set()
    assert params["settings"].default is None
    assert [p.name for p in params.values() if p.kind is p.VAR_KEYWORD] == ["overrides"]


def test_rdfgrad_and_the_cli_take_their_defaults_from_the_settings():
    params = inspect.signature(RDFGrad.__init__).parameters
    assert {n: params[n].default for n in params if n in S.SETTING_NAMES} == dict.fromkeys(
        ("lr", "step_rule", "per_joint", "tol", "stop_on_zero", "zero_tol")
    )
    import argparse

    from nrdf_manifolds.cli import _projection

    parser = argparse.ArgumentParser()
    _projection.add_projection_arguments(parser, methods=S.METHODS)
    given = vars(parser.parse_args([]))
    assert {k: given[k] for k in ("step_rule", "lr", "rgrad", "tol", "zero_tol", "max_steps", "preset")} == dict.fromkeys(
        ("step_rule", "lr", "rgrad", "tol", "zero_tol", "max_steps", "preset")
    )
    assert _projection.projection_options(parser.parse_args([])) == {"settings": None}


def test_solve_ik(custom, setup):
    prior, val, _ = setup
    positions = val.positions([0])[0].numpy()
    result = solve_ik(positions, visibility_mask(prior.skeleton, "end-effectors"), prior, hypotheses=2, max_steps=2)
    assert result.settings == custom


def test_the_commands(custom, setup, tmp_path, capsys):
    prior, val, noisy = setup
    poses = tmp_path / "poses.npz"
    val.subset(list(range(3))).save(poses)
    assert main(["denoise", str(poses), "--out", str(tmp_path / "d.npz"), "--quiet"]) == 0
    assert "step rdfgrad, rgrad prop2, lr 0.7, tol 0.001, zero below 0.002 rad, max 7 steps" in capsys.readouterr().out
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


# ---------------------------------------------------------------- the training recipe
# ``nrdf make-training-set POSES --samples N --out TRAIN`` and ``nrdf train TRAIN --out DIR`` with
# no other options must train the shipped priors' recipes: the settings and the training sets
# their checkpoints record. A default that drifts from them fails here.
from dataclasses import asdict  # noqa: E402

from nrdf_manifolds.labels.companions import companion_paths, finetune_samples, val_samples  # noqa: E402
from nrdf_manifolds.labels.training_set import BuildSettings  # noqa: E402
from nrdf_manifolds.model import training as T  # noqa: E402
from nrdf_manifolds.model.checkpoint import pretrained_folder, read_config  # noqa: E402
from nrdf_manifolds.model.recipes import choose_recipe  # noqa: E402
from tools import build_priors  # noqa: E402


def _recorded(name):
    return read_config(pretrained_folder(name))["provenance"]["training"]


@pytest.mark.parametrize("name", ["body", "hand"])
def test_train_defaults_are_the_shipped_recipe(name, tmp_path, monkeypatch, capsys):
    """``nrdf train TRAIN --out DIR`` (no options) on a set of the shipped prior's poses trains
    with the settings its checkpoint records, the second stage included."""
    recipe = build_priors.RECIPES[name]
    facts = _recorded(name)
    train_set = tmp_path / "train.npz"
    assert main(["make-training-set", str(recipe["train"]), "--samples", "40", "--samples-only", "--out", str(train_set), "--quiet"]) == 0
    for path in companion_paths(train_set).values():  # what make-training-set writes beside it (train is not run here)
        path.write_bytes(b"")
    seen = {}

    def fake_train(train_set, out, settings, **kw):
        seen.update(settings=settings, **kw)
        return None  # as on a torchrun rank other than 0

    monkeypatch.setattr(T, "train", fake_train)
    assert main(["train", str(train_set), "--out", str(tmp_path / "m"), "--quiet"]) == 0
    chosen = json.loads(json.dumps(asdict(seen["settings"])))
    recorded = json.loads(json.dumps(asdict(T.TrainSettings.from_dict(facts["settings"]))))  # old key names read too
    assert recorded == chosen
    assert chosen["feature_stats"] == "clean"  # added after the shipped priors: its default is what they used
    assert seen["finetune_set"] == companion_paths(train_set)["finetune"] and seen["val_set"] == companion_paths(train_set)["val"]
    poses = PoseSet.from_asset(str(recipe["train"]))
    chosen = choose_recipe(len(poses), poses.num_joints, poses.skeleton.kind, int(recipe["samples"]))
    # the recipe nrdf train takes for the shipped set at its sample count, the main stage's epochs included
    assert chosen.name == recipe["recipe"] and chosen.overrides.get("epochs", recorded["epochs"]) == recorded["epochs"]


@pytest.mark.parametrize("name", ["body", "hand"])
def test_training_set_defaults_are_the_shipped_ones(name):
    """make-training-set's defaults build the training, second-stage and validation sets the shipped
    checkpoint records, and build_priors passes only paths and sizes."""
    recipe, facts = build_priors.RECIPES[name], _recorded(name)
    built = asdict(BuildSettings(samples=int(recipe["samples"])))
    assert asdict(BuildSettings.from_dict(facts["train_set"]["build"])) == built  # old key names read too
    assert facts["train_set"]["samples"] == recipe["samples"] and facts["val_set"]["samples"] == recipe["val_samples"]
    assert finetune_samples(int(recipe["samples"])) == recipe["finetune_samples"] == 100_000
    assert facts["finetune_set"].endswith("-gauss.npz") and facts["val_set"]["labels_split"] == "train+val"
    make, train = build_priors.commands(name, Path("/w"))[:2]
    assert train == ["train", "/w/" + f"{name}-train.npz", "--out", f"/w/{name}-model"]
    options = [a for a in make if a.startswith("--")]
    assert set(options) <= {"--out", "--samples", "--val-poses", "--val-samples", "--quiet", "--overwrite"}
    assert ("--val-samples" in options) == (val_samples(int(recipe["samples"])) != recipe["val_samples"])
    # the benchmarks' spelled-out copy of the recipe is the defaults, not a second definition
    assert recipe["train_args"] == build_priors.spelled_out(str(recipe["recipe"]))
    gw = float(recipe["train_args"][recipe["train_args"].index("--gradient-weight") + 1])
    assert gw == facts["settings"]["gradient_weight"]
