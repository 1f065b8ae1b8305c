r"""How RDFGrad projects, defined once: the library's defaults and the paper's settings by name.

Every layer that projects onto a field's zero set (:class:`~nrdf_manifolds.optim.RDFGrad`,
:func:`~nrdf_manifolds.optim.project`, :func:`~nrdf_manifolds.tasks.generate`,
:func:`~nrdf_manifolds.tasks.denoise`, :func:`~nrdf_manifolds.tasks.solve_ik`, the
``nrdf denoise / generate / ik / demo`` commands) takes every setting it is not given (step rule,
gradient variant, step scale, stopping rule, ``keep_best``) from :func:`default_settings` at call
time, through one :func:`resolve_settings` call, so a user who passes no options gets the configuration the
denoising benchmark (``benchmarks/denoise.py``) measures best (the step rule: ``benchmarks/step_rules.py``),
and changing it here changes it everywhere.

Presets (:data:`PRESETS`, ``ProjectionSettings.preset(name)``):

* ``"default"``: the Polyak step :math:`\operatorname{Exp}_\theta(-\mathrm{lr}\,\lambda_k f\, g /
  \lVert g\rVert^2)` along the exact Riemannian gradient, with the per-pose secant gain
  :math:`\lambda_k` (``step_rule="polyak-secant"``, optim/rdfgrad.py), ``lr = 1``, stop at
  :math:`|f_k - f_{k-1}| < 10^{-5}` or :math:`f_k < 10^{-2}` rad (:data:`ZERO_TOL`), at most 100 steps;
* ``"polyak"``: the same with :math:`\lambda_k = 1`, the default before the secant gain;
* ``"paper"``: the paper's Table 1 (Eq. 8, :math:`\alpha = 1`, Prop. 2 directions, stop at
  :math:`|f_k - f_{k-1}| < 10^{-5}` alone);
* ``"paper-generation"``: its Table 2 (Eq. 8, :math:`\alpha = 0.01`, Prop. 2);
* ``"official-code"``: the official implementation (github.com/hynann/NRDF at commit e7dadbc; docs/design.md, "The paper's official code"): Eq. 8 with each
  joint's gradient normalised on its own, :math:`\alpha = 0.01`, Prop. 2, 200 iterations and no
  stopping rule.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Dict, Mapping, Optional, Tuple

from ..checks import check_finite
from ..errors import InputError, InputTypeError
from ..manifolds._common import DEFAULT_RGRAD, RGRAD_VARIANTS

__all__ = ["METHODS", "STEP_RULES", "SETTING_NAMES", "ProjectionSettings", "PRESETS", "BASELINE_LR", "default_settings", "resolve_settings"]

#: The solvers of :func:`~nrdf_manifolds.optim.project` (its module docstring); here, without
#: torch, so that the commands' ``--help`` lists them without importing the numerical stack.
METHODS: Tuple[str, ...] = ("rdfgrad", "sgd-renorm", "rsgd", "radam", "pymanopt-sd", "pymanopt-cg")
#: RDFGrad's step rules: ``"rdfgrad"`` (Eq. 8, moves ``lr * f``), ``"polyak"`` (moves
#: ``lr * f / |g|``, the same for a unit-gradient field, shorter where the field is steeper) and
#: ``"polyak-secant"`` (the Polyak step times a per-pose gain, optim/rdfgrad.py's ``secant_gain``).
STEP_RULES: Tuple[str, ...] = ("rdfgrad", "polyak", "polyak-secant")

#: ``"polyak-secant"``'s constants (optim/rdfgrad.py, ``secant_gain``; docs/benchmarks.md,
#: "Step rules"): the secant gain is used once the previous Polyak length is below
#: ``SECANT_BELOW`` rad and is clamped to ``SECANT_GAIN``; a pose whose Polyak length grew takes
#: ``OVERSHOOT_GAIN`` of it. Chosen on noisy body-val poses (benchmarks/step_rules.py), checked on
#: body-test, hand-val and random starts.
SECANT_BELOW: float = 0.05
SECANT_GAIN: Tuple[float, float] = (1.0, 2.0)
OVERSHOOT_GAIN: float = 0.8

#: The default zero-set threshold (rad): a pose stops once the field is below it. Chosen on noisy
#: body-val poses (``benchmarks/step_rules.py``, docs/benchmarks.md, "Step rules"): 1e-2 rad, below
#: the learned field's own error, ends the slow last steps of the poses that converge linearly at
#: the same source error as stopping below ``tol`` (1e-5), in fewer network evaluations and with a
#: shorter tail; checked on body-test, hand-val and random starts.
ZERO_TOL: float = 1e-2


@dataclass(frozen=True)
class ProjectionSettings:
    """One configuration of the projection onto a field's zero set.

    Attributes:
        step_rule: RDFGrad's step rule, one of :data:`STEP_RULES`.
        rgrad: gradient variant of the manifold the poses move on (``"exact"`` or ``"prop2"``).
        lr: step scale (the paper's :math:`\\alpha`), finite and positive.
        per_joint: normalise each joint's gradient on its own (``step_rule="rdfgrad"`` only; the
            variant of the official code, hynann/NRDF at e7dadbc; docs/design.md, "The paper's official code").
        tol: a pose stops once :math:`|f_k - f_{k-1}| < \\mathrm{tol}` (0: this criterion never stops a pose).
        stop_on_zero: a pose also stops once :math:`f_k <` ``zero_tol`` (it is on the zero set);
            the paper's rule is the first criterion alone
            (:func:`~nrdf_manifolds.optim.stopping.still_moving`).
        zero_tol: the distance (rad) below which ``stop_on_zero`` stops a pose, >= 0; ``None``:
            ``tol`` (the rule before :data:`ZERO_TOL` became the default). A value of the field, so
            in its units: the L2 pose distance for the shipped priors (a field trained on
            mean-over-joints labels reaches it at a pose about sqrt(K) times farther away).
        max_steps: at most this many steps per pose (>= 0).
        momentum: RiemannianSGD's momentum in ``[0, 1)`` (``method="rsgd"`` of
            :func:`~nrdf_manifolds.optim.project` only).
        keep_best: return each pose's iterate with the lowest field value instead of its last
            one (the same whenever the method descended; a safeguard on fields where fixed steps
            overshoot, e.g. an under-trained prior). Default ``False``: what the denoising
            benchmark measures (its ``project()`` rows) and the demo reports.
    """

    step_rule: str = "polyak-secant"
    rgrad: str = DEFAULT_RGRAD
    lr: float = 1.0
    per_joint: bool = False
    tol: float = 1e-5
    stop_on_zero: bool = True
    zero_tol: Optional[float] = ZERO_TOL
    max_steps: int = 100
    momentum: float = 0.0
    keep_best: bool = False

    def __post_init__(self) -> None:
        if self.step_rule not in STEP_RULES:
            raise InputError(f"step_rule must be one of {STEP_RULES}, got {self.step_rule!r}")
        if self.rgrad not in RGRAD_VARIANTS:
            raise InputError(f"rgrad must be one of {RGRAD_VARIANTS}, got {self.rgrad!r}")
        object.__setattr__(self, "lr", check_finite("lr (the step scale alpha)", self.lr, 0, lo_open=True))
        for flag in ("per_joint", "stop_on_zero", "keep_best"):
            if not isinstance(getattr(self, flag), bool):
                raise InputTypeError(f"{flag} must be a bool, got {getattr(self, flag)!r}")
        if self.per_joint and self.step_rule != "rdfgrad":
            raise InputError("per_joint normalisation is defined for step_rule='rdfgrad' only")
        object.__setattr__(self, "tol", check_finite("tol", self.tol, 0))
        if self.zero_tol is not None:
            object.__setattr__(self, "zero_tol", check_finite("zero_tol", self.zero_tol, 0))
        object.__setattr__(self, "max_steps", check_finite("max_steps", self.max_steps, 0, integer=True))
        if isinstance(self.momentum, bool) or not isinstance(self.momentum, (int, float)) or not 0 <= self.momentum < 1:
            raise InputError(f"momentum must be a number in [0, 1), got {self.momentum!r}")
        object.__setattr__(self, "momentum", float(self.momentum))

    def replace(self, **changes: Any) -> "ProjectionSettings":
        """A copy with ``changes`` applied; ``None`` values keep the current setting, unknown
        names raise :class:`~nrdf_manifolds.errors.InputTypeError` (a ``TypeError``)."""
        unknown = sorted(set(changes) - set(SETTING_NAMES))
        if unknown:
            raise InputTypeError(
                f"unknown projection setting{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; expected some of {SETTING_NAMES}"
            )
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    @classmethod
    def preset(cls, name: str) -> "ProjectionSettings":
        """The preset ``name`` of :data:`PRESETS`."""
        try:
            return PRESETS[name]
        except KeyError:
            raise InputError(f"unknown projection preset {name!r}; expected one of {tuple(PRESETS)}") from None

    def to_dict(self) -> Dict[str, object]:
        return dataclasses.asdict(self)


#: The settings' names: the keywords :func:`resolve_settings` (and every entry point that forwards
#: ``**overrides`` to it) accepts.
SETTING_NAMES: Tuple[str, ...] = tuple(f.name for f in dataclasses.fields(ProjectionSettings))

#: Named configurations; ``"default"`` is what every layer uses when given no options.
PRESETS: Dict[str, ProjectionSettings] = {
    "default": ProjectionSettings(),
    "polyak": ProjectionSettings(step_rule="polyak"),
    "paper": ProjectionSettings(step_rule="rdfgrad", rgrad="prop2", lr=1.0, stop_on_zero=False),
    "paper-generation": ProjectionSettings(step_rule="rdfgrad", rgrad="prop2", lr=0.01, stop_on_zero=False),
    "official-code": ProjectionSettings(
        step_rule="rdfgrad", rgrad="prop2", lr=0.01, per_joint=True, tol=0.0, stop_on_zero=False, max_steps=200
    ),
}

#: Step scale of the baseline solvers of :func:`~nrdf_manifolds.optim.project`, each the best
#: of those the denoising benchmark runs (Euclidean SGD + renormalisation: Pose-NDF's ``lr = 1``;
#: geoopt RiemannianSGD: 0.02 of {0.02, 0.1}; RiemannianAdam: 0.01 of {0.01, 0.05}).
BASELINE_LR: Mapping[str, float] = {"sgd-renorm": 1.0, "rsgd": 0.02, "radam": 0.01}


def default_settings() -> ProjectionSettings:
    """The library's default projection settings (looked up at call time: one definition)."""
    return PRESETS["default"]


def resolve_settings(settings: Optional[object] = None, **overrides: object) -> ProjectionSettings:
    """``settings`` (a :class:`ProjectionSettings`, a preset name, or ``None`` for the default)
    with every non-``None`` override applied: the one place a projection's settings are made
    (:func:`~nrdf_manifolds.optim.project`, :func:`~nrdf_manifolds.tasks.denoise`,
    :func:`~nrdf_manifolds.tasks.generate` forward their ``settings`` and ``**overrides`` here)."""
    if settings is None:
        base = default_settings()
    elif isinstance(settings, str):
        base = ProjectionSettings.preset(settings)
    elif isinstance(settings, ProjectionSettings):
        base = settings
    else:
        raise InputTypeError(
            f"settings must be a ProjectionSettings, a preset name {tuple(PRESETS)} or None, got {type(settings).__name__}"
        )
    return base.replace(**overrides)
