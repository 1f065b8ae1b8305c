"""The per-pose stopping rule every projection uses (RDFGrad and the baseline solvers alike)."""

from __future__ import annotations

from typing import Optional

import torch

__all__ = ["still_moving"]


def still_moving(
    active: torch.Tensor,
    previous: Optional[torch.Tensor],
    current: torch.Tensor,
    tol: float,
    *,
    stop_on_zero: bool = True,
    zero_tol: Optional[float] = None,
) -> torch.Tensor:
    r"""The poses that keep moving: ``active``, and

    * :math:`|f_{k-1} - f_k| \ge` ``tol`` (the paper's criterion, Sec. 5.1 and supplementary, with
      ``tol = 1e-5``; not checked before the first step, when ``previous`` is ``None``);
    * with ``stop_on_zero``, also :math:`f_k \ge` ``zero_tol`` (``None``: ``tol``): a pose whose
      distance is already below it is on the zero set and takes no further step (under the
      paper's rule alone it takes one more, of length below ``tol``, only to observe that ``f``
      did not change).

    ``active``, ``previous`` and ``current`` have one entry per pose; a stopped pose never
    restarts. A NaN distance stops its pose (the comparisons are false), so a field that returns
    NaN cannot keep a pose moving forever.
    """
    if previous is not None:
        active = active & ((previous - current).abs() >= tol)
    if stop_on_zero:
        active = active & (current >= (tol if zero_tol is None else zero_tol))
    return active
