"""pymanopt entry point: ``from nrdf_manifolds.pymanopt import ProductQuaternion``.

The product-quaternion manifold :math:`(S^3/\\{\\pm 1\\})^K` for pymanopt (numpy arrays ``(K, 4)``,
quaternions ``w, x, y, z``), under the same names as :mod:`nrdf_manifolds.geoopt`:

* :class:`ProductQuaternion`: pymanopt's solvers step with the retraction ``normalize(x + u)``;
* :class:`ProductQuaternionExact`: they step with the exponential map;
* both take ``rgrad=`` one of :data:`RGRAD_VARIANTS`: ``"exact"`` (default, the Riemannian
  gradient) or ``"prop2"`` (the paper's Prop. 2 direction, Eq. 9; first-order solvers only).

Kept apart from the top-level package so that ``import nrdf_manifolds`` does not import pymanopt.
"""

from .manifolds._common import RGRAD_VARIANTS
from .manifolds.pymanopt_product_quaternion import ProductQuaternion, ProductQuaternionExact

__all__ = ["RGRAD_VARIANTS", "ProductQuaternion", "ProductQuaternionExact"]
