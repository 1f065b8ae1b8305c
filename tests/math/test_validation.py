"""The one pose validator (:func:`nrdf_manifolds.checks.check_poses`) names the expected shape or the failing check."""

from __future__ import annotations

import pytest
import torch

from nrdf_manifolds.checks import check_poses
from nrdf_manifolds.errors import PoseError
from nrdf_manifolds.math import qnormalize


def test_valid_pose_passes_through():
    x = qnormalize(torch.randn(3, 5, 4))
    assert check_poses(x, 5) is x


@pytest.mark.parametrize(
    "x, K, message",
    [
        (torch.randn(3, 5, 3), 5, r"\(\.\.\., K=5, 4\).*got \(3, 5, 3\)"),
        (torch.randn(3, 6, 4), 5, r"\(\.\.\., K=5, 4\).*got \(3, 6, 4\)"),
        (torch.randn(4), None, r"\(\.\.\., K, 4\).*got \(4,\)"),
        (torch.full((2, 5, 4), float("nan")), 5, "40 NaN or infinite"),
        (torch.randn(2, 5, 4) * 3, 5, "non-unit quaternions"),
        ("not a tensor", 5, "should be a torch.Tensor"),
    ],
    ids=["last dim 3", "K mismatch", "1-d", "NaN", "non-unit", "type"],
)
def test_bad_poses_raise_pose_error_naming_the_problem(x, K, message):
    with pytest.raises(PoseError, match=message):
        check_poses(x, K)


def test_pose_error_is_a_value_error():
    with pytest.raises(ValueError):
        check_poses(torch.randn(2, 3), 3)


def test_unit_check_can_be_skipped():
    x = torch.randn(2, 5, 4) * 3
    assert check_poses(x, 5, unit=False) is x
