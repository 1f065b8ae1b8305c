r"""Evaluation metrics of pose generation and inverse kinematics (paper Sec. 5.2, Tables 2, 3, 5).

* :func:`apd`: Average Pairwise Distance (diversity, cm), over all pairs of poses the mean over
  joints of the Euclidean distance between corresponding joints:
  :math:`\mathrm{APD} = \frac{2}{N(N-1)} \sum_{a<b} \frac1J \sum_j \lVert x_{a,j} - x_{b,j}\rVert`.
* :func:`fid`: Fréchet distance between Gaussians fitted to flattened joint positions (realism
  of the distribution): :math:`\lVert\mu_a - \mu_b\rVert^2 + \operatorname{tr}(\Sigma_a +
  \Sigma_b - 2 (\Sigma_a^{1/2}\Sigma_b\Sigma_a^{1/2})^{1/2})`, in the squared unit of the
  positions (the paper's SMPL positions are in metres).
* :func:`dnn`: :math:`d_\mathrm{NN}(\theta) = \min_{\theta' \in \mathcal D} d(\theta, \theta')`,
  the geodesic distance to the nearest data pose (rad), by exhaustive search.
* :func:`mpjpe`: mean per-joint position error between two sets of positions.

Units. :func:`positions_cm` turns local rotations into joint positions in centimetres by forward
kinematics with the root at the origin. Skeleton offsets are in the BVH file's units:
centimetres for the Bandai Namco body (the data's README; the thighs and shins are 39 and 41
units long), **decimetres** for the ManipNet hand. The hand's unit is not documented; it is
inferred from anatomy (index finger: metacarpal 1.08, proximal phalanx 0.43, middle phalanx 0.27
units, against typical adult lengths of about 8, 4 and 2.5 cm from the wrist centre) and from the
wrist's root motion (a few units over a table-top manipulation), so 1 unit = 10 cm
(:data:`UNIT_CM`).

Dependencies: this module uses only :mod:`~nrdf_manifolds.data`, :mod:`~nrdf_manifolds.labels.knn`
and :mod:`~nrdf_manifolds.math`.
"""

from __future__ import annotations

from typing import Dict, Optional, Sequence, Union

import numpy as np
import torch

from ..checks import check_poses
from ..data.skeleton import Skeleton
from ..data.units import length_unit
from ..errors import InputError, PoseError
from ..math.choices import DEFAULT_POSE_NORM

__all__ = ["UNIT_CM", "unit_cm", "positions_cm", "apd", "fid", "dnn", "mpjpe"]

#: Centimetres per skeleton offset unit, by :attr:`Skeleton.kind` (module docstring).
UNIT_CM: Dict[str, float] = {"body": 1.0, "hand": 10.0, "smpl": 100.0}

ArrayLike = Union[np.ndarray, torch.Tensor]


def unit_cm(skeleton: Skeleton) -> float:
    """Centimetres per offset unit of ``skeleton``: :data:`UNIT_CM` by its kind where its size
    agrees, else estimated from its size (:func:`~nrdf_manifolds.data.units.length_unit`, which
    also says how it decided).

    Raises ``ValueError`` when the offsets are unknown and the kind gives no unit (pass ``unit_cm=`` explicitly then).
    """
    return length_unit(skeleton).cm


def positions_cm(
    skeleton: Skeleton,
    joint_names: Sequence[str],
    local: torch.Tensor,
    *,
    root_rotation: Optional[torch.Tensor] = None,
    unit_cm: Optional[float] = None,
) -> torch.Tensor:
    r"""Joint positions ``(..., J, 3)`` in cm of poses given by the rotations of some joints.

    Args:
        skeleton: the full kinematic tree (e.g. ``model.skeleton`` or ``poseset.skeleton``),
            ``J`` joints, one root.
        joint_names: the ``K`` joints ``local`` holds (e.g. ``model.joint_names``).
        local: ``(..., K, 4)`` local unit quaternions ``(w, x, y, z)`` in the BVH rest-frame
            convention (what ``model.select`` gives, re-centring undone).
        root_rotation: ``(..., 4)`` or ``(4,)`` global orientation (default identity); every
            other skeleton joint keeps the identity.
        unit_cm: centimetres per offset unit (default :func:`unit_cm` of the skeleton).

    Returns:
        ``(..., J, 3)`` positions, root at the origin, in ``local``'s dtype; differentiable in
        ``local``.
    """
    joint_names = tuple(joint_names)
    check_poses(local, len(joint_names), name="local", atol=1e-3)
    scale = _unit(skeleton, unit_cm)
    idx = skeleton.indices(joint_names)
    if len(set(idx)) != len(idx):
        raise InputError(f"joint_names has duplicates: {list(joint_names)}")
    full = skeleton.fill_rotations(local, idx)
    root = torch.zeros(3, dtype=local.dtype, device=local.device)
    pos = skeleton.forward_kinematics(full, root_positions=root, root_rotations=root_rotation)
    return pos * scale


def _unit(skeleton: Skeleton, value: Optional[float]) -> float:
    if value is None:
        return unit_cm(skeleton)
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"unit_cm should be a positive number, got {value}")
    return value


