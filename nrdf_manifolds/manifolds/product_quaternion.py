r"""``ProductQuaternion``: K unit quaternions up to sign, as a :class:`geoopt.Manifold`.

The manifold is :math:`(S^3/\{\pm 1\})^K`, the space of K joint rotations, with the product of
the round metrics. Points are tensors ``(..., K, 4)`` (layout ``w, x, y, z``); ``ndim = 2``, so
geoopt reduces inner products, norms and distances over the last two dimensions and keeps the
leading ones as a batch of poses. Tangent vectors are ambient ``(..., K, 4)`` tensors with
:math:`\langle x_j, u_j\rangle = 0` for every joint ``j``.

All formulas live in :mod:`nrdf_manifolds.math`; this module maps geoopt's contract onto them.
"""

from __future__ import annotations

from typing import Optional, Tuple, Union

import geoopt
import torch
from geoopt.utils import size2shape

from ..math.distance import joint_distance, pose_distance_squared
from ..math.quaternion import identity, qnormalize, random_quaternion
from ..math.sphere import dot, project_tangent, sphere_exp, sphere_log, sphere_retr
from ..math.validation import finite_problem, shape_problem, tangent_problem, unit_problem
from ._common import DEFAULT_RGRAD, check_num_joints, rgrad_function

__all__ = ["ProductQuaternion", "ProductQuaternionExact"]


