r"""Unit-quaternion algebra in torch: the single home of every quaternion formula in the library.

Conventions
-----------
* Layout ``(w, x, y, z)``, scalar first, as in the paper (Sec. 3). Tensors are ``(..., 4)`` and
  every function broadcasts over the leading dimensions.
* ``q`` and ``-q`` are the same rotation. Functions that care say which representative they return.
* The Hamilton product, :math:`q \otimes r`, composes rotations right to left:
  ``rotate(qmul(q, r), v) == rotate(q, rotate(r, v))``.

The helpers :func:`cos_sinc` and :func:`atan2_ratio` are the two scalar kernels that make the
exponential and logarithm finite with finite gradients at zero angle; the sphere geometry in
:mod:`nrdf_manifolds.math.sphere` and the distances in :mod:`nrdf_manifolds.math.distance` reuse
them instead of re-deriving the series.
"""

from __future__ import annotations

from typing import Dict, Optional, Tuple

import torch

from ..checks import check_device
from ..errors import InputError

__all__ = [
    "recenter",
    "uncenter",
    "IDENTITY",
    "identity",
    "qmul",
    "qconj",
    "qnormalize",
    "canonicalize",
    "hemisphere_sign",
    "qexp",
    "qlog",
    "from_axis_angle",
    "to_axis_angle",
    "qrotate",
    "to_matrix",
    "from_matrix",
    "random_quaternion",
    "outer_features",
    "cos_sinc",
    "atan2_ratio",
]

IDENTITY: Tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

# Below these squared angles the closed forms lose precision (or divide 0 by 0), so a series in
# the squared angle takes over; at these thresholds the series' first omitted term (theta^6) is
# below the dtype's epsilon.
_SERIES_BELOW = {torch.float16: 1e-2, torch.bfloat16: 1e-2, torch.float32: 1e-4, torch.float64: 1e-7}
# cos_sinc's series runs to theta^6, so it can take over higher up, where the closed forms'
# second derivatives are still accurate: their cancellation error grows like eps / theta^4
# (measured in float64 at theta^2 = 1e-6, 0.4% of d^2 sinc / d(theta^2)^2 under the old 1e-7),
# while the series' first omitted term (theta^8) stays below eps up to these squared angles.
_COS_SINC_SERIES_BELOW = {torch.float16: 0.3, torch.bfloat16: 0.3, torch.float32: 0.1, torch.float64: 1e-3}


def _series_threshold(dtype: torch.dtype, table: Dict[torch.dtype, float] = _SERIES_BELOW) -> float:
    return table.get(dtype, table[torch.float64])


def identity(*shape: int, dtype: Optional[torch.dtype] = None, device: Optional[torch.device] = None) -> torch.Tensor:
    """Identity quaternions ``(1, 0, 0, 0)`` of shape ``(*shape, 4)``."""
    check_device(device)
    out = torch.zeros(*shape, 4, dtype=dtype, device=device)
    out[..., 0] = 1
    return out


