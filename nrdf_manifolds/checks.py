"""One check for every numeric setting, used by every layer (API functions and the command line).

A NaN step size, an infinite tolerance or a negative batch size does not fail loudly in torch:
it makes a projection stop at once, a pose NaN or a loop empty. :func:`check_finite` turns each
of them into a :class:`~nrdf_manifolds.errors.SettingError` whose message names the setting as
the caller knows it (``"alpha"`` in the API, ``"--alpha"`` on the command line).
"""

from __future__ import annotations

import math
import numbers
from typing import Optional, Type, Union

from .errors import SettingError

__all__ = ["check_device", "check_finite"]

Number = Union[int, float]


def _fmt(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e16 else f"{x:g}"


def _interval(lo: Optional[float], hi: Optional[float], lo_open: bool, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f" in {'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f" {'>' if lo_open else '>='} {_fmt(lo)}"
    if hi is not None:
        return f" {'<' if hi_open else '<='} {_fmt(hi)}"
    return ""


def check_finite(
    name: str,
    value: object,
    lo: Optional[float] = None,
    hi: Optional[float] = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    integer: bool = False,
    error: Type[Exception] = SettingError,
) -> Number:
    """``value`` if it is a finite real number in the interval from ``lo`` to ``hi``, else raise.

    Args:
        name: the setting as the user wrote it (``"tol"``, ``"--max-steps"``), put in the message.
        value: the value to check; ``bool`` and non-numbers are refused.
        lo, hi: bounds (``None``: unbounded on that side), inclusive unless ``lo_open`` /
            ``hi_open``.
        integer: require an integer (``int`` or a numpy integer; ``3.0`` is refused).
        error: the exception class to raise (a subclass of ``ValueError`` such as
            :class:`~nrdf_manifolds.errors.SettingError`, the default).

    Returns:
        ``value`` as ``int`` (``integer=True``) or ``float``.

    Raises:
        ``error`` with one line: ``"{name} must be a finite number > 0, got nan"``.
    """
    kind = "an integer" if integer else "a finite number"
    bounds = _interval(lo, hi, lo_open, hi_open)
    ok = not isinstance(value, bool) and isinstance(value, (numbers.Integral if integer else numbers.Real))
    if ok:
        number: Number = int(value) if integer else float(value)  # type: ignore[arg-type]
        ok = math.isfinite(number) and not (
            (lo is not None and (number <= lo if lo_open else number < lo))
            or (hi is not None and (number >= hi if hi_open else number > hi))
        )
    if not ok:
        raise error(f"{name} must be {kind}{bounds}, got {value!r}")
    return number


def check_device(device: object, name: str = "device") -> None:
    """Raise :class:`~nrdf_manifolds.errors.SettingError` for a device torch cannot use here: an
    unknown name, or ``"cuda"`` on a machine (or a torch build) without CUDA, which torch itself
    reports as an ``AssertionError`` from deep inside the first tensor it creates."""
    if device is None:
        return
    import torch

    try:
        dev = torch.device(device)  # type: ignore[arg-type]
    except (RuntimeError, TypeError) as exc:
        raise SettingError(f"{name} {device!r} is not a torch device ({exc})") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise SettingError(f"{name} {device!r} requested, but CUDA is not available on this machine (use 'cpu')")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise SettingError(f"{name} {device!r} requested, but there are {torch.cuda.device_count()} CUDA devices")
