"""geoopt entry point: ``from nrdf_manifolds.geoopt import ProductQuaternion``.

The product-quaternion manifold :math:`(S^3/\\{\\pm 1\\})^K` for geoopt (torch tensors ``(..., K, 4)``,
quaternions ``w, x, y, z``), under the same names as :mod:`nrdf_manifolds.pymanopt`:

* :class:`ProductQuaternion`: geoopt's optimisers step with the retraction ``normalize(x + u)``;
* :class:`ProductQuaternionExact`: they step with the exponential map (as geoopt's ``SphereExact``);
* both take ``rgrad=`` one of :data:`RGRAD_VARIANTS`: ``"exact"`` (default, the Riemannian
  gradient) or ``"prop2"`` (the paper's Prop. 2 direction, Eq. 9).

``nrdf_manifolds.ProductQuaternion`` is the same class.
"""

from .manifolds._common import RGRAD_VARIANTS
from .manifolds.product_quaternion import ProductQuaternion, ProductQuaternionExact

__all__ = ["RGRAD_VARIANTS", "ProductQuaternion", "ProductQuaternionExact"]