def _positions(x: ArrayLike, name: str, min_count: int = 1) -> torch.Tensor:
    """``x`` as a float64 ``(N, J, 3)`` tensor, checked."""
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    if not isinstance(x, torch.Tensor):
        raise PoseError(f"`{name}` should be a tensor or array of shape (N, J, 3), got {type(x).__name__}")
    if x.dim() != 3 or x.shape[-1] != 3 or x.shape[1] == 0:
        raise PoseError(f"`{name}` should have shape (N, J, 3) joint positions, got {tuple(x.shape)}")
    if x.shape[0] < min_count:
        raise PoseError(f"`{name}` needs at least {min_count} poses, got {x.shape[0]}")
    x = x.detach().to(torch.float64)
    if not bool(torch.isfinite(x).all()):
        raise PoseError(f"`{name}` contains NaN or infinite positions")
    return x


def apd(positions: ArrayLike) -> float:
    r"""Average Pairwise Distance of ``positions (N, J, 3)``, ``N >= 2``, in their unit.

    :math:`\frac{2}{N(N-1)} \sum_{a<b} \frac1J \sum_j \lVert x_{a,j} - x_{b,j}\rVert_2`: over all
    unordered pairs of distinct poses, the mean over joints of the Euclidean distance between
    the same joint in the two poses. 0 for identical poses. Computed in float64, one joint at a
    time (``J`` matrices of ``N x N`` distances).
    """
    x = _positions(positions, "positions", min_count=2)
    N, J = x.shape[:2]
    total = x.new_zeros(())
    for j in range(J):
        # Both (a, b) and (b, a), diagonal 0. Direct differences, not the |a|^2 + |b|^2 - 2ab
        # matrix-product form, which loses digits when the poses sit far from the origin.
        total = total + torch.cdist(x[:, j], x[:, j], compute_mode="donot_use_mm_for_euclid_dist").sum()
    return float(total / (N * (N - 1) * J))


def _gaussian(x: torch.Tensor):
    flat = x.reshape(x.shape[0], -1).numpy()
    return flat.mean(0), np.cov(flat, rowvar=False, ddof=1)


def _psd_sqrt(m: np.ndarray) -> np.ndarray:
    """Symmetric square root of a symmetric PSD matrix (negative round-off eigenvalues -> 0)."""
    w, v = np.linalg.eigh((m + m.T) / 2)
    return (v * np.sqrt(np.clip(w, 0, None))) @ v.T


def fid(positions_a: ArrayLike, positions_b: ArrayLike) -> float:
    r"""Fréchet distance between Gaussians fitted to two sets of flattened joint positions.

    Args:
        positions_a, positions_b: ``(N_a, J, 3)`` and ``(N_b, J, 3)`` positions (same ``J``),
            ``N >= 2``; each pose is flattened to ``3J`` numbers.

    Returns:
        :math:`\lVert\mu_a - \mu_b\rVert^2 + \operatorname{tr}\Sigma_a + \operatorname{tr}\Sigma_b
        - 2 \operatorname{tr}(\Sigma_a^{1/2}\Sigma_b\Sigma_a^{1/2})^{1/2}` (unbiased sample
        covariances), in the squared unit of the positions; 0 for identical sets.

    Numerical care: :math:`\operatorname{tr}\sqrt{\Sigma_a\Sigma_b}` (what the usual
    ``scipy.linalg.sqrtm(Sa @ Sb)`` computes, the way of the official code, hynann/NRDF at e7dadbc) equals the trace of the
    symmetric PSD matrix :math:`(\Sigma_a^{1/2}\Sigma_b\Sigma_a^{1/2})^{1/2}`, whose
    eigenvalues are real and non-negative. Computing it with symmetric eigendecompositions
    avoids ``sqrtm``'s complex round-off and its failure on singular products, which are the
    norm here: the root joint sits at the origin in every pose (zero variance) and ``N`` may
    be below ``3J``. Round-off below zero is clipped, and the result is clipped at 0.
    """
    a, b = _positions(positions_a, "positions_a", 2), _positions(positions_b, "positions_b", 2)
    if a.shape[1:] != b.shape[1:]:
        raise PoseError(f"positions_a and positions_b should have the same joints, got {tuple(a.shape)} and {tuple(b.shape)}")
    mu_a, cov_a = _gaussian(a)
    mu_b, cov_b = _gaussian(b)
    root_a = _psd_sqrt(cov_a)
    middle = root_a @ cov_b @ root_a
    tr_covmean = float(np.sqrt(np.clip(np.linalg.eigvalsh((middle + middle.T) / 2), 0, None)).sum())
    diff = mu_a - mu_b
    value = float(diff @ diff + np.trace(cov_a) + np.trace(cov_b) - 2 * tr_covmean)
    return max(value, 0.0)


