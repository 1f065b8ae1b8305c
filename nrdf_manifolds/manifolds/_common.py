"""Argument checks and the gradient-variant table shared by the geoopt and pymanopt adapters."""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable, Tuple

from ..errors import InputError, InputTypeError

if TYPE_CHECKING:
    import torch

__all__ = ["RGRAD_VARIANTS", "DEFAULT_RGRAD", "check_num_joints", "rgrad_function"]

#: The two egrad2rgrad conversions: the paper's Prop. 2 direction and the exact Riemannian
#: gradient (orthogonal projection). docs/deviations.md, "Prop. 2 is not the Riemannian gradient", says why both exist.
RGRAD_VARIANTS: Tuple[str, ...] = ("prop2", "exact")

#: The variant both adapters are built with by default: the exact Riemannian gradient, with which
#: geoopt's and pymanopt's solvers converge where Prop. 2 stalls (the same section).
DEFAULT_RGRAD = "exact"


def check_num_joints(K: object) -> int:
    """``K`` as a positive ``int``, or a ``ValueError``/``TypeError`` naming it."""
    if isinstance(K, bool) or not isinstance(K, int):
        raise InputTypeError(f"K (number of joints) must be a positive int, got {K!r}")
    if K < 1:
        raise InputError(f"K (number of joints) must be a positive int, got {K}")
    return K


def rgrad_function(rgrad: str) -> Callable[["torch.Tensor", "torch.Tensor"], "torch.Tensor"]:
    """The ``(x, egrad) -> rgrad`` function for a variant name in :data:`RGRAD_VARIANTS`."""
    # Imported here, not at the top: the variant names are read by ``nrdf --help`` without torch.
    from ..math.sphere import project_tangent, prop2_direction

    functions = {"prop2": prop2_direction, "exact": project_tangent}
    try:
        return functions[rgrad]
    except (KeyError, TypeError):
        raise InputError(f"rgrad must be one of {RGRAD_VARIANTS}, got {rgrad!r}") from None
