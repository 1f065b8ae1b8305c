"""The per-pose stopping rule every projection uses (RDFGrad and the baseline solvers alike)."""

from __future__ import annotations

import torch

__all__ = ["still_moving"]


def still_moving(active: torch.Tensor, previous: torch.Tensor, current: torch.Tensor, tol: float) -> torch.Tensor:
    r"""The poses that keep moving after a step: ``active`` and :math:`|f_{k-1} - f_k| \ge`
    ``tol`` (the paper's criterion, Sec. 5.1 and supplementary: ``tol = 1e-5``).

    ``active``, ``previous`` and ``current`` have one entry per pose; a stopped pose never
    restarts. A NaN distance stops its pose (the comparison is false), so a field that returns
    NaN cannot keep a pose moving forever.
    """
    return active & ((previous - current).abs() >= tol)
