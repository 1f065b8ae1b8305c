"""Projection settings: one definition of the defaults, the paper's presets, checked values."""

from __future__ import annotations

import math

import pytest

from nrdf_manifolds.manifolds import ProductQuaternion
from nrdf_manifolds.optim.settings import PRESETS, ProjectionSettings, default_settings, resolve_settings


def test_the_default_is_the_measured_best_and_the_manifolds_default_gradient():
    d = default_settings()
    assert (d.step_rule, d.rgrad, d.lr, d.tol, d.max_steps, d.per_joint, d.stop_on_zero) == (
        "polyak-secant",
        "exact",
        1.0,
        1e-5,
        100,
        False,
        True,
    )
    assert d.rgrad == ProductQuaternion(3).rgrad  # one default gradient variant for manifold and optimiser


def test_the_papers_settings_stay_available_by_name():
    assert PRESETS["polyak"] == default_settings().replace(step_rule="polyak")  # the default before the secant gain
    assert PRESETS["paper"] == ProjectionSettings(step_rule="rdfgrad", rgrad="prop2", lr=1.0, tol=1e-5, stop_on_zero=False)
    assert PRESETS["paper-generation"].lr == 0.01 and PRESETS["paper-generation"].step_rule == "rdfgrad"
    official = PRESETS["official-code"]
    assert official.per_joint and official.tol == 0 and official.max_steps == 200
    assert resolve_settings("paper") == PRESETS["paper"]


def test_overrides_apply_and_none_keeps_the_setting():
    s = resolve_settings(None, lr=0.5, step_rule=None, tol=1e-3)
    assert (s.lr, s.step_rule, s.tol) == (0.5, default_settings().step_rule, 1e-3)
    assert resolve_settings("paper", rgrad="exact").rgrad == "exact"


@pytest.mark.parametrize(
    "changes,match",
    [
        (dict(lr=math.nan), r"lr \(the step scale alpha\)"),
        (dict(lr=math.inf), r"lr \(the step scale alpha\)"),
        (dict(lr=0.0), r"lr \(the step scale alpha\)"),
        (dict(lr=-1.0), r"lr \(the step scale alpha\)"),
        (dict(tol=math.nan), "tol must be a finite number"),
        (dict(tol=-1.0), "tol must be a finite number"),
        (dict(zero_tol=-1e-3), "zero_tol must be a finite number"),
        (dict(zero_tol=math.inf), "zero_tol must be a finite number"),
        (dict(max_steps=-1), "max_steps must be an integer"),
        (dict(max_steps=2.5), "max_steps must be an integer"),
        (dict(max_steps=True), "max_steps must be an integer"),
        (dict(step_rule="newton"), "step_rule must be one of"),
        (dict(rgrad="prop3"), "rgrad must be one of"),
        (dict(step_rule="polyak", per_joint=True), "per_joint normalisation"),
    ],
)
def test_bad_values_are_refused_with_their_name(changes, match):
    with pytest.raises(ValueError, match=match):
        resolve_settings(None, **changes)


def test_unknown_names_and_presets_are_refused():
    with pytest.raises(TypeError):
        default_settings().replace(alhpa=5.0)
    with pytest.raises(ValueError, match="unknown projection preset"):
        resolve_settings("fast")
    with pytest.raises(TypeError, match="settings must be"):
        resolve_settings(3)
