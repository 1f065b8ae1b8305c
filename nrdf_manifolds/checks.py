"""One check for every numeric setting, used by every layer (API functions and the command line),
and one for every numeric array read from a file (:func:`check_array`).

A NaN step size, an infinite tolerance or a negative batch size does not fail loudly in torch:
it makes a projection stop at once, a pose NaN or a loop empty. :func:`check_finite` turns each
of them into a :class:`~nrdf_manifolds.errors.SettingError` whose message names the setting as
the caller knows it (``"alpha"`` in the API, ``"--alpha"`` on the command line).
"""

from __future__ import annotations

import math
import numbers
from typing import TYPE_CHECKING, Any, Optional, Type, Union

if TYPE_CHECKING:  # numpy is imported where it is used: `nrdf --help` needs none of it
    import numpy as np

from .errors import SettingError

__all__ = ["check_array", "check_device", "check_finite"]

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


def check_array(
    where: str,
    value: Any,
    *,
    error: Type[Exception] = SettingError,
    bound: Optional[float] = None,
    lo: Optional[float] = None,
    hi: Optional[float] = None,
    integer: bool = False,
    finite: bool = True,
) -> "np.ndarray":
    """``value`` (a numpy array or a torch tensor) as a numpy array if it is real and numeric
    and its entries are what its meaning allows, else raise ``error`` naming ``where``.

    What a loader of a crafted file must refuse before torch, numpy or matplotlib see it: a
    complex array (its imaginary part would be dropped with a mere warning), strings or objects,
    NaN or infinities, a magnitude beyond any real value (``1e308`` offsets, whose forward
    kinematics is inf), a float array where indices are expected (NaN indices).

    Args:
        where: the file and the array as the user knows them (``"clip.npz: 'poses'"``).
        value: the array (not copied when it is a numpy array; a tensor is viewed as one).
        error: the exception class to raise (a subclass of :class:`~nrdf_manifolds.errors.NRDFError`).
        bound: largest magnitude ``|x|`` allowed (``None``: no bound).
        lo, hi: inclusive range of the entries (``None``: unbounded on that side).
        integer: require an integer dtype (indices, counts).
        finite: check the entries (NaN, inf, ``bound``, ``lo``, ``hi``); ``False`` checks the
            dtype alone (for callers that check the values themselves).

    Returns:
        The array as numpy (same dtype).
    """
    import numpy as np

    if hasattr(value, "detach") and hasattr(value, "numpy"):  # a torch tensor, without importing torch
        if value.is_complex():
            raise error(f"{where} must be real, got complex dtype {value.dtype}")
        value = value.detach().cpu().numpy()
    array = np.asarray(value)
    kind = array.dtype.kind
    if kind == "c":
        raise error(f"{where} must be real, got complex dtype {array.dtype} (the imaginary part would be dropped)")
    if integer and kind not in "iu" and array.size:  # an empty list is float to numpy
        raise error(f"{where} must be integers, got dtype {array.dtype}")
    if kind not in "fiu" and array.size:
        raise error(f"{where} must be numbers, got dtype {array.dtype}")
    if not finite or array.size == 0:
        return array
    if kind == "f":
        bad = ~np.isfinite(array)
        if bad.any():
            raise error(f"{where} has {int(bad.sum())} NaN or infinite values (first at index {tuple(int(i) for i in np.argwhere(bad)[0])})")
    if bound is not None:
        big = float(np.abs(array).max())
        if big > bound:
            raise error(f"{where} has a value of magnitude {big:.3g}, beyond any real one (at most {bound:g})")
    if lo is not None and float(array.min()) < lo:
        raise error(f"{where} must be >= {_fmt(lo)}, got {array.min()}")
    if hi is not None and float(array.max()) > hi:
        raise error(f"{where} must be <= {_fmt(hi)}, got {array.max()}")
    return array
