r"""Pose sets: the poses a prior is trained and evaluated on, with where each pose came from.

A :class:`PoseSet` holds ``N`` poses of the ``K`` prior joints (every joint except the one
carrying the global orientation and its fixed ancestors, see
:meth:`~nrdf_manifolds.data.skeleton.Skeleton.prior_joints`) as local rotations
``(N, K, 4)`` float32 ``(w, x, y, z)``, plus the skeleton, joint names, clip and frame of every
pose, the frame rate and the split.

Re-centring: a re-centred set stores :math:`q'_j = \bar r_j \otimes q_j` and its per-joint
references :math:`r_j` (Karcher means), an isometry that :meth:`PoseSet.local_quaternions` undoes
(why: docs/design.md, "Real data sits at the cut locus").

Files are ``.npz`` archives read with ``allow_pickle=False`` (metadata as a JSON string),
written atomically and validated on load: a SHA-256 over the arrays and the metadata
(``meta["sha256"]``, :func:`~nrdf_manifolds.files.arrays_digest`) refuses an edited file, and the
invariants of :class:`PoseSet` (unit quaternions, an identity reference unless re-centred, clip
and frame indices in range, a sane frame rate) are checked.
"""

from __future__ import annotations

import csv
import io
import json
import numbers
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from tqdm import tqdm

from .._version import __version__
from ..checks import check_array, check_finite
from ..errors import InputError, PoseSetError, missing_joints
from ..files import arrays_digest, atomic_path, read_npz, read_npz_meta, read_text_bounded
from ..math.mean import karcher_mean
from ..math.quaternion import canonicalize, identity, qnormalize, recenter, uncenter
from ..math.sphere import sphere_exp, sphere_log
from .amass import BodyModel, load_amass, load_body_model
from .bvh import Motion, load_bvh
from .choices import MAX_FPS
from .skeleton import SMPL_BODY_JOINTS, Skeleton

__all__ = ["PoseSet", "ASSETS", "MAX_FPS", "load_pose_set", "resample", "read_splits", "angle_percentiles", "select_joints"]

PathLike = Union[str, os.PathLike]
_FORMAT = "nrdf_manifolds.PoseSet"
_FORMAT_VERSION = 1
_ASSET_DIR = Path(__file__).resolve().parents[1] / "assets"
#: Largest splits file read (``--splits``; AMASS's lists are tens of KB).
SPLITS_LIMIT = 16 << 20
#: Shipped pose sets, by name (see ``nrdf_manifolds/assets/README.md`` for how they were made).
ASSETS: Tuple[str, ...] = ("body-train", "body-val", "body-test", "hand-train", "hand-val")


def resample(quaternions: torch.Tensor, fps: float, target_fps: float) -> torch.Tensor:
    r"""Resample a clip of rotations ``(F, J, 4)`` from ``fps`` to ``target_fps`` by slerp.

    Frame ``k`` of the result is at time ``k / target_fps``, for every such time within the clip;
    it interpolates the two neighbouring frames along the shortest geodesic of
    :math:`S^3/\{\pm1\}` (:math:`\operatorname{Exp}_{q_0}(s \operatorname{Log}_{q_0} q_1)`).
    """
    if fps <= 0 or target_fps <= 0:
        raise InputError(f"frame rates must be positive, got fps={fps}, target_fps={target_fps}")
    frames = quaternions.shape[0]
    if frames == 0 or abs(fps - target_fps) < 1e-9 * fps:
        return quaternions
    duration = (frames - 1) / fps
    count = int(np.floor(duration * target_fps + 1e-9)) + 1
    position = torch.arange(count, dtype=torch.float64) * (fps / target_fps)
    lo = position.floor().long().clamp(max=frames - 1)
    hi = (lo + 1).clamp(max=frames - 1)
    s = (position - lo).to(quaternions.dtype)[:, None, None]
    q0, q1 = quaternions[lo], quaternions[hi]
    return canonicalize(qnormalize(sphere_exp(q0, s * sphere_log(q0, q1))))


