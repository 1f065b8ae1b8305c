"""One check for every numeric setting, used by every layer (API functions and the command line),
one for every numeric array read from a file (:func:`check_array`) and one for every pose tensor
a function accepts (:func:`check_poses`).

A NaN step size, an infinite tolerance or a negative batch size does not fail loudly in torch:
it makes a projection stop at once, a pose NaN or a loop empty. :func:`check_finite` turns each
of them into a :class:`~nrdf_manifolds.errors.SettingError` whose message names the setting as
the caller knows it (``"alpha"`` in the API, ``"--alpha"`` on the command line).
"""

from __future__ import annotations

import math
import numbers
from typing import TYPE_CHECKING, Any, Literal, Optional, Sequence, Type, Union, cast, overload

if TYPE_CHECKING:  # numpy and torch are imported where they are used: `nrdf --help` needs neither
    import numpy as np
    import torch

from .errors import PoseError, SettingError

__all__ = ["check_array", "check_device", "check_finite", "check_poses", "finite_problem", "shape_problem", "unit_problem"]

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


# The return type follows `integer`: an int for integer=True, a float for integer=False.
@overload
def check_finite(
    name: str,
    value: object,
    lo: Optional[float] = None,
    hi: Optional[float] = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    integer: Literal[True],
    error: Type[Exception] = SettingError,
) -> int: ...


@overload
def check_finite(
    name: str,
    value: object,
    lo: Optional[float] = None,
    hi: Optional[float] = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    integer: Literal[False] = False,
    error: Type[Exception] = SettingError,
) -> float: ...


@overload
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
) -> Number: ...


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
        # ok says value is a numbers.Integral (integer=True) or numbers.Real; mypy cannot narrow through it
        number: Number = int(cast(numbers.Integral, value)) if integer else float(cast(numbers.Real, value))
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

    spec: Any = device  # any object: torch's own TypeError for a non-device becomes the SettingError below
    try:
        dev = torch.device(spec)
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
            raise error(
                f"{where} has {int(bad.sum())} NaN or infinite values (first at index {tuple(int(i) for i in np.argwhere(bad)[0])})"
            )
    if bound is not None:
        big = float(np.abs(array).max())
        if big > bound:
            raise error(f"{where} has a value of magnitude {big:.3g}, beyond any real one (at most {bound:g})")
    if lo is not None and float(array.min()) < lo:
        raise error(f"{where} must be >= {_fmt(lo)}, got {array.min()}")
    if hi is not None and float(array.max()) > hi:
        raise error(f"{where} must be <= {_fmt(hi)}, got {array.max()}")
    return array


def _expected(K: Optional[int], ndim: Optional[int] = None) -> str:
    joints = f"K={K}" if K is not None else "K"
    return f"(N, {joints}, 4)" if ndim == 3 else f"(..., {joints}, 4)"


def shape_problem(shape: Sequence[int], K: Optional[int], name: str = "x") -> Optional[str]:
    """Problem with a pose shape: it must be ``(..., K, 4)`` (quaternions w, x, y, z last); ``None`` if fine."""
    shape = tuple(shape)
    if len(shape) < 2 or shape[-1] != 4 or (K is not None and shape[-2] != K):
        return f"`{name}` should have shape {_expected(K)} (unit quaternions w, x, y, z), got {shape}"
    return None


def finite_problem(x: "torch.Tensor", name: str = "x") -> Optional[str]:
    """Problem if any entry of ``x`` is NaN or infinite; ``None`` if fine."""
    import torch

    bad = ~torch.isfinite(x)
    if bool(bad.any()):
        return f"`{name}` contains {int(bad.sum())} NaN or infinite entries"
    return None


def unit_problem(x: "torch.Tensor", *, atol: float, rtol: float, name: str = "x") -> Optional[str]:
    r"""Problem if some quaternion of ``x (..., 4)`` is not of unit norm within tolerance:
    :math:`|\,\|q\| - 1| > atol + rtol`; ``None`` if fine."""
    import torch

    norm = torch.linalg.vector_norm(x, dim=-1)
    off = (norm - 1).abs() > atol + rtol
    if bool(off.any()):
        worst = float((norm - 1).abs().max())
        return (
            f"`{name}` has {int(off.sum())} non-unit quaternions (largest | |q| - 1 | = {worst:.3g},"
            f" atol={atol}, rtol={rtol}); project with `projx` or normalise first"
        )
    return None


def check_poses(
    poses: Any,
    num_joints: Optional[int] = None,
    *,
    name: str = "poses",
    ndim: Optional[int] = None,
    min_count: int = 0,
    finite: bool = True,
    unit: bool = True,
    atol: float = 1e-4,
    rtol: float = 0.0,
    error: Type[Exception] = PoseError,
) -> "torch.Tensor":
    r"""``poses`` if it is a pose tensor every function of the library can take, else raise.

    A pose is ``K`` joint rotations as unit quaternions ``(w, x, y, z)`` (scalar first), in the
    joint order of the skeleton or model it is for; a tensor of poses has shape ``(..., K, 4)``
    (any leading batch shape, ``(N, K, 4)`` with ``ndim=3``). Both hemispheres are accepted
    (``q`` and ``-q`` are one rotation). The checks, in this order, each with a one-line message
    naming ``name``: a ``torch.Tensor``; floating point; the shape; at least ``min_count`` poses;
    no NaN or inf (``finite``); every quaternion of unit norm, :math:`|\,\|q_j\| - 1| \le
    atol + rtol` (``unit``).

    Args:
        poses: the tensor to check (not copied, not moved).
        num_joints: ``K`` (``None``: any number of joints).
        name: the argument as the caller's user knows it, put in the messages.
        ndim: require exactly this many dimensions (3: a batch ``(N, K, 4)``; ``None``: any ``>= 2``).
        min_count: require ``poses.shape[0] >= min_count`` (with ``ndim=3``: the number of poses).
        finite, unit: also check the entries (``False`` skips the check: a model's forward pass,
            called at every step, checks the shape alone).
        atol, rtol: the unit-norm tolerance (stored float32 sets need about ``1e-3``).
        error: the exception class (a :class:`~nrdf_manifolds.errors.PoseError` by default).

    Returns:
        ``poses`` itself, for chaining.

    Raises:
        ``error``: e.g. ``"`poses` should have shape (..., K=21, 4) (unit quaternions w, x, y, z), got (3, 20, 4)"``.
    """
    import torch

    K, expected = num_joints, _expected(num_joints, ndim)
    if not isinstance(poses, torch.Tensor):
        raise error(f"`{name}` should be a torch.Tensor of shape {expected}, got {type(poses).__name__}")
    if not poses.is_floating_point():
        raise error(f"`{name}` should be a floating-point tensor of shape {expected}, got {poses.dtype} (convert with .float())")
    problem = shape_problem(poses.shape, K, name)
    if problem is None and ndim is not None and poses.dim() != ndim:
        problem = f"`{name}` should have shape {expected} (unit quaternions w, x, y, z), got {tuple(poses.shape)}"
    if problem is None and poses.shape[0] < min_count:
        problem = f"`{name}` should hold at least {min_count} pose{'s' if min_count > 1 else ''}, got shape {tuple(poses.shape)}"
    if problem is None and finite:
        problem = finite_problem(poses, name)
    if problem is None and unit:
        problem = unit_problem(poses, atol=atol, rtol=rtol, name=name)
    if problem is not None:
        raise error(problem)
    return poses
