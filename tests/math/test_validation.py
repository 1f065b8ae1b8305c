"""Input checks name the expected shape or the failing check."""

from __future__ import annotations

import pytest
import torch

from nrdf_manifolds.errors import PoseError
from nrdf_manifolds.math import qnormalize, validate_pose


def test_valid_pose_passes_through():
    x = qnormalize(torch.randn(3, 5, 4))
    assert validate_pose(x, 5) is x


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
        validate_pose(x, K)


def test_pose_error_is_a_value_error():
    with pytest.raises(ValueError):
        validate_pose(torch.randn(2, 3), 3)


def test_unit_check_can_be_skipped():
    x = torch.randn(2, 5, 4) * 3
    assert validate_pose(x, 5, unit=False) is x