def read_splits(path: PathLike) -> Dict[str, str]:
    """``{file name: split}`` from a tab-separated file with ``file`` and ``split`` columns."""
    path = Path(path)
    text = read_text_bounded(path, PoseSetError, SPLITS_LIMIT)  # a regular file of bounded size: /dev/zero is refused
    try:
        rows = list(csv.DictReader(io.StringIO(text, newline=""), delimiter="\t"))
    except csv.Error as exc:  # e.g. a field over csv's limit of 128 KiB
        raise PoseSetError(f"{path}: not a splits file ({exc})") from None
    if not rows or not {"file", "split"} <= set(rows[0]):
        raise PoseSetError(f"{path}: a splits file needs tab-separated 'file' and 'split' columns")
    return {row["file"]: row["split"] for row in rows}


def angle_percentiles(quaternions: torch.Tensor, q: Sequence[float] = (50, 90, 100)) -> np.ndarray:
    """Percentiles ``q`` of each joint's rotation angle ``2 arccos|w|`` in degrees, ``(K, len(q))``."""
    w = quaternions[..., 0].abs().clamp(max=1).double()
    angles = torch.rad2deg(2 * torch.arccos(w)).reshape(-1, quaternions.shape[-2])
    return np.percentile(angles.numpy(), q, axis=0).T


