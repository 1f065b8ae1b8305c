"""Karcher-mean problems shared by the convergence tests of both adapters."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import torch

from nrdf_manifolds.math import qexp

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
if str(EXAMPLES) not in sys.path:
    sys.path.insert(0, str(EXAMPLES))

import geoopt_karcher_mean  # noqa: E402, F401  (re-exported: the examples are the code under test here)
import pymanopt_karcher_mean  # noqa: E402, F401


def rotations_within(n: int, K: int, max_deg: float, seed: int) -> torch.Tensor:
    """Poses ``(n, K, 4)`` float64 whose every joint rotates at most ``max_deg`` from identity."""
    g = torch.Generator().manual_seed(seed)
    axis = torch.randn(n, K, 3, generator=g, dtype=torch.float64)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    angle = math.radians(max_deg) * torch.rand(n, K, 1, generator=g, dtype=torch.float64)
    return qexp(axis * angle / 2)
