"""The public API's shape: explicit keyword arguments everywhere, one name per concept."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil

import pytest
import torch

import nrdf_manifolds

#: Catch-all keywords kept on purpose: torch's ``Module.to`` signature, ``dataclasses.replace``
#: style updates that refuse unknown names themselves, and the projection's entry points, whose
#: ``**overrides`` are ProjectionSettings fields forwarded to ``resolve_settings`` (one list of
#: options with one default each, not a copy per entry point; unknown names are refused:
#: ``test_unknown_keywords_are_refused_by_the_entry_points``).
ALLOWED_VAR_KEYWORD = {"NRDF.to", "ProjectionSettings.replace", "resolve_settings", "project", "projection_settings", "denoise", "generate"}


def _modules():
    for info in pkgutil.walk_packages(nrdf_manifolds.__path__, "nrdf_manifolds."):
        if not info.name.endswith("__main__"):  # importing it runs the command
            yield importlib.import_module(info.name)


def test_every_exported_name_exists():
    missing = [f"{m.__name__}.{n}" for m in _modules() for n in getattr(m, "__all__", ()) if not hasattr(m, n)]
    assert missing == []


def _public_callables():
    seen = set()
    for module in _modules():
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name, None)
            if getattr(obj, "__module__", "").startswith("nrdf_manifolds") and id(obj) not in seen:
                seen.add(id(obj))
                if inspect.isclass(obj):
                    yield name, obj
                    for attr, member in vars(obj).items():
                        if not attr.startswith("_") and callable(member):
                            yield f"{name}.{attr}", member
                elif callable(obj):
                    yield name, obj


def _signatures():
    """``(name, signature)`` of every public function, method and constructor written here
    (constructors inherited from torch or Exception are theirs, not ours)."""
    for name, obj in _public_callables():
        target = obj.__init__ if inspect.isclass(obj) else getattr(obj, "__func__", obj)
        if not getattr(target, "__module__", "").startswith("nrdf_manifolds"):
            continue
        yield name, inspect.signature(target)


SIGNATURES = sorted(_signatures(), key=lambda t: t[0])


def test_the_api_has_signatures_to_check():
    names = {n for n, _ in SIGNATURES}
    assert {"project", "denoise", "generate", "solve_ik", "sample", "load_prior", "RDFGrad", "ProductQuaternion"} <= names


@pytest.mark.parametrize("name,signature", SIGNATURES, ids=[n for n, _ in SIGNATURES])
def test_no_catch_all_keywords(name, signature):
    var = [p.name for p in signature.parameters.values() if p.kind is p.VAR_KEYWORD]
    assert not var or name in ALLOWED_VAR_KEYWORD, f"{name}(**{var[0]}) hides its options from help() and swallows typos"


def test_unknown_keywords_are_refused_by_the_entry_points():
    prior = nrdf_manifolds.load_prior("hand")
    poses = prior.uncenter(torch.zeros(2, 16, 4).index_fill_(-1, torch.tensor([0]), 1.0))
    for call in (
        lambda: nrdf_manifolds.project(prior, poses, alhpa=5.0),
        lambda: nrdf_manifolds.denoise(poses, prior, alhpa=5.0),
        lambda: nrdf_manifolds.generate(prior, 2, alhpa=5.0),
        lambda: nrdf_manifolds.optim.projection_settings("rdfgrad", alhpa=5.0),
        lambda: nrdf_manifolds.RDFGrad([torch.nn.Parameter(poses.clone())], alhpa=5.0),
    ):
        with pytest.raises(TypeError, match="alhpa"):
            call()


def test_results_name_steps_and_distances_alike():
    from nrdf_manifolds.optim import Projection
    from nrdf_manifolds.tasks import Denoised, Generated, IKResult

    for cls in (Projection, Denoised, Generated):
        names = {f.name for f in dataclasses.fields(cls)}
        assert {"poses", "steps", "distances"} <= names, cls
    ik = {f.name for f in dataclasses.fields(IKResult)}
    assert "steps" in ik and "iterations" not in ik
