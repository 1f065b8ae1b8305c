r"""Left-right mirroring of poses: a second, equally plausible body for every recorded one.

Reflecting a posed body through its sagittal plane and swapping left and right gives a pose of
the same skeleton that a person could hold. It is a standard augmentation of pose data: it adds
poses a prior has not seen (on the shipped body set the mirrored poses are 0.43 rad, L2, from
their nearest recorded pose at the median) without any pose that is not a body's.

Derivation. Let :math:`M` be the reflection through the sagittal plane of the root's frame and
:math:`m(j)` the partner of joint ``j`` (``Hand_L`` and ``Hand_R``; a joint on the midline is its
own). Joint frames differ between the two sides (a BVH exported from Maya points the left arm's
bones along :math:`+x`, the right arm's along :math:`-x`), so each joint gets an improper
signed permutation :math:`N_j` (a reflection, :math:`\det N_j = -1`) with
:math:`N_{m(j)} = N_j^{-1}`: the mirrored global rotations are
:math:`G'_{m(j)} = M\, G_j\, N_j` with :math:`N_{\mathrm{root}} = M`. Bone offsets then mirror
(:math:`N_p\, o_c = o_{m(c)}` for each child ``c`` of ``p``), and the local rotations follow as

.. math:: L'_{m(j)} = G'^{\top}_{m(p(j))} G'_{m(j)} = N_{p(j)}\, L_j\, N_j,

a per-joint formula that needs no global rotations. Mirroring twice gives the pose back exactly.

How :math:`N_j` is found: the root's from its children's offsets (the one reflection mapping each
child's offset onto its partner's), every other joint's from the data, as the signed permutation
nearest to :math:`\bar L_j^{\top} N_{p(j)} \bar L_{m(j)}` (:math:`\bar L` the per-joint Karcher
mean: a pose set's mean pose is close to its own mirror image), checked against the offsets of the
joint's children. A skeleton without left/right pairs (the right hand) or whose two sides do not
match is refused with the joint named.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, replace
from typing import List, Optional, Sequence, Tuple

import torch

from ..errors import PoseSetError
from ..math.mean import karcher_mean
from ..math.quaternion import from_matrix, to_matrix
from .poseset import PoseSet
from .skeleton import Skeleton

__all__ = ["Mirror", "mirror_of", "mirror_partner", "mirror_pose_set", "with_mirrored"]

#: Largest Frobenius distance between the data's estimate of a joint's reflection and the signed
#: permutation chosen (distinct signed permutations are at least 2 apart).
_MAX_DATA_MISMATCH = 1.0
#: Largest mismatch of a mirrored bone offset, relative to the bone's length.
_MAX_OFFSET_MISMATCH = 0.1


def mirror_partner(name: str) -> str:
    """The joint on the other side of ``name`` by the usual naming conventions (``Hand_L`` /
    ``Hand_R``, ``hand.L``, ``left_wrist`` / ``right_wrist``, ``LeftHand`` / ``RightHand``,
    ``L_Hip`` / ``R_Hip``), or ``name`` itself for a joint on the midline."""
    swaps = (
        (r"_L$", "_R"), (r"_R$", "_L"), (r"\.L$", ".R"), (r"\.R$", ".L"),
        (r"^left_", "right_"), (r"^right_", "left_"), (r"^Left", "Right"), (r"^Right", "Left"),
        (r"^L_", "R_"), (r"^R_", "L_"),
    )  # fmt: skip
    for pattern, other in swaps:
        if re.search(pattern, name):
            return re.sub(pattern, other, name)
    return name


def _reflections() -> torch.Tensor:
    """The 24 signed 3x3 permutation matrices with determinant -1, ``(24, 3, 3)`` float64."""
    out = []
    for perm in itertools.permutations(range(3)):
        p = torch.eye(3, dtype=torch.float64)[list(perm)]
        for signs in itertools.product((1.0, -1.0), repeat=3):
            c = torch.diag(torch.tensor(signs, dtype=torch.float64)) @ p
            if torch.det(c) < 0:
                out.append(c)
    return torch.stack(out)


def _offset_mismatch(candidates: torch.Tensor, offsets: torch.Tensor, pairs: Sequence[Tuple[int, int]]) -> torch.Tensor:
    """Per candidate ``(C,)``: the worst relative error of ``N o_c`` against ``o_{m(c)}``."""
    if not pairs:
        return torch.zeros(candidates.shape[0], dtype=torch.float64)
    src = torch.stack([offsets[c] for c, _ in pairs])  # (P, 3)
    dst = torch.stack([offsets[m] for _, m in pairs])
    scale = torch.maximum(src.norm(dim=-1), dst.norm(dim=-1)).clamp_min(1e-9)
    err = (torch.einsum("cij,pj->cpi", candidates, src) - dst).norm(dim=-1) / scale
    return err.max(dim=-1).values


@dataclass(frozen=True)
class Mirror:
    """The left-right mirror of one skeleton's prior joints.

    Attributes:
        joint_names: the ``K`` prior joints, in the order of the poses it mirrors.
        partners: ``(K,)`` index of each joint's partner among them (itself on the midline).
        parent_reflections: ``(K, 3, 3)`` float64, :math:`N_{p(j)}` for each joint.
        reflections: ``(K, 3, 3)`` float64, :math:`N_j` for each joint.
    """

    joint_names: Tuple[str, ...]
    partners: Tuple[int, ...]
    parent_reflections: torch.Tensor
    reflections: torch.Tensor

    @classmethod
    def fit(cls, skeleton: Skeleton, joint_names: Sequence[str], mean_pose: torch.Tensor) -> "Mirror":
        r"""Find the reflections :math:`N_j` of ``skeleton`` (module docstring).

        Args:
            skeleton: the tree and bone offsets.
            joint_names: the ``K`` prior joints (every joint but the root, which must be their
                common ancestor).
            mean_pose: ``(K, 4)`` local rotations ``(w, x, y, z)`` of a typical pose of
                ``joint_names`` (the Karcher mean of a pose set in the BVH rest-frame convention).

        Raises:
            PoseSetError: no left/right pairs, a joint without its partner, or two sides that
                do not mirror (offsets or mean pose), naming the joint.
        """
        names = list(skeleton.names)
        index = {n: i for i, n in enumerate(names)}
        joint_names = tuple(joint_names)
        if mean_pose.shape != (len(joint_names), 4):
            raise PoseSetError(f"mean_pose must be ({len(joint_names)}, 4) for {len(joint_names)} joints, got {tuple(mean_pose.shape)}")
        partner_name = {n: mirror_partner(n) for n in names}
        if all(p == n for n, p in partner_name.items()):
            raise PoseSetError(
                f"cannot mirror this skeleton: none of its {len(names)} joints has a left/right partner by name (e.g. Hand_L / Hand_R)"
            )
        for n, p in partner_name.items():
            if p not in index:
                raise PoseSetError(f"cannot mirror this skeleton: joint {n!r} has no partner {p!r}")
        prior = {n: k for k, n in enumerate(joint_names)}
        for n in joint_names:
            if partner_name[n] not in prior:
                raise PoseSetError(f"cannot mirror these poses: {n!r} is a prior joint but its partner {partner_name[n]!r} is not")
        parents = list(skeleton.parents)
        offsets = torch.tensor(skeleton.offsets, dtype=torch.float64)
        children = {i: [c for c, p in enumerate(parents) if p == i] for i in range(len(names))}

        def child_pairs(j: int) -> List[Tuple[int, int]]:
            return [(c, index[partner_name[names[c]]]) for c in children[j]]

        candidates = _reflections()
        involutions = torch.stack([c for c in candidates if torch.allclose(c @ c, torch.eye(3, dtype=torch.float64))])
        means = to_matrix(mean_pose.to(torch.float64))
        found: dict = {}
        for j in range(len(names)):  # parents come before children in a Skeleton
            if j in found:
                continue
            m = index[partner_name[names[j]]]
            pool = involutions if m == j else candidates
            offset_err = _offset_mismatch(pool, offsets, child_pairs(j))
            if m != j:  # the partner's children must mirror back under N^-1 = N^T
                offset_err = torch.maximum(offset_err, _offset_mismatch(pool.transpose(-1, -2), offsets, child_pairs(m)))
            ok = offset_err <= _MAX_OFFSET_MISMATCH
            if not bool(ok.any()):
                raise PoseSetError(
                    f"cannot mirror this skeleton: the bones below {names[j]!r} do not mirror those below {names[m]!r} "
                    f"(offsets differ by {float(offset_err.min()):.0%} of their length at best)"
                )
            if names[j] not in prior:
                # The root: only its children's offsets tell; they must tell one reflection.
                if parents[j] != -1:
                    raise PoseSetError(f"cannot mirror these poses: {names[j]!r} is neither a prior joint nor the root")
                if int(ok.sum()) != 1:
                    raise PoseSetError(f"cannot mirror this skeleton: the offsets below the root {names[j]!r} do not fix its mirror plane")
                choice = pool[ok.nonzero()[0, 0]]
            else:
                parent = found[parents[j]]
                estimate = means[prior[names[j]]].T @ parent @ means[prior[names[m]]]
                mismatch = (pool - estimate).flatten(1).norm(dim=-1).masked_fill(~ok, float("inf"))
                best = int(mismatch.argmin())
                if float(mismatch[best]) > _MAX_DATA_MISMATCH:
                    raise PoseSetError(
                        f"cannot mirror these poses: the mean rotation of {names[j]!r} is not the mirror image of {names[m]!r}'s "
                        f"(mismatch {float(mismatch[best]):.2f}, at most {_MAX_DATA_MISMATCH} expected)"
                    )
                choice = pool[best]
            found[j] = choice
            found[m] = choice.T
        partners = tuple(prior[partner_name[n]] for n in joint_names)
        return cls(
            joint_names=joint_names,
            partners=partners,
            parent_reflections=torch.stack([found[parents[index[n]]] for n in joint_names]),
            reflections=torch.stack([found[index[n]] for n in joint_names]),
        )

    def apply(self, local: torch.Tensor) -> torch.Tensor:
        r"""Mirror poses ``(..., K, 4)`` of local rotations ``(w, x, y, z)`` (BVH rest-frame
        convention): :math:`L'_{m(j)} = N_{p(j)} L_j N_j`. Returns ``(..., K, 4)`` in ``local``'s
        dtype, ``w >= 0``; ``apply(apply(x))`` is ``x`` up to sign."""
        if local.shape[-2:] != (len(self.joint_names), 4):
            raise PoseSetError(f"poses to mirror must be (..., {len(self.joint_names)}, 4), got {tuple(local.shape)}")
        r = to_matrix(local.to(torch.float64))
        mirrored = self.parent_reflections @ r @ self.reflections
        out = torch.empty_like(mirrored)
        out[..., list(self.partners), :, :] = mirrored
        return from_matrix(out).to(local.dtype)


def mirror_of(pose_set: PoseSet) -> Mirror:
    """The :class:`Mirror` of a pose set's skeleton, fitted with its mean pose (the re-centring
    reference when the set is re-centred, else the Karcher mean of its poses)."""
    ref = pose_set.reference
    assert ref is not None  # PoseSet.__post_init__ replaced None by the identity
    mean = ref if pose_set.recentered else karcher_mean(pose_set.quaternions)
    return Mirror.fit(pose_set.skeleton, pose_set.joint_names, mean)


def mirror_pose_set(pose_set: PoseSet, mirror: Optional[Mirror] = None) -> PoseSet:
    """The mirror images of a pose set's poses, as a pose set of the same skeleton, joints and
    re-centring (clip names get ``" (mirrored)"``; the provenance says so).

    ``mirror``: default :func:`mirror_of` ``(pose_set)``.
    """
    mirror = mirror_of(pose_set) if mirror is None else mirror
    if tuple(mirror.joint_names) != tuple(pose_set.joint_names):
        raise PoseSetError("the mirror was fitted to other joints than this pose set's")
    local = mirror.apply(pose_set.local_quaternions())
    return replace(
        pose_set,
        quaternions=pose_set.to_stored(local),  # canonical: to_stored and apply both give w >= 0
        clips=tuple(f"{c} (mirrored)" for c in pose_set.clips),
        provenance={"mirrored": dict(pose_set.provenance)},
    )


def with_mirrored(pose_set: PoseSet) -> PoseSet:
    """``pose_set`` followed by its mirror images (:func:`mirror_pose_set`): twice the poses."""
    return PoseSet.concatenate([pose_set, mirror_pose_set(pose_set)])
