r"""``ProductQuaternion`` for pymanopt: K unit quaternions up to sign, points as numpy ``(K, 4)``.

The same manifold, metric and formulas as the geoopt adapter
(:class:`nrdf_manifolds.ProductQuaternion`): each method converts its numpy arguments to torch
without copying, calls :mod:`nrdf_manifolds.math`, and converts back. Tangent vectors are ambient
``(K, 4)`` arrays orthogonal to each joint's quaternion, as for pymanopt's ``Sphere``.
"""

from __future__ import annotations

from typing import Any, Callable, Optional

import numpy as np
import torch
from pymanopt.manifolds.manifold import Manifold

from ..errors import HessianUnavailableError, PoseError
from ..math.distance import joint_distance
from ..math.quaternion import qnormalize
from ..math.sphere import (
    midpoint,
    project_tangent,
    riemannian_hessian,
    sphere_exp,
    sphere_log,
    sphere_retr,
)
from ..math.validation import shape_problem
from ._common import DEFAULT_RGRAD, check_num_joints, rgrad_function

__all__ = ["ProductQuaternion", "ProductQuaternionExact"]


def _torch_op(fn: Callable[..., torch.Tensor]) -> Callable[..., np.ndarray]:
    """Wrap a torch function of arrays so it takes and returns numpy arrays."""

    def wrapped(*arrays: np.ndarray) -> np.ndarray:
        return fn(*(torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64)) for a in arrays)).numpy()

    return wrapped


_exp = _torch_op(sphere_exp)
_retr = _torch_op(sphere_retr)
_log = _torch_op(sphere_log)
_proj = _torch_op(project_tangent)
_hess = _torch_op(riemannian_hessian)
_mid = _torch_op(midpoint)
_normalize = _torch_op(qnormalize)
_joint_dist = _torch_op(joint_distance)


class ProductQuaternion(Manifold):
    r"""Product of K unit-quaternion manifolds with :math:`q \sim -q`, for pymanopt.

    Args:
        K: number of joints; points are numpy arrays ``(K, 4)`` of unit quaternions ``w, x, y, z``.
        rgrad: ``"exact"`` (default) for the Riemannian gradient :math:`P(q) g`, which all of
            pymanopt's solvers expect; ``"prop2"`` for the paper's Prop. 2 direction (first-order
            solvers only: it is not a gradient, so :meth:`euclidean_to_riemannian_hessian` raises
            :class:`~nrdf_manifolds.errors.HessianUnavailableError` and line searches see a
            slope that is only approximately right).

    ``dim`` is ``3K``; ``dist`` is the product (L2) geodesic distance; ``typical_dist`` is the
    diameter :math:`\sqrt{K}\,\pi/2`; ``exp``/``log``/``retraction``/``transport`` are the
    per-joint sphere formulas (``log`` takes each joint of the target from the representative
    nearest the base point).
    """

    def __init__(self, K: int, *, rgrad: str = DEFAULT_RGRAD):
        self.K = check_num_joints(K)
        self._rgrad_fn = _torch_op(rgrad_function(rgrad))
        self.rgrad = rgrad
        super().__init__(f"{type(self).__name__}(K={self.K}, rgrad={rgrad!r})", 3 * self.K)

    # ------------------------------------------------------------------ checks
    def _shape(self, array: np.ndarray, name: str) -> np.ndarray:
        array = np.asarray(array)
        problem = shape_problem(array.shape, self.K, name)
        if problem is None and array.ndim != 2:
            problem = f"`{name}` should be one pose of shape ({self.K}, 4), got {array.shape}"
        if problem is not None:
            raise PoseError(problem)
        return array

    # ------------------------------------------------------------------ metric
    @property
    def typical_dist(self) -> float:
        return float(np.sqrt(self.K) * np.pi / 2)

    def inner_product(self, point, tangent_vector_a, tangent_vector_b) -> float:
        return float(np.tensordot(tangent_vector_a, tangent_vector_b, axes=tangent_vector_a.ndim))

    def norm(self, point, tangent_vector) -> float:
        return float(np.linalg.norm(tangent_vector))

    def dist(self, point_a, point_b) -> float:
        return float(np.linalg.norm(_joint_dist(self._shape(point_a, "point_a"), self._shape(point_b, "point_b"))))

    # ------------------------------------------------------------------ projections
    def projection(self, point, vector):
        return _proj(self._shape(point, "point"), self._shape(vector, "vector"))

    to_tangent_space = projection

    def euclidean_to_riemannian_gradient(self, point, euclidean_gradient):
        return self._rgrad_fn(self._shape(point, "point"), self._shape(euclidean_gradient, "euclidean_gradient"))

    def euclidean_to_riemannian_hessian(self, point, euclidean_gradient, euclidean_hessian, tangent_vector):
        if self.rgrad != "exact":
            raise HessianUnavailableError(
                f"no Riemannian Hessian is defined for rgrad={self.rgrad!r} (the Prop. 2 direction is "
                "not a gradient); build ProductQuaternion(K, rgrad='exact') for second-order solvers "
                "such as TrustRegions"
            )
        return _hess(point, euclidean_gradient, euclidean_hessian, tangent_vector)

    # ------------------------------------------------------------------ maps
    def exp(self, point, tangent_vector):
        return _exp(self._shape(point, "point"), self._shape(tangent_vector, "tangent_vector"))

    def retraction(self, point, tangent_vector):
        return _retr(self._shape(point, "point"), self._shape(tangent_vector, "tangent_vector"))

    def log(self, point_a, point_b):
        return _log(self._shape(point_a, "point_a"), self._shape(point_b, "point_b"))

    def transport(self, point_a, point_b, tangent_vector_a):
        return _proj(self._shape(point_b, "point_b"), tangent_vector_a)

    def pair_mean(self, point_a, point_b):
        return _mid(self._shape(point_a, "point_a"), self._shape(point_b, "point_b"))

    # ------------------------------------------------------------------ sampling
    def random_point(self, rng: Optional[np.random.Generator] = None) -> np.ndarray:
        """Uniform random pose ``(K, 4)`` (normal vectors normalised per joint)."""
        source: Any = np.random if rng is None else rng  # numpy's global generator, as pymanopt's manifolds
        return _normalize(source.normal(size=(self.K, 4)))

    def random_tangent_vector(self, point, rng: Optional[np.random.Generator] = None) -> np.ndarray:
        """Random unit-norm tangent vector at ``point``."""
        source: Any = np.random if rng is None else rng
        vector = self.projection(point, source.normal(size=(self.K, 4)))
        return vector / np.linalg.norm(vector)

    def zero_vector(self, point) -> np.ndarray:
        return np.zeros((self.K, 4))


class ProductQuaternionExact(ProductQuaternion):
    """:class:`ProductQuaternion` whose retraction is the exact exponential map.

    pymanopt's solvers step with ``retraction``; with this variant they step along geodesics,
    as geoopt's optimisers do on :class:`nrdf_manifolds.geoopt.ProductQuaternionExact`.
    """

    def retraction(self, point, tangent_vector):
        return self.exp(point, tangent_vector)
