"""The projection options shared by ``nrdf denoise``, ``generate``, ``ik`` and ``demo``.

Their defaults are read from :func:`~nrdf_manifolds.optim.settings.default_settings` when the
parser is built, shown in ``--help``, and left ``None`` in the parsed arguments unless the user
gives them, so the library resolves them in one place.
"""

from __future__ import annotations

import argparse
import re
from typing import Any, Dict, Iterable

from ..errors import InputError

__all__ = ["add_projection_arguments", "projection_options", "describe_settings"]


def add_projection_arguments(p: argparse.ArgumentParser, *, methods: Iterable[str] = (), step_only: bool = False) -> None:
    """Add ``--step-rule``, and unless ``step_only`` ``--preset``, ``--lr`` (alias ``--alpha``),
    ``--rgrad``, ``--tol`` and ``--max-steps`` (and ``--method`` when ``methods`` is given) to
    ``p``."""
    from ..manifolds import RGRAD_VARIANTS
    from ..optim.settings import PRESETS, STEP_RULES, default_settings

    d = default_settings()
    methods = tuple(methods)
    if methods:
        p.add_argument("--method", choices=methods, default=methods[0], help=f"projection method (default: {methods[0]})")
    p.add_argument(
        "--step-rule",
        choices=STEP_RULES,
        default=None,
        help=f"RDFGrad step rule: Eq. 8 (rdfgrad), the Polyak step f g/|g|^2 (polyak), or the Polyak step with the secant gain (polyak-secant) (default: {d.step_rule})",
    )
    if step_only:
        return
    p.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default=None,
        help="named projection settings ('paper': Eq. 8, alpha 1, Prop. 2, the paper's stopping rule; default: the library's defaults)",
    )
    p.add_argument(
        "--lr",
        "--alpha",
        dest="lr",
        type=float,
        default=None,
        help=f"step scale, > 0: RDFGrad's alpha (default: {d.lr:g}) or a baseline's learning rate (default: its own)",
    )
    p.add_argument("--rgrad", choices=RGRAD_VARIANTS, default=None, help=f"gradient variant (default: {d.rgrad})")
    p.add_argument("--max-steps", type=int, default=None, help=f"projection steps at most, >= 0 (default: {d.max_steps})")
    p.add_argument(
        "--tol", type=float, default=None, help=f"a pose stops when f changes by less than this, or is below it, >= 0 (default: {d.tol:g})"
    )
    p.add_argument(
        "--zero-tol",
        type=float,
        default=None,
        help=f"rad, >= 0: a pose stops once f is below this (default: {d.zero_tol:g})",
    )


#: The flag of each projection setting, for the messages of :func:`projection_options`.
_FLAGS = {
    "step_rule": "--step-rule",
    "lr": "--lr",
    "rgrad": "--rgrad",
    "tol": "--tol",
    "zero_tol": "--zero-tol",
    "max_steps": "--max-steps",
    "keep_best": "--keep-best",
}


def projection_options(args: argparse.Namespace) -> Dict[str, Any]:
    """The keyword arguments of :func:`~nrdf_manifolds.optim.projection.project` the user gave:
    ``settings`` (``--preset``) and the overrides. The library checks them
    (:func:`~nrdf_manifolds.optim.projection.projection_settings`), here once before any work, so
    that a bad value ends the command with a message naming its flag."""
    from ..optim.projection import projection_settings

    options = {k: getattr(args, k) for k in _FLAGS if getattr(args, k, None) is not None}
    try:
        projection_settings(getattr(args, "method", "rdfgrad"), getattr(args, "preset", None), **options)
    except (TypeError, ValueError) as exc:
        raise InputError(_with_flags(str(exc))) from None
    return {"settings": getattr(args, "preset", None), **options}


def _with_flags(message: str) -> str:
    """The library's message with its Python names (``step_rule=``, ``max_steps``) as the flags."""
    for name, flag in _FLAGS.items():
        message = re.sub(rf"\b{name}\b=?", flag, message)
    return re.sub(r"\bmethod (?=')", "--method ", message)


def describe_settings(settings: Any) -> str:
    """One line naming the settings a projection ran with (printed by the commands)."""
    zero = "" if settings.zero_tol is None else f", zero below {settings.zero_tol:g} rad"
    return (
        f"step {settings.step_rule}, rgrad {settings.rgrad}, lr {settings.lr:g}, tol {settings.tol:g}{zero}, max {settings.max_steps} steps"
    )
