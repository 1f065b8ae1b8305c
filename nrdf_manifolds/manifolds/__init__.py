"""Manifold adapters: the product-quaternion manifold for geoopt (torch) and pymanopt (numpy)."""

from ._common import RGRAD_VARIANTS
from .product_quaternion import ProductQuaternion, ProductQuaternionExact

__all__ = ["RGRAD_VARIANTS", "ProductQuaternion", "ProductQuaternionExact"]