@dataclass(frozen=True, eq=False)
class PoseSet:
    """``N`` poses of ``K`` prior joints with their provenance.

    Attributes:
        quaternions: ``(N, K, 4)`` float32 local rotations ``(w, x, y, z)``, re-centred when
            :attr:`recentered` (then ``q'_j = conj(reference_j) (x) q_j``).
        skeleton: the kinematic tree the poses belong to (the file's joints less fixed ancestors
            of the orientation joint, e.g. Bandai's ``joint_Root``).
        joint_names: the ``K`` joints of :attr:`quaternions`, in order (a subset of the skeleton).
        clips: names of the source clips; ``clip_ids (N,)`` indexes them.
        frame_ids: ``(N,)`` frame index of each pose in its clip at :attr:`fps`.
        fps: frame rate of :attr:`frame_ids`.
        split: ``"train"``, ``"val"``, ``"test"`` or ``"all"``.
        reference: ``(K, 4)`` re-centring rotations (identity when not re-centred).
        recentered: whether :attr:`quaternions` are re-centred.
        provenance: free-form JSON-serialisable facts: source files, license, tool version.
        display_rotation: ``(4,)`` global orientation used to draw the poses upright (the Karcher
            mean of the orientation joint over the clips); not part of the prior.
    """

    quaternions: torch.Tensor
    skeleton: Skeleton
    joint_names: Tuple[str, ...]
    clips: Tuple[str, ...]
    clip_ids: np.ndarray
    frame_ids: np.ndarray
    fps: float
    split: str = "all"
    reference: Optional[torch.Tensor] = None
    recentered: bool = False
    provenance: Mapping[str, Any] = field(default_factory=dict)
    display_rotation: Optional[torch.Tensor] = None

    def __post_init__(self) -> None:
        # Before any conversion: a cast to float32 or int32 would drop a complex array's imaginary
        # part or turn NaN indices into arbitrary ones (with a mere warning).
        for name in ("quaternions", "reference", "display_rotation", "clip_ids", "frame_ids"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, (np.ndarray, torch.Tensor)) or name.endswith("_ids")):
                check_array(name, value, error=PoseSetError, integer=name.endswith("_ids"), finite=False)
        q = torch.as_tensor(self.quaternions, dtype=torch.float32)
        ref = identity(len(self.joint_names)) if self.reference is None else torch.as_tensor(self.reference, dtype=torch.float32)
        object.__setattr__(self, "quaternions", q)
        object.__setattr__(self, "reference", ref)
        shown = identity() if self.display_rotation is None else torch.as_tensor(self.display_rotation, dtype=torch.float32)
        object.__setattr__(self, "display_rotation", shown)
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        object.__setattr__(self, "clips", tuple(self.clips))
        object.__setattr__(self, "clip_ids", np.asarray(self.clip_ids, dtype=np.int32))
        object.__setattr__(self, "frame_ids", np.asarray(self.frame_ids, dtype=np.int32))
        if isinstance(self.fps, numbers.Real) and not isinstance(self.fps, bool):
            object.__setattr__(self, "fps", float(self.fps))
        problem = self._problem()
        if problem:
            raise PoseSetError(problem)

    # ------------------------------------------------------------------ validation
    def _problem(self) -> Optional[str]:
        q, K = self.quaternions, len(self.joint_names)
        if K == 0:
            return "no joints: a pose set needs at least one prior joint"
        if q.dim() != 3 or q.shape[1:] != (K, 4):
            return f"quaternions should have shape (N, K={K}, 4), got {tuple(q.shape)}"
        if not bool(torch.isfinite(q).all()):
            return "quaternions contain NaN or infinite values"
        off = (torch.linalg.vector_norm(q, dim=-1) - 1).abs()
        if q.numel() and float(off.max()) > 1e-3:
            return f"quaternions are not unit: {int((off > 1e-3).sum())} have | |q| - 1 | > 1e-3"
        ref, shown = self.reference, self.display_rotation
        assert ref is not None and shown is not None  # __post_init__ replaced None by the identity before this check
        if ref.shape != (K, 4) or (K and float((torch.linalg.vector_norm(ref, dim=-1) - 1).abs().max()) > 1e-3):
            return f"reference should be (K={K}, 4) unit quaternions, got shape {tuple(ref.shape)}"
        if not bool(torch.isfinite(ref).all()):
            return "reference contains NaN or infinite values"
        if not self.recentered and float((ref[:, 0].abs() - 1).abs().max()) > 1e-6:
            # What a flipped "recentered" flag looks like: the stored rotations would be taken
            # for BVH rotations and the references never applied.
            return "reference is not the identity but the set is not re-centred (edited metadata?)"
        missing = [n for n in self.joint_names if n not in self.skeleton.names]
        if missing:
            return f"joint_names not in the skeleton: {missing}"
        if len(set(self.joint_names)) != K:
            return "joint_names must be unique"
        N = q.shape[0]
        if self.clip_ids.shape != (N,) or self.frame_ids.shape != (N,):
            return f"clip_ids and frame_ids should have shape ({N},), got {self.clip_ids.shape} and {self.frame_ids.shape}"
        if N and (self.clip_ids.min() < 0 or self.clip_ids.max() >= len(self.clips)):
            return f"clip_ids must index the {len(self.clips)} clips"
        if N and self.frame_ids.min() < 0:
            return "frame_ids must be non-negative"
        if not all(isinstance(c, str) for c in self.clips) or not isinstance(self.split, str):
            return "clips and split must be strings"
        if shown.shape != (4,) or not abs(float(shown.norm()) - 1) <= 1e-3:  # NaN fails
            return f"display_rotation should be one finite unit quaternion (4,), got {shown.tolist() if shown.numel() <= 4 else tuple(shown.shape)}"
        if not isinstance(self.fps, float) or not 0 < self.fps <= MAX_FPS:
            return f"fps must be a number in (0, {MAX_FPS:g}], got {self.fps!r}"
        return None

    # ------------------------------------------------------------------ views
    def __len__(self) -> int:
        return int(self.quaternions.shape[0])

    def __repr__(self) -> str:
        return (
            f"PoseSet({len(self)} poses, K={self.num_joints}, {len(self.clips)} clips, fps={self.fps:g}, "
            f"split={self.split!r}, recentered={self.recentered})"
        )

    @property
    def num_joints(self) -> int:
        """``K``."""
        return len(self.joint_names)

    @property
    def joint_indices(self) -> List[int]:
        """Index in :attr:`skeleton` of each of the :attr:`joint_names`."""
        return self.skeleton.indices(self.joint_names)

    def local_quaternions(self) -> torch.Tensor:
        """``(N, K, 4)`` rotations in the BVH rest-frame convention (re-centring undone)."""
        return self.to_local(self.quaternions)

    def to_local(self, stored: torch.Tensor) -> torch.Tensor:
        """``(..., K, 4)`` rotations in this set's stored frame -> the BVH rest-frame convention
        (:func:`~nrdf_manifolds.math.uncenter` by :attr:`reference`; unchanged when the set is
        not re-centred)."""
        ref = self.reference
        assert ref is not None  # __post_init__ replaced None by the identity
        return uncenter(stored, ref) if self.recentered else stored

    def to_stored(self, local: torch.Tensor) -> torch.Tensor:
        """The inverse of :meth:`to_local`: BVH rest-frame rotations ``(..., K, 4)`` -> this set's
        stored frame, canonicalised (e.g. to save denoised poses back into a copy of the set)."""
        ref = self.reference
        assert ref is not None  # __post_init__ replaced None by the identity
        return recenter(local, ref) if self.recentered else local

    def full_quaternions(self, local: Optional[torch.Tensor] = None) -> torch.Tensor:
        """``(N, J, 4)`` rotations of every skeleton joint: the prior joints' from
        :meth:`local_quaternions` (or ``local``), the identity for the others (global
        orientation and fixed joints), ready for :meth:`Skeleton.forward_kinematics`."""
        local = self.local_quaternions() if local is None else local
        full = identity(*local.shape[:-2], len(self.skeleton), dtype=local.dtype)
        full[..., self.joint_indices, :] = local
        return full

    def positions(self, index: Union[None, int, Sequence[int], slice] = None) -> torch.Tensor:
        """Joint positions ``(n, J, 3)`` by forward kinematics, root at the origin, turned by
        :attr:`display_rotation`."""
        local = self.local_quaternions()
        if index is not None:
            local = local[index] if not isinstance(index, int) else local[index : index + 1]
        full = self.full_quaternions(local)
        shown = self.display_rotation
        assert shown is not None  # __post_init__ replaced None by the identity
        return self.skeleton.forward_kinematics(full, root_rotations=shown.expand(full.shape[0], 4))

    def subset(self, index: Union[Sequence[int], np.ndarray, slice, torch.Tensor]) -> "PoseSet":
        """The poses at ``index``, everything else shared."""
        idx = torch.as_tensor(np.arange(len(self))[index] if isinstance(index, slice) else index, dtype=torch.long)
        return replace(
            self,
            quaternions=self.quaternions[idx],
            clip_ids=self.clip_ids[idx.numpy()],
            frame_ids=self.frame_ids[idx.numpy()],
        )

    @classmethod
    def concatenate(cls, sets: Sequence["PoseSet"]) -> "PoseSet":
        """One pose set holding the poses of ``sets`` in order (e.g. train and val: the data
        manifold as sampled by all of them, for labelling held-out noise).

        The sets must share the joints, skeleton, frame rate and re-centring; clips are
        concatenated (``clip_ids`` offset), ``split`` joins the splits with ``+`` and
        ``provenance`` lists each set's under ``"concatenated"``; the skeleton (its offsets
        included) is the first set's.
        """
        sets = list(sets)
        if not sets:
            raise PoseSetError("concatenate needs at least one pose set")
        first = sets[0]
        if len(sets) == 1:
            return first
        for s in sets[1:]:
            if s.joint_names != first.joint_names:
                raise PoseSetError(
                    f"cannot concatenate pose sets with different joints ({first.num_joints}: {', '.join(first.joint_names[:3])}... "
                    f"vs {s.num_joints}: {', '.join(s.joint_names[:3])}...)"
                )
            # Bone offsets may differ between recordings (the root's does); the tree may not.
            if list(s.skeleton.names) != list(first.skeleton.names) or list(s.skeleton.parents) != list(first.skeleton.parents):
                raise PoseSetError("cannot concatenate pose sets of different skeletons (joint trees differ)")
            assert s.reference is not None and first.reference is not None  # __post_init__ replaced None by the identity
            if s.recentered != first.recentered or not torch.allclose(s.reference, first.reference, atol=1e-5):
                raise PoseSetError(
                    "cannot concatenate pose sets re-centred differently; re-centre them by one reference (PoseSet.recenter)"
                )
            if s.fps != first.fps:
                raise PoseSetError(f"cannot concatenate pose sets at different frame rates ({first.fps:g} vs {s.fps:g})")
        offsets = np.cumsum([0] + [len(s.clips) for s in sets[:-1]])
        return replace(
            first,
            quaternions=torch.cat([s.quaternions for s in sets]),
            clips=tuple(c for s in sets for c in s.clips),
            clip_ids=np.concatenate([s.clip_ids + o for s, o in zip(sets, offsets)]),
            frame_ids=np.concatenate([s.frame_ids for s in sets]),
            split="+".join(s.split for s in sets),
            provenance={"concatenated": [dict(s.provenance) for s in sets]},
        )

    # ------------------------------------------------------------------ re-centring
    def recenter(self, reference: Optional[torch.Tensor] = None) -> "PoseSet":
        r"""A copy re-centred by ``reference (K, 4)`` (default: the per-joint Karcher mean of the
        set's un-centred rotations): :math:`q'_j = \bar r_j \otimes q_j`, canonicalised."""
        local = self.local_quaternions()
        ref = karcher_mean(local) if reference is None else canonicalize(qnormalize(torch.as_tensor(reference, dtype=torch.float32)))
        if ref.shape != (self.num_joints, 4):
            raise PoseSetError(f"reference should have shape ({self.num_joints}, 4), got {tuple(ref.shape)}")
        centred = recenter(local, ref)
        return replace(self, quaternions=centred, reference=ref, recentered=True)

    def angle_report(self) -> str:
        """Per-joint rotation-angle percentiles (50/90/100, degrees) of the stored and of the input
        file's rotations (BVH or AMASS): how far re-centring moved the data from the 180-degree cut locus."""
        raw = angle_percentiles(self.local_quaternions())
        stored = angle_percentiles(self.quaternions)
        source = str(self.provenance.get("format", "BVH"))
        lines = [
            f"rotation angles in degrees: percentiles 50/90/max of each joint's rotation in the {source} files and as stored "
            "(re-centred: relative to the joint's mean rotation)",
            f"{'joint':<16}{source + ' p50/p90/max':>22}{'stored p50/p90/max':>24}",
        ]
        for name, a, b in zip(self.joint_names, raw, stored):
            lines.append(f"{name:<16}{a[0]:>8.0f}{a[1]:>7.0f}{a[2]:>7.0f}{b[0]:>10.0f}{b[1]:>7.0f}{b[2]:>7.0f}")
        return "\n".join(lines)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_motions(
        cls,
        motions: Sequence[Motion],
        *,
        joint_names: Optional[Sequence[str]] = None,
        fps: Optional[float] = None,
        split: str = "all",
        clip_names: Optional[Sequence[str]] = None,
        provenance: Optional[Mapping[str, Any]] = None,
    ) -> "PoseSet":
        """Stack clips of one skeleton into a pose set of their prior joints.

        Args:
            motions: clips with identical joint names and parents.
            joint_names: the K joints to keep (default: the skeleton's :meth:`prior_joints`).
            fps: resample every clip to this rate (default: the first clip's rate; clips at
                another rate are then resampled to it).
            clip_names: one name per clip (default: the file stems).
        """
        if not motions:
            raise PoseSetError("no motions to build a pose set from")
        first = motions[0].skeleton
        for m in motions[1:]:
            if m.skeleton.names != first.names or m.skeleton.parents != first.parents:
                raise PoseSetError(f"{m.path}: skeleton differs from {motions[0].path}'s; one skeleton per pose set")
        names = list(joint_names) if joint_names is not None else first.prior_joints()
        if not names:
            raise PoseSetError(
                f"{motions[0].path or 'the clip'}: the skeleton has no joint below {first.orientation_joint or 'its root'}: "
                "nothing for a pose prior (a prior models the joints below the global orientation)"
            )
        for m in motions:
            if m.num_frames == 0:
                raise PoseSetError(f"{m.path or 'a clip'}: no frames (Frames: 0)")
        fixed = first.ancestors(first.orientation_joint) if first.orientation_joint else []
        skeleton = first.drop(fixed) if fixed else first
        idx = first.indices(names)
        where = f"{motions[0].path or 'the first clip'}: its frame rate" if fps is None else "fps"
        fps = float(motions[0].fps if fps is None else fps)
        if not 0 < fps <= MAX_FPS:  # NaN too: every comparison with NaN is False
            raise PoseSetError(f"{where} must be in (0, {MAX_FPS:g}] frames per second, got {fps:g}")
        clips = list(clip_names) if clip_names is not None else [Path(m.path).stem if m.path else f"clip{i}" for i, m in enumerate(motions)]
        orient = first.index(first.orientation_joint) if first.orientation_joint else None
        quats, orients, clip_ids, frame_ids = [], [], [], []
        for c, m in enumerate(motions):
            q = resample(m.quaternions, m.fps, fps)
            quats.append(q[:, idx])
            if orient is not None:
                orients.append(q[:, orient])
            clip_ids.append(np.full(q.shape[0], c, dtype=np.int32))
            frame_ids.append(np.arange(q.shape[0], dtype=np.int32))
        return cls(
            quaternions=torch.cat(quats),
            skeleton=skeleton,
            joint_names=tuple(names),
            clips=tuple(clips),
            clip_ids=np.concatenate(clip_ids),
            frame_ids=np.concatenate(frame_ids),
            fps=fps,
            split=split,
            provenance=dict(provenance or {}),
            display_rotation=karcher_mean(torch.cat(orients)) if orients else None,
        )

    @classmethod
    def from_bvh(
        cls,
        paths: Union[PathLike, Iterable[PathLike]],
        *,
        fps: Optional[float] = None,
        split: str = "all",
        recenter: bool = False,
        joint_names: Optional[Sequence[str]] = None,
        progress: bool = False,
        provenance: Optional[Mapping[str, Any]] = None,
    ) -> "PoseSet":
        """Read BVH files (see :func:`~nrdf_manifolds.data.bvh.load_bvh`) into a pose set;
        ``paths`` is one path or several."""
        paths = _path_list(paths)
        _check_fps(fps)
        # leave=False: the bar clears itself, also when a file fails, so an error stays one line.
        with tqdm(paths, desc="reading BVH", unit="file", disable=not progress, leave=False) as bar:
            motions = [load_bvh(p) for p in bar]
        info = {"files": [p.name for p in paths], "library": f"nrdf-manifolds {__version__}"}
        info.update(provenance or {})
        out = cls.from_motions(motions, joint_names=joint_names, fps=fps, split=split, provenance=info)
        return out.recenter() if recenter else out

    @classmethod
    def from_amass(
        cls,
        paths: Union[PathLike, Iterable[PathLike]],
        *,
        body_model: Union[None, PathLike, BodyModel] = None,
        fps: Optional[float] = None,
        split: str = "all",
        recenter: bool = False,
        joint_names: Optional[Sequence[str]] = None,
        clip_names: Optional[Sequence[str]] = None,
        progress: bool = False,
        provenance: Optional[Mapping[str, Any]] = None,
    ) -> "PoseSet":
        """Read AMASS clips (:func:`~nrdf_manifolds.data.amass.load_amass`) into a pose set of
        the 21 SMPL body joints below the pelvis (default ``joint_names``), as the paper's priors.

        Every clip is cut to the 22 body joints first, so SMPL, SMPL-H and SMPL-X clips mix.
        ``body_model`` (an ``.npz`` path or a loaded
        :class:`~nrdf_manifolds.data.amass.BodyModel`, of the clips' kind) gives the skeleton
        the first clip's rest offsets, which drawing the poses needs; without one the offsets
        are unknown and only rotations are stored. ``fps``, ``split``, ``recenter`` as
        :meth:`from_bvh`; ``clip_names`` default the file stems; ``paths`` is one path or several.
        """
        paths = _path_list(paths)
        _check_fps(fps)
        model = body_model
        if body_model is not None and not isinstance(body_model, BodyModel):
            model = load_body_model(body_model)  # read once, not once per clip
        motions = []
        with tqdm(paths, desc="reading AMASS", unit="file", disable=not progress, leave=False) as bar:
            for p in bar:
                m = load_amass(p, body_model=model)
                body = m.skeleton.select(SMPL_BODY_JOINTS)
                motions.append(replace(m, skeleton=body, quaternions=m.quaternions[:, : len(SMPL_BODY_JOINTS)]))
        info = {"files": [p.name for p in paths], "library": f"nrdf-manifolds {__version__}", "format": "AMASS"}
        info.update(provenance or {})
        out = cls.from_motions(motions, joint_names=joint_names, fps=fps, split=split, clip_names=clip_names, provenance=info)
        return out.recenter() if recenter else out

    # ------------------------------------------------------------------ files
    def save(self, path: PathLike) -> Path:
        """Write an ``.npz`` (compressed, no pickled objects) atomically; returns the path."""
        path = Path(path)
        meta = {
            "format": _FORMAT,
            "version": _FORMAT_VERSION,
            "skeleton": self.skeleton.to_dict(),
            "joint_names": list(self.joint_names),
            "clips": list(self.clips),
            "fps": self.fps,
            "split": self.split,
            "recentered": self.recentered,
            "provenance": dict(self.provenance),
        }
        assert self.reference is not None and self.display_rotation is not None  # __post_init__ replaced None by the identity
        # Any: np.savez_compressed's **arrays also matches its allow_pickle: bool, which mypy refuses for arrays
        arrays: Dict[str, Any] = {
            "quaternions": self.quaternions.numpy(),
            "reference": self.reference.numpy(),
            "clip_ids": self.clip_ids,
            "frame_ids": self.frame_ids,
            "display_rotation": self.display_rotation.numpy(),
        }
        meta["sha256"] = arrays_digest(arrays, meta)
        arrays["meta"] = np.array(json.dumps(meta))
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: PathLike) -> "PoseSet":
        """Read and validate a pose set written by :meth:`save` (never unpickles)."""
        path = Path(path)
        arrays = read_npz(path, PoseSetError, "pose set file", ("quaternions", "reference", "clip_ids", "frame_ids", "meta"))
        meta = read_npz_meta(arrays, path, PoseSetError)
        if meta.get("format") != _FORMAT:
            raise PoseSetError(f"{path}: not a pose set (format {meta.get('format')!r})")
        if meta.get("version") != _FORMAT_VERSION:
            raise PoseSetError(f"{path}: unsupported pose set version {meta.get('version')!r}")
        if "sha256" not in meta:
            raise PoseSetError(f"{path}: no checksum (written by an older nrdf-manifolds, or edited); prepare it again with nrdf prepare")
        if arrays_digest({k: v for k, v in arrays.items() if k != "meta"}, meta) != meta["sha256"]:
            raise PoseSetError(f"{path}: its arrays or metadata were edited (checksum does not match)")
        if arrays["quaternions"].ndim != 3 or arrays["quaternions"].shape[0] == 0:
            raise PoseSetError(f"{path}: holds no poses")
        try:
            return cls(
                quaternions=torch.from_numpy(arrays["quaternions"]),
                skeleton=Skeleton.from_dict(meta["skeleton"]),
                joint_names=tuple(meta["joint_names"]),
                clips=tuple(meta["clips"]),
                clip_ids=arrays["clip_ids"],
                frame_ids=arrays["frame_ids"],
                fps=meta["fps"],
                split=str(meta["split"]),
                reference=torch.from_numpy(arrays["reference"]),
                recentered=bool(meta["recentered"]),
                provenance=meta.get("provenance", {}),
                display_rotation=(torch.from_numpy(arrays["display_rotation"]) if "display_rotation" in arrays else None),
            )
        except PoseSetError as exc:
            raise PoseSetError(f"{path}: {exc}") from None
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise PoseSetError(f"{path}: malformed pose set: {exc}") from exc

    @classmethod
    def from_asset(cls, name: str) -> "PoseSet":
        """A shipped pose set by name, one of :data:`ASSETS`."""
        if name not in ASSETS:
            raise PoseSetError(f"unknown pose set asset {name!r}; shipped: {', '.join(ASSETS)}")
        return cls.load(_ASSET_DIR / f"{name}.npz")


