"""Manifold adapters: the product-quaternion manifold for geoopt (torch) and pymanopt (numpy)."""

from typing import TYPE_CHECKING

from .._lazy import lazy

if TYPE_CHECKING:  # imported on first use (nrdf_manifolds/_lazy.py)
    from ._common import RGRAD_VARIANTS
    from .product_quaternion import ProductQuaternion, ProductQuaternionExact


__all__ = ["RGRAD_VARIANTS", "ProductQuaternion", "ProductQuaternionExact"]

__getattr__, __dir__ = lazy(__name__, __file__)