def qmul(q: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    r"""Hamilton product :math:`q \otimes r` of ``(..., 4)`` tensors (broadcasting).

    :math:`(q_w r_w - q_v\cdot r_v,\; q_w r_v + r_w q_v + q_v \times r_v)`.
    """
    qw, qx, qy, qz = q.unbind(-1)
    rw, rx, ry, rz = r.unbind(-1)
    return torch.stack(
        (
            qw * rw - qx * rx - qy * ry - qz * rz,
            qw * rx + qx * rw + qy * rz - qz * ry,
            qw * ry - qx * rz + qy * rw + qz * rx,
            qw * rz + qx * ry - qy * rx + qz * rw,
        ),
        dim=-1,
    )


def qconj(q: torch.Tensor) -> torch.Tensor:
    """Conjugate ``(w, -x, -y, -z)``; the inverse of a unit quaternion."""
    return q * q.new_tensor((1.0, -1.0, -1.0, -1.0))


def qnormalize(q: torch.Tensor) -> torch.Tensor:
    """Scale each quaternion to unit norm; an all-zero quaternion becomes the identity.

    The zero case has no nearest unit quaternion; mapping it to the identity keeps the result a
    valid rotation without NaN (and the gradient there is zero).
    """
    norm = torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    is_zero = norm == 0
    unit = q / torch.where(is_zero, torch.ones_like(norm), norm)
    # Only w changes for zero inputs; writing into the fresh output is safe for autograd, since
    # the division's backward uses its inputs, not its output.
    unit[..., :1] = torch.where(is_zero, torch.ones_like(norm), unit[..., :1])
    return unit


def hemisphere_sign(q: torch.Tensor) -> torch.Tensor:
    """``+1`` where ``w >= 0`` and ``-1`` where ``w < 0``, shape ``(..., 1)``.

    Ties at ``w = 0`` go to ``+1``; the choice is arbitrary there, and is exactly where the
    canonical representative jumps (docs/design.md, "Real data sits at the cut locus").
    """
    w = q[..., :1]
    return torch.where(w < 0, -torch.ones_like(w), torch.ones_like(w))


def canonicalize(q: torch.Tensor) -> torch.Tensor:
    """The representative of ``{q, -q}`` with ``w >= 0`` (ties at ``w = 0`` keep ``q``)."""
    return q * hemisphere_sign(q)


def recenter(poses: torch.Tensor, reference: torch.Tensor, *, canonical: bool = True) -> torch.Tensor:
    r"""Poses in a reference's frame: :math:`q'_j = \bar r_j \otimes q_j` per joint.

    ``poses (..., K, 4)`` and ``reference (K, 4)`` are unit quaternions ``(w, x, y, z)``; the
    reference is cast to the poses' dtype and device. The re-centring of ``docs/design.md``, section
    "Real data sits at the cut locus": pose sets and priors store each joint relative to its Karcher mean so
    that the data sit around the identity. ``canonical`` flips the result to ``w >= 0`` (the
    stored convention); the field itself is sign-invariant and skips it.
    """
    out = qmul(qconj(reference.to(poses)), poses)
    return canonicalize(out) if canonical else out


def uncenter(centred: torch.Tensor, reference: torch.Tensor, *, canonical: bool = True) -> torch.Tensor:
    r"""The inverse of :func:`recenter`: :math:`q_j = r_j \otimes q'_j`, canonicalised to
    ``w >= 0`` unless not ``canonical``; ``(..., K, 4)`` in, the file's (BVH rest-frame)
    rotations out."""
    out = qmul(reference.to(centred), centred)
    return canonicalize(out) if canonical else out


def cos_sinc(theta2: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    r"""``(cos(theta), sin(theta) / theta)`` from the squared angle ``theta2 = theta**2``.

    Both are even in ``theta``, hence smooth functions of ``theta2``; below a dtype-dependent
    threshold the series :math:`1 - \theta^2/2 + \theta^4/24 - \theta^6/720` and
    :math:`1 - \theta^2/6 + \theta^4/120 - \theta^6/5040` replace the closed forms, so that
    values, first and second derivatives stay finite and accurate at and near ``theta = 0``.
    """
    small = theta2 < _series_threshold(theta2.dtype, _COS_SINC_SERIES_BELOW)
    # The floor keeps sqrt's derivative finite in the branch ``where`` discards (inf * 0 = NaN).
    theta = torch.sqrt(theta2.clamp_min(torch.finfo(theta2.dtype).tiny))
    t = torch.where(small, theta2, torch.zeros_like(theta2))
    cos = torch.where(small, 1 - t * (1 / 2 - t * (1 / 24 - t / 720)), torch.cos(theta))
    sinc = torch.where(small, 1 - t * (1 / 6 - t * (1 / 120 - t / 5040)), torch.sin(theta) / theta)
    return cos, sinc


def atan2_ratio(s2: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    r"""``atan2(s, c) / s`` with ``s = sqrt(s2)``: the angle per unit of sine.

    This is the factor of every logarithm on :math:`S^3` (angle over the length of the
    orthogonal part). For ``c > 0`` it is a smooth function of ``s2``; near ``s2 = 0`` the series
    :math:`(1 - t^2/3 + t^4/5)/c` with :math:`t^2 = s^2/c^2` is used. For ``c <= 0`` and
    ``s2 -> 0`` the true value grows like ``pi / s``; ``s2`` is then floored at the smallest
    normal number so the result stays finite (callers multiply it by a vector of length ``s``).
    """
    c_pos = c > 0
    small = c_pos & (s2 < _series_threshold(s2.dtype) * c * c)
    c_safe = torch.where(small, c, torch.ones_like(c))
    t2 = torch.where(small, s2, torch.zeros_like(s2)) / (c_safe * c_safe)
    series = (1 - t2 / 3 + t2 * t2 / 5) / c_safe
    tiny = torch.finfo(s2.dtype).tiny
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2.clamp_min(tiny)))
    return torch.where(small, series, torch.atan2(s, c) / s)


def qexp(v: torch.Tensor) -> torch.Tensor:
    r"""Exponential of a pure quaternion (Eq. 4 of the paper, at the identity).

    Args:
        v: ``(..., 3)`` vector part, or ``(..., 4)`` pure quaternion whose ``w`` is ignored.

    Returns:
        ``(..., 4)`` unit quaternion :math:`(\cos|v|, \tfrac{\sin|v|}{|v|} v)`: the rotation by
        angle ``2|v|`` about ``v``.
    """
    if v.shape[-1] == 4:
        v = v[..., 1:]
    elif v.shape[-1] != 3:
        raise InputError(f"qexp expects (..., 3) or (..., 4) input, got shape {tuple(v.shape)}")
    cos, sinc = cos_sinc((v * v).sum(-1, keepdim=True))
    return torch.cat((cos, sinc * v), dim=-1)


def qlog(q: torch.Tensor) -> torch.Tensor:
    r"""Logarithm of a unit quaternion (Eq. 5 of the paper), as a pure ``(..., 4)`` quaternion.

    :math:`\log(w, v) = (0, \operatorname{atan2}(|v|, w)\, v / |v|)`, of length in ``[0, pi]``.
    No hemisphere is chosen: ``qlog(-q)`` is the longer of the two logarithms of the rotation;
    call :func:`canonicalize` first for the shortest one. At ``q = -1`` every pure quaternion of
    length ``pi`` is a logarithm and ``(0, pi, 0, 0)`` is returned; next to it (``|v|`` too small
    to square) the one along ``v``.
    """
    w = q[..., :1]
    v = q[..., 1:]
    s2 = (v * v).sum(-1, keepdim=True)
    out_v = atan2_ratio(s2, w) * v
    # Near -1 the log is pi v/|v|; where |v|^2 underflows (|v| < 1e-154 in float64) the ratio
    # above loses v's length, so the direction is taken from v itself (x if v is exactly 0).
    at_minus_one = (s2 < torch.finfo(s2.dtype).tiny) & (w < 0)
    scale = v.abs().amax(-1, keepdim=True)  # v / its largest entry squares without underflow
    scaled = v / torch.where(scale > 0, scale, torch.ones_like(scale))
    axis = torch.zeros_like(v)
    axis[..., 0] = 1
    direction = torch.where(scale > 0, scaled / torch.linalg.vector_norm(scaled, dim=-1, keepdim=True).clamp_min(1), axis)
    out_v = torch.where(at_minus_one, torch.pi * direction, out_v)
    return torch.cat((torch.zeros_like(w), out_v), dim=-1)


def from_axis_angle(v: torch.Tensor) -> torch.Tensor:
    r"""Unit quaternions ``(..., 4)`` ``(w, x, y, z)`` of axis-angle vectors ``v (..., 3)``.

    ``v = angle * axis`` (radians, right-handed: the rotation vector of SMPL / AMASS and of
    ``scipy``'s ``Rotation.from_rotvec``) is the rotation :math:`q = \exp(v / 2) =
    (\cos\tfrac{|v|}{2}, \tfrac{\sin(|v|/2)}{|v|} v)` (:func:`qexp` of ``v / 2``). Values and
    gradients are finite and accurate at ``v = 0`` (series in :func:`cos_sinc`) and at every
    angle. No hemisphere is chosen: ``w < 0`` when ``|v| > pi``; :func:`canonicalize` gives the
    ``w >= 0`` representative of the same rotation.
    """
    if v.shape[-1] != 3:
        raise InputError(f"from_axis_angle expects (..., 3) axis-angle vectors, got shape {tuple(v.shape)}")
    return qexp(v / 2)


def to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    r"""Axis-angle vectors ``(..., 3)`` of quaternions ``q (..., 4)`` ``(w, x, y, z)``.

    The inverse of :func:`from_axis_angle` on the ``w >= 0`` hemisphere:
    :math:`v = 2 \log(\pm q) = 2 \operatorname{atan2}(|u|, |w|)\, \operatorname{sign}(w)\, u/|u|`
    with ``u`` the vector part, so ``|v|`` is the rotation angle in ``[0, pi]`` and ``q``, ``-q``
    give the same vector, except at exactly ``w = 0`` (a half turn, where ``v`` and ``-v`` are the
    same rotation): there the one along ``u``. The formula depends
    only on the direction of ``q``, so non-unit (non-zero) inputs are fine. Values and gradients
    are finite at the identity (series in :func:`atan2_ratio`) and at half turns.
    """
    if q.shape[-1] != 4:
        raise InputError(f"to_axis_angle expects (..., 4) quaternions, got shape {tuple(q.shape)}")
    return 2 * qlog(canonicalize(q))[..., 1:]


def qrotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    r"""Rotate 3-vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``: :math:`q v \bar q`.

    Uses :math:`v + 2w (u \times v) + 2 u \times (u \times v)` with ``u`` the vector part.
    """
    w = q[..., :1]
    u = q[..., 1:]
    uv = torch.linalg.cross(u, v, dim=-1)
    return v + 2 * (w * uv + torch.linalg.cross(u, uv, dim=-1))


def to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)`` (``q`` and ``-q`` agree).

    The matrix acts on column vectors: ``to_matrix(q) @ v == qrotate(q, v)``.
    """
    w, x, y, z = q.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = (
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    )  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


def from_matrix(m: torch.Tensor) -> torch.Tensor:
    r"""Unit quaternions ``(..., 4)`` with ``w >= 0`` from rotation matrices ``(..., 3, 3)``.

    Shepperd's method: of the four algebraically equal expressions, the one dividing by the
    largest of :math:`4w^2, 4x^2, 4y^2, 4z^2` is used, which keeps the result accurate for every
    rotation, 180 degree turns included.
    """
    if m.shape[-2:] != (3, 3):
        raise InputError(f"from_matrix expects (..., 3, 3) input, got shape {tuple(m.shape)}")
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # Candidate i is (4 q q_i) for the component i used as pivot; all four are parallel.
    candidates = torch.stack(
        (
            torch.stack((1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01), -1),
            torch.stack((m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20), -1),
            torch.stack((m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21), -1),
            torch.stack((m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22), -1),
        ),
        dim=-2,
    )
    pivots = torch.diagonal(candidates, dim1=-2, dim2=-1)
    best = pivots.argmax(dim=-1, keepdim=True)
    chosen = torch.gather(candidates, -2, best[..., None].expand(*best.shape, 4)).squeeze(-2)
    return canonicalize(qnormalize(chosen))


_TRIU_ROW, _TRIU_COL = torch.triu_indices(4, 4)
_TRIU_SCALE = torch.where(_TRIU_ROW == _TRIU_COL, 1.0, 2.0**0.5)


def outer_features(q: torch.Tensor) -> torch.Tensor:
    r"""Antipodally invariant features ``(..., 10)`` of quaternions ``(..., 4)``: the upper
    triangle of :math:`q q^\top` (row-major: ``ww, wx, wy, wz, xx, xy, ...``), off-diagonal
    entries times :math:`\sqrt2`, so that for unit inputs
    :math:`\lVert \phi(q) - \phi(p)\rVert^2 = \lVert qq^\top - pp^\top\rVert_F^2 =
    2 - 2\langle q, p\rangle^2 = 2\sin^2 d(q, p)` (docs/design.md, "Real data sits at the cut locus"): unchanged by
    ``q -> -q`` and monotone in the geodesic distance.
    """
    # index_select, not q[..., rows]: the same gather, at a fraction of advanced indexing's cost
    # (forward and backward), which showed in every network call.
    rows, cols = _TRIU_ROW.to(q.device), _TRIU_COL.to(q.device)
    return q.index_select(-1, rows) * q.index_select(-1, cols) * _TRIU_SCALE.to(q)


def random_quaternion(
    *shape: int,
    generator: Optional[torch.Generator] = None,
    dtype: Optional[torch.dtype] = None,
    device: Optional[torch.device] = None,
) -> torch.Tensor:
    """Uniform (Haar) random unit quaternions of shape ``(*shape, 4)``, both hemispheres.

    A standard normal vector in R^4 divided by its norm is uniform on S^3.
    """
    check_device(device)
    g = torch.randn(*shape, 4, generator=generator, dtype=dtype, device=device)
    return qnormalize(g)
