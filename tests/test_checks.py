"""``check_finite``, ``check_device`` and ``check_array``: the one check of numeric settings, and of numeric arrays read from files, every layer uses."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nrdf_manifolds.checks import check_array, check_device, check_finite
from nrdf_manifolds.errors import NRDFError, SettingError


@pytest.mark.parametrize(
    "args, kwargs, message",
    [
        (("--alpha", math.nan, 0), {"lo_open": True}, "--alpha must be a finite number > 0, got nan"),
        (("--alpha", 0.0, 0), {"lo_open": True}, "--alpha must be a finite number > 0, got 0.0"),
        (("tol", -1.0, 0), {}, "tol must be a finite number >= 0, got -1.0"),
        (("tol", math.inf, 0), {}, "tol must be a finite number >= 0, got inf"),
        (("--batch", 0, 1), {"integer": True}, "--batch must be an integer >= 1, got 0"),
        (("--batch", 3.0, 1), {"integer": True}, "--batch must be an integer >= 1, got 3.0"),
        (("--fps", 1e9, 0, 10_000), {"lo_open": True}, "--fps must be a finite number in (0, 10000], got 1000000000.0"),
        (("x", 1.0, None, 1.0), {"hi_open": True}, "x must be a finite number < 1, got 1.0"),
        (("flag", True), {}, "flag must be a finite number, got True"),
        (("name", "3"), {}, "name must be a finite number, got '3'"),
        (("name", None), {}, "name must be a finite number, got None"),
    ],
)
def test_bad_values_are_refused_by_name(args, kwargs, message):
    with pytest.raises(SettingError) as info:
        check_finite(*args, **kwargs)
    assert str(info.value).startswith(message), str(info.value)
    assert isinstance(info.value, NRDFError) and isinstance(info.value, ValueError)


def test_good_values_come_back_as_int_or_float():
    assert check_finite("a", np.float32(0.5), 0, 1) == 0.5 and type(check_finite("a", 2, 0)) is float
    n = check_finite("n", np.int64(7), 1, integer=True)
    assert n == 7 and type(n) is int
    assert check_finite("t", torch.tensor(0.25).item(), 0) == 0.25
    assert check_finite("edge", 1.0, 0, 1) == 1.0 and check_finite("edge", 0.0, 0, 1) == 0.0


def test_the_error_class_can_be_chosen():
    class Mine(ValueError):
        pass

    with pytest.raises(Mine, match="lr must be"):
        check_finite("lr", math.nan, 0, lo_open=True, error=Mine)


def test_a_device_this_machine_lacks_is_a_clear_error():
    check_device("cpu")
    check_device(None)
    with pytest.raises(SettingError, match="not a torch device"):
        check_device("gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(SettingError, match="CUDA is not available"):
            check_device("cuda")
        with pytest.raises(SettingError, match="CUDA is not available"):
            check_device(torch.device("cuda", 0), "--device")
    else:
        with pytest.raises(SettingError, match="CUDA devices"):
            check_device(f"cuda:{torch.cuda.device_count()}")


@pytest.mark.parametrize(
    "value, kwargs, message",
    [
        (np.ones(3) + 0.5j, {}, "x must be real, got complex dtype complex128"),
        (torch.ones(3, dtype=torch.complex64), {}, "x must be real, got complex dtype torch.complex64"),
        (np.array(["a"]), {}, "x must be numbers, got dtype <U1"),
        (np.array([0.0, np.nan]), {}, "x has 1 NaN or infinite values (first at index (1,))"),
        (np.array([[0.0, -np.inf]]), {}, "x has 1 NaN or infinite values (first at index (0, 1))"),
        (np.array([1.0, 1e200]), {"bound": 1e6}, "x has a value of magnitude 1e+200, beyond any real one (at most 1e+06)"),
        (np.array([0.0, np.nan]), {"integer": True}, "x must be integers, got dtype float64"),
        (np.array([-2, 3]), {"lo": -1, "integer": True}, "x must be >= -1, got -2"),
        (np.array([0.5, 2.0]), {"hi": 1}, "x must be <= 1, got 2.0"),
    ],
)
def test_check_array_refuses_what_no_real_file_holds(value, kwargs, message):
    """What a crafted file may hold, refused before torch or numpy drop a part of it (a complex
    array cast to float keeps its real part with a mere warning) or overflow on it."""
    with pytest.raises(SettingError) as info:
        check_array("x", value, **kwargs)
    assert str(info.value).startswith(message), str(info.value)


def test_check_array_passes_real_arrays_through_and_can_check_the_dtype_alone():
    a = np.array([[1, 2], [3, 4]], dtype=np.int32)
    assert check_array("x", a, integer=True, lo=0, hi=4, bound=10) is a
    assert check_array("x", torch.tensor([0.5, -0.5]), bound=1).dtype == np.float32
    assert check_array("x", np.array([np.nan]), finite=False).shape == (1,)  # the caller checks the values
    assert check_array("x", np.zeros(0), integer=True).size == 0  # numpy's empty list is float
    with pytest.raises(NRDFError):
        check_array("x", np.ones(2) * 1j, finite=False)