class ProductQuaternion(geoopt.Manifold):
    r"""Product of K unit-quaternion manifolds with :math:`q \sim -q`, for geoopt.

    Args:
        K: number of joints (each one a unit quaternion ``w, x, y, z``).
        rgrad: how :meth:`egrad2rgrad` turns a Euclidean gradient ``g`` into a direction:

            * ``"exact"`` (default): the Riemannian gradient :math:`P(q) g = g - \langle q,
              g\rangle q`, with which geoopt's optimisers converge from any start;
            * ``"prop2"`` (the paper's Prop. 2 / Eq. 9, opt-in): :math:`\hat q \otimes
              \Pi_{\hat q}(P g)` with :math:`\hat q` the ``w >= 0`` representative. Stepping
              along it with :meth:`expmap` is the paper's update
              :math:`\hat q \otimes \exp(-t\,\Pi_{\hat q}(P g))`. A descent direction, but not
              the steepest one, with which geoopt's optimisers stall far from the identity
              (docs/deviations.md, "Prop. 2 is not the Riemannian gradient").

    Geometry (per joint, then combined over joints):

    * ``projx``: normalise each quaternion (a zero quaternion becomes the identity). The sign is
      kept, so optimiser states stay attached to the same representative.
    * ``proju``: :math:`u - \langle q, u\rangle q`; ``transp`` projects onto the new tangent space.
    * ``retr``: ``normalize(x + u)``; ``expmap``: :math:`x\cos|u_j| + u_j\sin|u_j|/|u_j|`.
    * ``logmap(x, y)``: per joint from the representative of ``y_j`` nearest ``x_j``, so
      ``expmap(x, logmap(x, y))`` equals ``y`` up to per-joint sign.
    * ``inner``: :math:`\sum_j \langle u_j, v_j\rangle`; ``dist``: the product (L2) distance
      :math:`\sqrt{\sum_j \arccos^2|\langle x_j, y_j\rangle|}`, invariant to joint sign flips.

    Examples:
        >>> import geoopt, torch
        >>> from nrdf_manifolds import ProductQuaternion
        >>> theta = geoopt.ManifoldParameter(torch.randn(8, 21, 4), manifold=ProductQuaternion(21)).proj_()
        >>> opt = geoopt.optim.RiemannianSGD([theta], lr=1e-2)
    """

    ndim = 2
    name = "ProductQuaternion"
    reversible = False

    def __init__(self, K: int, *, rgrad: str = DEFAULT_RGRAD):
        super().__init__()
        self.K = check_num_joints(K)
        self._rgrad_fn = rgrad_function(rgrad)
        self.rgrad = rgrad

    # ------------------------------------------------------------------ checks
    def _check_shape(self, shape: Tuple[int, ...], name: str) -> Tuple[bool, Optional[str]]:
        reason = shape_problem(shape, self.K, name)
        return reason is None, reason

    def _check_point_on_manifold(self, x: torch.Tensor, *, atol: float = 1e-5, rtol: float = 1e-5) -> Tuple[bool, Optional[str]]:
        reason = finite_problem(x, "x") or unit_problem(x, atol=atol, rtol=rtol, name="x")
        return reason is None, reason

    def _check_vector_on_tangent(
        self, x: torch.Tensor, u: torch.Tensor, *, atol: float = 1e-5, rtol: float = 1e-5
    ) -> Tuple[bool, Optional[str]]:
        reason = finite_problem(u, "u") or tangent_problem(x, u, atol=atol, rtol=rtol, name="u")
        return reason is None, reason

    # ------------------------------------------------------------------ metric
    def inner(self, x: torch.Tensor, u: torch.Tensor, v: Optional[torch.Tensor] = None, *, keepdim: bool = False) -> torch.Tensor:
        """:math:`\\sum_j \\langle u_j, v_j\\rangle`, shape ``(...)`` (``(..., 1, 1)`` with keepdim)."""
        if v is None:
            v = u
        inner = (u * v).sum(dim=(-2, -1), keepdim=keepdim)
        target = torch.broadcast_shapes(x.shape[:-2] + (1, 1) * keepdim, inner.shape)
        return inner.expand(target)

    def component_inner(self, x: torch.Tensor, u: torch.Tensor, v: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Per-joint inner products ``(..., K, 1)``: each joint is a factor of the product, so
        :class:`geoopt.optim.RiemannianAdam` adapts its step per joint (as for geoopt's
        ``ProductManifold``), which keeps the update tangent."""
        return dot(u, u if v is None else v).expand(*torch.broadcast_shapes(x.shape, u.shape)[:-1], 1)

    def norm(self, x: torch.Tensor, u: torch.Tensor, *, keepdim: bool = False) -> torch.Tensor:
        """Norm of a tangent vector, shape ``(...)``; its gradient at ``u = 0`` is zero, not NaN."""
        return torch.linalg.vector_norm(u, dim=(-2, -1), keepdim=keepdim)

    def dist(self, x: torch.Tensor, y: torch.Tensor, *, keepdim: bool = False) -> torch.Tensor:
        """Product (L2) geodesic distance ``(...)``, antipodally invariant per joint."""
        d = torch.linalg.vector_norm(joint_distance(x, y), dim=-1)
        return d[..., None, None] if keepdim else d

    def dist2(self, x: torch.Tensor, y: torch.Tensor, *, keepdim: bool = False) -> torch.Tensor:
        """Squared product distance, smooth at ``x = y`` (use it as a loss)."""
        d2 = pose_distance_squared(x, y)
        return d2[..., None, None] if keepdim else d2

    # ------------------------------------------------------------------ projections
    def projx(self, x: torch.Tensor) -> torch.Tensor:
        return qnormalize(x)

    def proju(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return project_tangent(x, u)

    def egrad2rgrad(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Euclidean gradient ``u`` at ``x`` to the descent direction of the ``rgrad`` variant."""
        return self._rgrad_fn(x, u)

    # ------------------------------------------------------------------ maps
    def retr(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return sphere_retr(x, u)

    def expmap(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        # sphere_exp uses only the tangent part of ``u``: geoopt's RiemannianSGD seeds its
        # momentum with the raw Euclidean gradient, so its first step passes a non-tangent ``u``.
        return sphere_exp(x, u)

    def logmap(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return sphere_log(x, y)

    def transp(self, x: torch.Tensor, y: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return project_tangent(y, v)

    def retr_transp(self, x: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        y = self.retr(x, u)
        return y, project_tangent(y, v)

    def expmap_transp(self, x: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        y = self.expmap(x, u)
        return y, project_tangent(y, v)

    # ------------------------------------------------------------------ sampling
    def _full_shape(self, size: Tuple[Union[int, Tuple[int, ...]], ...]) -> Tuple[int, ...]:
        shape = size2shape(*size)
        self._assert_check_shape(shape, "x")
        return shape

    def random_uniform(
        self,
        *size: Union[int, Tuple[int, ...]],
        dtype: Optional[torch.dtype] = None,
        device: Optional[torch.device] = None,
        generator: Optional[torch.Generator] = None,
    ) -> geoopt.ManifoldTensor:
        """Uniform random poses of shape ``size = (..., K, 4)`` (Haar measure on each joint)."""
        shape = self._full_shape(size)
        q = random_quaternion(*shape[:-1], generator=generator, dtype=dtype, device=device)
        return geoopt.ManifoldTensor(q, manifold=self)

    random = random_uniform

    def origin(
        self,
        *size: Union[int, Tuple[int, ...]],
        dtype: Optional[torch.dtype] = None,
        device: Optional[torch.device] = None,
        seed: Optional[int] = 42,
    ) -> geoopt.ManifoldTensor:
        """The identity pose (every joint ``(1, 0, 0, 0)``) of shape ``size = (..., K, 4)``."""
        shape = self._full_shape(size)
        return geoopt.ManifoldTensor(identity(*shape[:-1], dtype=dtype, device=device), manifold=self)

    def extra_repr(self) -> str:
        return f"K={self.K}, rgrad={self.rgrad!r}"


class ProductQuaternionExact(ProductQuaternion):
    """:class:`ProductQuaternion` whose retraction is the exact exponential map.

    geoopt's optimisers step with ``retr`` (and ``retr_transp``); as with geoopt's
    ``SphereExact``, this variant makes them step along geodesics, which RDFGrad's Eq. 8 and the
    paper's Lie-form update assume.
    """

    retr = ProductQuaternion.expmap
    retr_transp = ProductQuaternion.expmap_transp
    transp_follow_retr = ProductQuaternion.transp_follow_expmap

    def extra_repr(self) -> str:
        return super().extra_repr() + ", exact"
