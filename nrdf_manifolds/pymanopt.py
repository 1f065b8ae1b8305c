"""pymanopt entry point: ``from nrdf_manifolds.pymanopt import ProductQuaternion``.

Kept apart from the top-level package so that ``import nrdf_manifolds`` does not import pymanopt.
"""

from .manifolds.pymanopt_product_quaternion import ProductQuaternion

__all__ = ["ProductQuaternion"]
