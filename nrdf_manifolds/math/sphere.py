r"""Geometry of :math:`S^3 / \{\pm 1\}` per joint: the formulas both manifold adapters call.

Every function acts on the last dimension (size 4, layout ``w, x, y, z``) and broadcasts over
all leading ones, so a pose batch ``(..., K, 4)`` is handled joint by joint. Tangent vectors are
ambient: ``u`` is tangent at ``x`` when :math:`\langle x_j, u_j \rangle = 0` for every joint.

The metric is the one induced by :math:`\mathbb{R}^4`; its geodesic distance is the arc length
:math:`\arccos|\langle q, p\rangle|` in ``[0, pi/2]`` (half the rotation angle between them).
"""

from __future__ import annotations

import torch

from .quaternion import IDENTITY, atan2_ratio, canonicalize, cos_sinc, qmul, qnormalize

__all__ = [
    "dot",
    "project_tangent",
    "align",
    "sphere_exp",
    "sphere_retr",
    "sphere_log",
    "geodesic",
    "transport_to_identity",
    "prop2_direction",
    "riemannian_hessian",
    "midpoint",
]


def dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-joint Euclidean inner product, shape ``(..., 1)``."""
    return (a * b).sum(-1, keepdim=True)


def project_tangent(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    r"""Orthogonal projection onto :math:`T_x S^3`: :math:`P(x) u = u - \langle x, u\rangle x`.

    This is also the exact Riemannian gradient of a function whose Euclidean gradient is ``u``
    (the sphere is a Riemannian submanifold of :math:`\mathbb{R}^4`), and the vector transport
    used by the optimisers (a tangent vector at one point projected onto another's plane).
    """
    return u - dot(x, u) * x


def align(y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    r"""The representative of each joint of ``y`` nearest to ``x``: ``y`` or ``-y`` with
    :math:`\langle x, y\rangle \ge 0`."""
    return torch.where(dot(x, y) < 0, -y, y)


def sphere_exp(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    r"""Exponential map of :math:`S^3` per joint: :math:`x\cos|v| + v\,\sin|v|/|v|` with ``v``
    the tangent part :math:`u - \langle x, u\rangle x` of ``u``.

    For tangent ``u`` (``v = u``) this is the paper's Lie form :math:`x \otimes \exp(\bar x
    \otimes u)` (Eq. 4) without the two quaternion products. Taking the tangent part makes a
    slightly non-tangent ``u`` (rounding, or geoopt's RiemannianSGD, whose momentum starts from
    the raw Euclidean gradient) unable to pull the point off the manifold; it is folded into the
    coefficients, :math:`x(\cos|v| - \langle x,u\rangle \operatorname{sinc}|v|) + u
    \operatorname{sinc}|v|`, so it costs no extra pass over the tensor. Finite with finite
    gradients at ``u = 0``.
    """
    a = dot(x, u)
    cos, sinc = cos_sinc((dot(u, u) - a * a).clamp_min(0))
    return x * (cos - a * sinc) + u * sinc


def sphere_retr(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Metric-projection retraction per joint: ``normalize(x + u)``."""
    return qnormalize(x + u)


def sphere_log(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    r"""Logarithm on :math:`S^3/\{\pm1\}`: the shortest tangent ``u`` at ``x`` with
    :math:`\exp_x(u) = \pm y`, joint by joint.

    With :math:`y' = \pm y` chosen so that :math:`c = \langle x, y'\rangle \ge 0` and
    :math:`v = y' - c x`: :math:`\log_x y = \operatorname{atan2}(|v|, c)\, v/|v|`, of length
    :math:`d(x, y) \le \pi/2`. At the cut locus (``c = 0``) the sign is a tie, broken to ``+y``.
    """
    y = align(y, x)
    c = dot(x, y)
    v = y - c * x
    return atan2_ratio(dot(v, v), c) * v


def geodesic(x: torch.Tensor, y: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    r"""The point a fraction ``t`` of the way from ``x`` to ``y`` along the shortest geodesic,
    joint by joint: :math:`\exp_x(t \log_x y)`.

    ``t`` broadcasts against ``x[..., :1]`` (e.g. ``(B, 1, 1)`` for one fraction per pose). Per
    joint the log is the shortest arc, so for poses this is the minimising geodesic of the product
    and :math:`d(\gamma(t), y) = (1 - t)\, d(x, y)` in every pose norm.
    """
    return sphere_exp(x, t * sphere_log(x, y))


def transport_to_identity(q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    r"""The paper's map :math:`\Pi_q` (Prop. 2, Eq. 9) applied to a tangent vector ``u`` at ``q``.

    :math:`\Pi_q(u) = u - \frac{e^\top u}{1 + q^\top e}(q + e)`, ``e = (1, 0, 0, 0)``: the
    parallel transport of ``u`` along the great circle from ``q`` to ``e``, giving a pure
    quaternion (an element of the Lie algebra). Eq. 9 applies :math:`\Pi_q` to ``P v``; pass
    ``u = project_tangent(q, v)``.

    ``q`` must have ``w >= 0`` (see :func:`~nrdf_manifolds.math.quaternion.canonicalize`), so the
    denominator ``1 + w`` is at least 1; the formula is singular at ``w = -1``.
    """
    coef = u[..., :1] / (1 + q[..., :1])
    return u - coef * (q + q.new_tensor(IDENTITY))


def prop2_direction(x: torch.Tensor, egrad: torch.Tensor) -> torch.Tensor:
    r"""The paper's Prop. 2 update direction, expressed as a tangent vector at ``x``.

    With :math:`\hat x` the ``w >= 0`` representative of each joint and
    :math:`\xi = \Pi_{\hat x}(P(x) g)` (Eq. 9), returns :math:`\hat x \otimes \xi`, so that
    :func:`sphere_exp` ``(x, -t r)`` is the paper's Lie-form step
    :math:`\hat x \otimes \exp(-t\xi)` up to the sign of the representative.

    It has the norm of the Riemannian gradient :math:`P(x) g` (both maps are isometries) and a
    positive inner product with it wherever :math:`P(x) g \ne 0`, but it is *not* the gradient:
    it is rotated about ``e`` by an angle that grows with the rotation angle of ``x``
    (docs/deviations.md, "Prop. 2 is not the Riemannian gradient"). Computing on :math:`\hat x` is what keeps it a descent direction for
    ``w < 0`` and the division away from zero.
    """
    xc = canonicalize(x)
    return qmul(xc, transport_to_identity(xc, project_tangent(x, egrad)))


def riemannian_hessian(x: torch.Tensor, egrad: torch.Tensor, ehess: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    r"""Riemannian Hessian-vector product on the product of spheres, per joint.

    :math:`\operatorname{Hess} f(x)[u] = P(x)\,\nabla^2 f(x)[u] - \langle x, \nabla f(x)\rangle u`
    (Absil, Mahony and Trumpf 2013, the Weingarten map of the sphere).
    """
    return project_tangent(x, ehess) - dot(x, egrad) * u


def midpoint(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    r"""Geodesic midpoint per joint on :math:`S^3/\{\pm1\}`: ``normalize(x + y')``, ``y'`` the
    representative of ``y`` nearest ``x``."""
    return qnormalize(x + align(y, x))