def dnn(poses: torch.Tensor, data_poses: torch.Tensor, norm: str = DEFAULT_POSE_NORM) -> torch.Tensor:
    r""":math:`d_\mathrm{NN}`: geodesic distance of each pose to its nearest data pose (rad).

    Args:
        poses: ``(N, K, 4)`` unit quaternions ``(w, x, y, z)``, either sign.
        data_poses: ``(M, K, 4)`` the data set :math:`\mathcal D` (e.g. the training poses), in
            the same joint order and convention as ``poses``.
        norm: the pose norm, ``"l2"`` (default, :math:`\sqrt{\sum_j d_j^2}`, the Riemannian
            one), ``"l1"`` (:math:`\sum_j d_j`) or ``"mean"``, with
            :math:`d_j = \arccos|\langle q_j, p_j\rangle|`.

    Returns:
        ``(N,)`` distances in the promoted dtype of the inputs; exact (exhaustive search,
        :func:`~nrdf_manifolds.labels.knn.exact_search`).
    """
    from ..labels.knn import exact_search  # FAISS: loaded on first use, not on import

    distances, _ = exact_search(data_poses, poses, 1, norm=norm)
    return distances[:, 0]


def mpjpe(pred: torch.Tensor, target: torch.Tensor, joints: Union[None, Sequence[int], torch.Tensor] = None) -> torch.Tensor:
    r"""Mean per-joint position error ``(...)`` between positions ``(..., J, 3)``, in their unit.

    :math:`\frac{1}{|S|}\sum_{j \in S} \lVert \hat x_j - x_j \rVert_2` over the joints ``S``:
    ``joints`` as indices (a sequence of ints, each in ``[0, J)``, no duplicates) or a boolean
    mask ``(J,)``; default all joints. Differentiable in ``pred`` (and ``target``); batch
    dimensions broadcast. Take ``.mean()`` for one number over a batch.
    """
    for x, name in ((pred, "pred"), (target, "target")):
        if not isinstance(x, torch.Tensor) or x.dim() < 2 or x.shape[-1] != 3:
            shape = tuple(x.shape) if hasattr(x, "shape") else type(x).__name__
            raise PoseError(f"`{name}` should be a tensor of joint positions (..., J, 3), got {shape}")
    if pred.shape[-2] != target.shape[-2]:
        raise PoseError(f"pred has {pred.shape[-2]} joints, target {target.shape[-2]}")
    J = pred.shape[-2]
    err = torch.linalg.vector_norm(pred - target, dim=-1)
    if joints is None:
        return err.mean(-1)
    if isinstance(joints, torch.Tensor) and joints.dtype == torch.bool:
        if joints.shape != (J,):
            raise InputError(f"a joint mask should have shape ({J},), got {tuple(joints.shape)}")
        if not bool(joints.any()):
            raise InputError("the joint mask selects no joint")
        idx = joints.nonzero().flatten().tolist()
    else:
        idx = torch.as_tensor(joints).flatten().tolist() if isinstance(joints, torch.Tensor) else list(joints)
        if not idx:
            raise InputError("joints selects no joint")
        if any(isinstance(j, bool) or not isinstance(j, (int, np.integer)) for j in idx):
            raise InputError(f"joints should be integer indices or a boolean mask, got {joints!r}")
        bad = [int(j) for j in idx if not 0 <= int(j) < J]
        if bad:
            raise InputError(f"joint indices {bad} out of range for {J} joints")
        if len(set(int(j) for j in idx)) != len(idx):
            raise InputError(f"joints has duplicates: {idx}")
    return err[..., [int(j) for j in idx]].mean(-1)


def procrustes_aligned(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    r"""``pred (..., J, 3)`` moved onto ``target (..., J, 3)`` by the similarity transform
    (rotation, uniform scale, translation) minimising :math:`\sum_j \lVert s R p_j + t - x_j\rVert^2`
    (Umeyama's closed form; proper rotations). The alignment of PA-MPJPE."""
    mp, mt = pred.mean(-2, keepdim=True), target.mean(-2, keepdim=True)
    p, x = pred - mp, target - mt
    cov = p.transpose(-1, -2) @ x  # sum_j p_j x_j^T
    U, S, Vh = torch.linalg.svd(cov)
    d = torch.sign(torch.linalg.det(Vh.transpose(-1, -2) @ U.transpose(-1, -2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    D = torch.ones_like(S)
    D[..., -1] = d
    R = Vh.transpose(-1, -2) @ torch.diag_embed(D) @ U.transpose(-1, -2)
    var = (p * p).sum((-1, -2))
    scale = (S * D).sum(-1) / var.clamp_min(1e-12)
    return scale[..., None, None] * (p @ R.transpose(-1, -2)) + mt


def pa_mpjpe(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``(...)`` MPJPE after :func:`procrustes_aligned` (PA-MPJPE), in the positions' unit."""
    return mpjpe(procrustes_aligned(pred, target), target)


def pck(pred: torch.Tensor, target: torch.Tensor, threshold: float) -> torch.Tensor:
    """``(...)`` share of joints within ``threshold`` (the positions' unit) of the target after
    :func:`procrustes_aligned` (PCK, as reported with PA-MPJPE)."""
    err = torch.linalg.vector_norm(procrustes_aligned(pred, target) - target, dim=-1)
    return (err <= threshold).to(pred.dtype).mean(-1)
