"""``check_finite``, ``check_device``, ``check_array`` and ``check_poses``: the one check of numeric settings, of numeric arrays read from files and of pose tensors, every layer uses."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nrdf_manifolds.checks import check_array, check_device, check_finite, check_poses
from nrdf_manifolds.errors import NRDFError, PoseError, SettingError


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


def _unit(*shape):
    q = torch.randn(*shape, 4, generator=torch.Generator().manual_seed(0))
    return q / q.norm(dim=-1, keepdim=True)


@pytest.mark.parametrize(
    "poses, K, kwargs, message",
    [
        (_unit(3, 5), 6, {}, r"^`poses` should have shape \(\.\.\., K=6, 4\) \(unit quaternions w, x, y, z\), got \(3, 5, 4\)$"),
        (_unit(5), None, {"ndim": 3}, r"^`poses` should have shape \(N, K, 4\) \(unit quaternions w, x, y, z\), got \(5, 4\)$"),
        (_unit(2, 3, 5), 5, {"ndim": 3}, r"^`poses` should have shape \(N, K=5, 4\) .*got \(2, 3, 5, 4\)$"),
        (_unit(0, 5), 5, {"ndim": 3, "min_count": 1}, r"^`poses` should hold at least 1 pose, got shape \(0, 5, 4\)$"),
        (torch.full((2, 5, 4), math.nan), 5, {}, r"^`poses` contains 40 NaN or infinite entries$"),
        (_unit(2, 5) * 1.01, 5, {"name": "data", "atol": 1e-3}, r"^`data` has 10 non-unit quaternions \(largest \| \|q\| - 1 \| = 0\.01"),
        (
            torch.zeros(2, 5, 4, dtype=torch.long),
            5,
            {},
            r"^`poses` should be a floating-point tensor of shape \(\.\.\., K=5, 4\), got torch\.int64 \(convert with \.float\(\)\)$",
        ),
        ([[1.0, 0.0, 0.0, 0.0]], None, {}, r"^`poses` should be a torch\.Tensor of shape \(\.\.\., K, 4\), got list$"),
    ],
    ids=["joints", "1 pose for a batch", "4-d for a batch", "empty", "NaN", "non-unit", "integers", "a list"],
)
def test_check_poses_names_the_argument_and_the_problem(poses, K, kwargs, message):
    with pytest.raises(PoseError, match=message) as info:
        check_poses(poses, K, **kwargs)
    assert isinstance(info.value, ValueError) and "\n" not in str(info.value)


def test_check_poses_returns_its_input_and_accepts_both_hemispheres():
    q = _unit(4, 21).double()
    assert check_poses(q, 21) is q
    assert check_poses(-q, 21, ndim=3, min_count=4) is not None  # q and -q are one rotation
    assert check_poses(_unit(7, 2, 21), 21) is not None  # any leading batch shape


def test_check_poses_checks_only_what_it_is_asked():
    far = _unit(2, 5) * 3
    far[0, 0, 0] = math.inf
    assert check_poses(far, 5, finite=False, unit=False) is far  # a forward pass checks the shape alone
    with pytest.raises(PoseError, match="NaN or infinite"):
        check_poses(far, 5, unit=False)
    nearly = _unit(2, 5) * (1 + 5e-4)
    with pytest.raises(PoseError, match="non-unit"):
        check_poses(nearly, 5)
    assert check_poses(nearly, 5, atol=1e-3) is nearly  # a stored float32 set's tolerance
    with pytest.raises(SettingError, match="`poses` should have shape"):
        check_poses(_unit(2, 4), 5, error=SettingError)


def test_every_entry_point_reports_a_bad_pose_in_the_same_words():
    from nrdf_manifolds import generate, project
    from nrdf_manifolds.labels.sampling import sample
    from nrdf_manifolds.model import load_prior

    model = load_prior("hand")
    K = model.num_joints
    bad = _unit(2, K)
    bad[0, 0] = math.nan
    expected = "`poses` contains 4 NaN or infinite entries"
    for call in (lambda: project(model, bad, max_steps=1), lambda: sample(bad, 2)):
        with pytest.raises(PoseError) as info:
            call()
        assert str(info.value) == expected
    with pytest.raises(PoseError) as info:
        generate(model, 2, data=bad)
    assert str(info.value) == expected.replace("`poses`", "`data`")
    with pytest.raises(PoseError) as info:
        model(_unit(2, K - 1))
    assert str(info.value) == f"`poses` should have shape (..., K={K}, 4) (unit quaternions w, x, y, z), got (2, {K - 1}, 4)"
