"""The projection options shared by ``nrdf denoise``, ``generate``, ``ik`` and ``demo``.

Their defaults are read from :func:`~nrdf_manifolds.optim.settings.default_settings` when the
parser is built, shown in ``--help``, and left ``None`` in the parsed arguments unless the user
gives them, so the library resolves them in one place.
"""

from __future__ import annotations

import argparse
from typing import Any, Dict, Iterable

from ..errors import InputError

__all__ = ["add_projection_arguments", "projection_options", "describe_settings"]


def add_projection_arguments(p: argparse.ArgumentParser, *, methods: Iterable[str] = (), step_only: bool = False) -> None:
    """Add ``--step``, and unless ``step_only`` ``--preset``, ``--lr`` (alias ``--alpha``),
    ``--rgrad``, ``--tol`` and ``--max-steps`` (and ``--method`` when ``methods`` is given) to
    ``p``."""
    from ..manifolds import RGRAD_VARIANTS
    from ..optim.settings import PRESETS, STEP_RULES, default_settings

    d = default_settings()
    methods = tuple(methods)
    if methods:
        p.add_argument("--method", choices=methods, default=methods[0], help=f"projection method (default: {methods[0]})")
    p.add_argument("--step", choices=STEP_RULES, default=None,
                   help=f"RDFGrad step rule: Eq. 8 (rdfgrad) or the Polyak step f g/|g|^2 (default: {d.step})")
    if step_only:
        return
    p.add_argument("--preset", choices=tuple(PRESETS), default=None,
                   help="named projection settings ('paper': Eq. 8, alpha 1, Prop. 2, the paper's stopping rule; default: the library's defaults)")
    p.add_argument("--lr", "--alpha", dest="lr", type=float, default=None,
                   help=f"step scale, > 0: RDFGrad's alpha (default: {d.lr:g}) or a baseline's learning rate (default: its own)")
    p.add_argument("--rgrad", choices=RGRAD_VARIANTS, default=None, help=f"gradient variant (default: {d.rgrad})")
    p.add_argument("--max-steps", type=int, default=None, help=f"projection steps at most, >= 1 (default: {d.max_steps})")
    p.add_argument("--tol", type=float, default=None, help=f"a pose stops when f changes by less than this, or is below it, >= 0 (default: {d.tol:g})")


def projection_options(args: argparse.Namespace) -> Dict[str, Any]:
    """The keyword arguments of :func:`~nrdf_manifolds.optim.projection.project` the user gave (checked
    here, so that a bad value ends the command before any work with a message naming it)."""
    from ..checks import check_finite
    from ..optim.settings import resolve_settings

    options = {k: getattr(args, k, None) for k in ("step", "lr", "rgrad", "tol", "max_steps")}
    if options["lr"] is not None:
        check_finite("--lr (--alpha)", options["lr"], 0, lo_open=True)
    if options["tol"] is not None:
        check_finite("--tol", options["tol"], 0)
    if options["max_steps"] is not None:
        check_finite("--max-steps", options["max_steps"], 1, 1_000_000, integer=True)
    method = getattr(args, "method", "rdfgrad")
    if method != "rdfgrad" and options["step"] is not None:
        raise InputError(f"--step applies to --method rdfgrad, not {method}")
    if method == "sgd-renorm" and options["rgrad"] is not None:
        raise InputError("--rgrad does not apply to --method sgd-renorm (it steps in R^4)")
    try:  # what is left to check is the combination (a preset with the options)
        resolve_settings(getattr(args, "preset", None), **options)
    except (TypeError, ValueError) as exc:
        raise InputError(str(exc)) from None
    return {"settings": getattr(args, "preset", None), **{k: v for k, v in options.items() if v is not None}}


def describe_settings(settings: Any) -> str:
    """One line naming the settings a projection ran with (printed by the commands)."""
    return f"step {settings.step}, rgrad {settings.rgrad}, lr {settings.lr:g}, tol {settings.tol:g}, max {settings.max_steps} steps"