def _check_fps(fps: Optional[float]) -> None:
    """A target frame rate, checked before any file is read (``None``: the clips' own)."""
    if fps is not None:
        check_finite("fps", fps, 0, MAX_FPS, lo_open=True, error=PoseSetError)


def _path_list(paths: Union[PathLike, Iterable[PathLike]]) -> List[Path]:
    """One path (a ``str`` or ``os.PathLike``) as a list of one, else every path of ``paths``."""
    if isinstance(paths, (str, os.PathLike)):
        return [Path(paths)]
    return [Path(p) for p in paths]


def load_pose_set(name_or_path: Union[str, os.PathLike]) -> PoseSet:
    """A pose set from a file, or a shipped one by name (``"body-train"`` ...; a file of that
    name in the working folder comes first)."""
    path = Path(name_or_path)
    if not path.exists() and str(name_or_path) in ASSETS:
        return PoseSet.from_asset(str(name_or_path))
    return PoseSet.load(path)


def select_joints(source: Union[Motion, PoseSet], joint_names: Sequence[str]) -> torch.Tensor:
    """Rotations ``(F or N, K, 4)`` of ``joint_names`` from a clip or a pose set, in that order.

    From a :class:`PoseSet`, the BVH-convention rotations (re-centring undone). A missing joint
    raises ``ValueError`` naming it.
    """
    if isinstance(source, PoseSet):
        pos = {n: i for i, n in enumerate(source.joint_names)}
        missing = [n for n in joint_names if n not in pos]
        if missing:
            has = ", ".join(source.joint_names[:4]) + ("..." if len(source.joint_names) > 4 else "")
            raise PoseSetError(
                f"pose set has {len(source.joint_names)} joints ({has}) and {missing_joints(missing, len(joint_names), 'the')}"
            )
        return source.local_quaternions()[:, [pos[n] for n in joint_names]]
    return source.quaternions[:, source.skeleton.indices(joint_names)]
