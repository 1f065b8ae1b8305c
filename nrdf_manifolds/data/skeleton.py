r"""Kinematic trees: joint names, parents, rest offsets, joint groups and forward kinematics.

Conventions
-----------
* Joints are in topological order: ``parents[j] < j`` for every non-root joint, ``-1`` for roots.
  BVH file order satisfies this, and :meth:`Skeleton.select` keeps it.
* ``offsets[j]`` is the rest translation of joint ``j`` in its parent's frame (BVH ``OFFSET``),
  in the file's units (cm for the Bandai Namco body, about 10 cm per unit for the ManipNet hand,
  metres for SMPL). A skeleton may have *unknown* offsets, all NaN (an AMASS clip read without a
  body model, :func:`~nrdf_manifolds.data.amass.load_amass`): everything that needs only the tree
  works, and forward kinematics and bone lengths raise :class:`~nrdf_manifolds.errors.PoseError`
  saying a body model is required.
* Local rotations are unit quaternions ``(w, x, y, z)`` acting on column vectors; forward
  kinematics composes them root to leaf with the Hamilton product of
  :mod:`nrdf_manifolds.math.quaternion`:

  .. math::
      G_j = G_{p(j)} \otimes q_j, \qquad x_j = x_{p(j)} + G_{p(j)}\, o_j\, \bar G_{p(j)}.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, List, Literal, Mapping, Optional, Sequence, Tuple, Union, overload

import numpy as np
import torch

from ..checks import check_array, check_poses
from ..errors import InputError, PoseError
from ..math.quaternion import qmul, qrotate

__all__ = ["Skeleton", "JointRef", "BODY_GROUPS", "HAND_FINGERS", "SMPL_GROUPS", "SMPL_BODY_JOINTS", "SMPL_BODY_PARENTS"]

JointRef = Union[str, int]
_FORMAT = "nrdf_manifolds.Skeleton"
_FORMAT_VERSION = 1

# Joint names of the Bandai Namco Research Motion Datasets 1 and 2 (identical skeletons).
BODY_GROUPS: Dict[str, Tuple[str, ...]] = {
    "left_arm": ("Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L"),
    "right_arm": ("Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R"),
    "left_leg": ("UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L"),
    "right_leg": ("UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"),
    # The Hand_* joints sit at the wrist and Foot_* at the ankle (their children are the tips).
    "wrists": ("Hand_L", "Hand_R"),
    "ankles": ("Foot_L", "Foot_R"),
    "end_effectors": ("Hand_L", "Hand_R", "Foot_L", "Foot_R"),
}
# ManipNet right hand: finger joints are named FINGER_JOINT (e.g. INDEX_PIP_FE).
HAND_FINGERS: Tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")
#: The 22 body joints of SMPL, SMPL-H and SMPL-X, in the models' order (pelvis first).
SMPL_BODY_JOINTS: Tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)  # fmt: skip
#: Their parents: the first 22 entries of SMPL's ``kintree_table[0]`` (-1 for the pelvis).
SMPL_BODY_PARENTS: Tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
#: Joint groups of the SMPL body, as :data:`BODY_GROUPS` for the Bandai body.
SMPL_GROUPS: Dict[str, Tuple[str, ...]] = {
    "left_arm": ("left_collar", "left_shoulder", "left_elbow", "left_wrist"),
    "right_arm": ("right_collar", "right_shoulder", "right_elbow", "right_wrist"),
    "left_leg": ("left_hip", "left_knee", "left_ankle", "left_foot"),
    "right_leg": ("right_hip", "right_knee", "right_ankle", "right_foot"),
    "wrists": ("left_wrist", "right_wrist"),
    "ankles": ("left_ankle", "right_ankle"),
    "end_effectors": ("left_wrist", "right_wrist", "left_ankle", "right_ankle"),
}
_ORIENTATION_JOINT = {"body": "Hips", "hand": "WRIST", "smpl": "pelvis"}
_NO_OFFSETS = (
    "this skeleton's rest offsets are unknown (an AMASS clip read without a body model): a body model is "
    "required for joint positions, e.g. load_amass(path, body_model='smpl_neutral.npz') or nrdf prepare --body-model"
)


#: Largest magnitude of a rest offset (file units: cm for the body): far above any real bone,
#: far below where forward kinematics or a figure's axis limits overflow.
MAX_OFFSET = 1e6


def _as_numpy(x: Any, what: str = "skeleton offsets") -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    check_array(what, np.asarray(x), error=ValueError, finite=False)  # not complex (np.array would drop the imaginary part), not text
    return np.array(x, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A kinematic tree (or forest) of ``J`` joints.

    Attributes:
        names: ``J`` unique joint names.
        parents: ``J`` parent indices, ``-1`` for a root, ``parents[j] < j`` otherwise.
        offsets: ``(J, 3)`` float64 rest offsets, joint in its parent's frame (read-only).
        end_sites: BVH ``End Site`` offsets, ``{parent joint index: (3,) offset}``. End sites are
            not joints (no rotation, not counted in ``J``); they mark tips for drawing.
    """

    names: Tuple[str, ...]
    parents: Tuple[int, ...]
    offsets: np.ndarray
    end_sites: Mapping[int, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        parents = tuple(int(p) for p in self.parents)
        offsets = _as_numpy(self.offsets)
        count = len(names)
        if len(set(names)) != count:
            dup = sorted({n for n in names if names.count(n) > 1})
            raise InputError(f"joint names must be unique, duplicated: {dup}")
        if len(parents) != count:
            raise InputError(f"parents must have {count} entries (one per name), got {len(parents)}")
        for j, p in enumerate(parents):
            # parent < child rules out cycles and lets FK run in one pass.
            if not -1 <= p < j:
                raise InputError(f"parents[{j}] = {p} ({names[j]!r}): each parent must precede its child (-1 for a root)")
        if offsets.shape != (count, 3):
            raise InputError(f"offsets must have shape ({count}, 3), got {offsets.shape}")
        finite = np.isfinite(offsets)
        if not finite.all() and (finite.any() or not np.isnan(offsets).all()):
            # All NaN means "unknown" (see the module docstring); a partial NaN is a bug upstream.
            raise InputError("offsets must be finite, or all NaN for a skeleton whose rest offsets are unknown")
        if finite.all() and offsets.size and float(np.abs(offsets).max()) > MAX_OFFSET:
            raise InputError(f"skeleton offsets must be at most {MAX_OFFSET:g} in magnitude, got {float(np.abs(offsets).max()):.3g}")
        ends: Dict[int, np.ndarray] = {}
        for j, off in dict(self.end_sites).items():
            j = int(j)
            if not 0 <= j < count:
                raise InputError(f"end site parent {j} is not a joint index in [0, {count})")
            arr = _as_numpy(off, f"end site offset of joint {j}")
            if arr.shape != (3,):
                raise InputError(f"end site offset of joint {j} must have shape (3,), got {arr.shape}")
            if not float(np.abs(arr).max()) <= MAX_OFFSET:  # NaN fails too
                raise InputError(f"end site offset of joint {j} must be finite and at most {MAX_OFFSET:g} in magnitude, got {arr.tolist()}")
            arr.setflags(write=False)
            ends[j] = arr
        offsets.setflags(write=False)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "end_sites", ends)

    # ------------------------------------------------------------------ structure
    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        return f"Skeleton({len(self)} joints, kind={self.kind!r}, roots={[self.names[r] for r in self.roots]})"

    @property
    def num_joints(self) -> int:
        """``J``, the number of joints."""
        return len(self.names)

    @property
    def has_offsets(self) -> bool:
        """Whether the rest offsets are known (``False``: all NaN, an AMASS clip read without a
        body model; forward kinematics then raises)."""
        return bool(np.isfinite(self.offsets).all())

    @property
    def roots(self) -> List[int]:
        """Indices of the joints whose parent is ``-1``."""
        return [j for j, p in enumerate(self.parents) if p < 0]

    def index(self, joint: JointRef) -> int:
        """Index of a joint given by name or index; ``ValueError`` if there is no such joint."""
        if isinstance(joint, (int, np.integer)) and not isinstance(joint, bool):
            if not 0 <= int(joint) < len(self):
                raise InputError(f"joint index {joint} out of range for {len(self)} joints")
            return int(joint)
        try:
            return self.names.index(joint)
        except ValueError:
            raise InputError(f"unknown joint {joint!r}; joints are {list(self.names)}") from None

    def indices(self, joints: Iterable[JointRef]) -> List[int]:
        """Indices of several joints, in the order given."""
        return [self.index(j) for j in joints]

    def children(self, joint: JointRef) -> List[int]:
        """Indices of the direct children of ``joint``."""
        j = self.index(joint)
        return [c for c, p in enumerate(self.parents) if p == j]

    def fill_rotations(self, local: torch.Tensor, joints: Sequence[JointRef]) -> torch.Tensor:
        """``(..., J, 4)`` local rotations of every joint: ``local (..., K, 4)`` for ``joints`` (K
        names or indices, in ``local``'s order), the identity ``(1, 0, 0, 0)`` for the others;
        differentiable in ``local`` (no in-place write), ready for :meth:`forward_kinematics`."""
        idx = self.indices(joints)
        if local.shape[-2] != len(idx):
            raise PoseError(f"local has {local.shape[-2]} joints, joints names {len(idx)}")
        eye = torch.zeros(4, dtype=local.dtype, device=local.device)
        eye[0] = 1
        columns = [eye.expand(*local.shape[:-2], 4)] * len(self)
        for k, j in enumerate(idx):
            columns[j] = local[..., k, :]
        return torch.stack(columns, dim=-2)

    def ancestors(self, joint: JointRef) -> List[int]:
        """Indices of the ancestors of ``joint``, nearest first."""
        out = []
        p = self.parents[self.index(joint)]
        while p >= 0:
            out.append(p)
            p = self.parents[p]
        return out

    def select(self, joints: Iterable[JointRef]) -> "Skeleton":
        """The sub-skeleton of the given joints, in this skeleton's order, parents re-indexed.

        A kept joint whose parent is dropped hangs from its nearest kept ancestor (or becomes a
        root) with offset ``o_k + o_{d_1} + ... + o_{d_n}`` summed over the dropped joints between
        them. That equals the full skeleton's geometry only when the dropped joints keep the
        identity rotation (and do not translate), as Bandai's fixed ``joint_Root`` does. End
        sites of dropped joints are dropped.
        """
        keep = self.indices(joints)
        if len(set(keep)) != len(keep):
            raise InputError(f"select got duplicate joints: {list(joints)}")
        keep = sorted(keep)
        new_index = {old: new for new, old in enumerate(keep)}
        parents, offsets = [], []
        for k in keep:
            off = self.offsets[k].copy()
            p = self.parents[k]
            while p >= 0 and p not in new_index:
                off += self.offsets[p]
                p = self.parents[p]
            parents.append(new_index[p] if p >= 0 else -1)
            offsets.append(off)
        ends = {new_index[j]: o for j, o in self.end_sites.items() if j in new_index}
        return Skeleton(tuple(self.names[k] for k in keep), tuple(parents), np.array(offsets).reshape(-1, 3), ends)

    subset = select

    def drop(self, joints: Iterable[JointRef]) -> "Skeleton":
        """:meth:`select` of every joint except the given ones."""
        dropped = set(self.indices(joints))
        return self.select([j for j in range(len(self)) if j not in dropped])

    # ------------------------------------------------------------------ semantics
    @property
    def kind(self) -> str:
        """``'hand'`` (ManipNet names: ``WRIST``, ``THUMB_*``...), ``'body'`` (Bandai names:
        ``Hips``, ``*_L``/``*_R`` limbs), ``'smpl'`` (SMPL-family names: ``pelvis``,
        ``left_hip``...; :data:`SMPL_BODY_JOINTS`) or ``'unknown'``, judged from the joint names."""
        names = set(self.names)
        if {"pelvis", "left_hip", "right_hip"} <= names:
            return "smpl"
        finger_prefixes = tuple(f"{f.upper()}_" for f in HAND_FINGERS)
        if "WRIST" in names or any(n.startswith(finger_prefixes) for n in names):
            return "hand"
        body_names = {n for group in BODY_GROUPS.values() for n in group} | {"Hips"}
        if names & body_names:
            return "body"
        return "unknown"

    @property
    def groups(self) -> Dict[str, Tuple[str, ...]]:
        """Named joint groups, listing only joints present in this skeleton.

        Body: ``left_arm, right_arm, left_leg, right_leg`` (root to tip), ``wrists``
        (``Hand_L, Hand_R``), ``ankles`` (``Foot_L, Foot_R``), ``end_effectors`` (wrists then
        ankles). Hand: ``thumb, index, middle, ring, pinky`` (root to tip) and ``fingertips``, the
        last joint of each finger (the ManipNet End Sites sit at zero offset from it).
        Unknown kinds have no groups.
        """
        kind = self.kind
        if kind in ("body", "smpl"):
            present = set(self.names)
            table = BODY_GROUPS if kind == "body" else SMPL_GROUPS
            return {g: tuple(n for n in ns if n in present) for g, ns in table.items()}
        if kind == "hand":
            out = {f: tuple(n for n in self.names if n.startswith(f"{f.upper()}_")) for f in HAND_FINGERS}
            out["fingertips"] = tuple(out[f][-1] for f in HAND_FINGERS if out[f])
            return out
        return {}

    @property
    def orientation_joint(self) -> Optional[str]:
        """The joint carrying the global orientation: ``Hips`` (body), ``WRIST`` (hand),
        ``pelvis`` (SMPL), else the first root; ``None`` for a body or hand skeleton that does not
        contain it."""
        kind = self.kind
        if kind in _ORIENTATION_JOINT:
            name = _ORIENTATION_JOINT[kind]
            return name if name in self.names else None
        return self.names[0] if self.names else None

    def prior_joints(self) -> List[str]:
        """Names of the joints a pose prior models: all joints except :attr:`orientation_joint`
        and its ancestors (Bandai's fixed ``joint_Root``). 20 for the body, 16 for the hand; for
        SMPL the 21 body joints below the pelvis (as in the paper), hand, jaw and eye joints of
        SMPL-H / SMPL-X left out."""
        orient = self.orientation_joint
        if orient is None:
            return list(self.names)
        if self.kind == "smpl":
            return [n for n in SMPL_BODY_JOINTS[1:] if n in self.names]
        left_out = {self.index(orient), *self.ancestors(orient)}
        return [n for j, n in enumerate(self.names) if j not in left_out]

    # ------------------------------------------------------------------ lengths
    def bone_lengths(self, positions: Union[None, np.ndarray, torch.Tensor] = None) -> Union[np.ndarray, torch.Tensor]:
        """Length of the bone from each joint's parent to the joint, ``0`` for roots.

        Args:
            positions: optional ``(..., J, 3)`` joint positions (array or tensor); without it
                the rest lengths ``|offsets[j]|`` are returned.

        Returns:
            ``(J,)`` float64 array, or ``(..., J)`` of the type of ``positions``.
        """
        if positions is None:
            if not self.has_offsets:
                raise PoseError(_NO_OFFSETS)
            lengths = np.linalg.norm(self.offsets, axis=-1)
            lengths[self.roots] = 0.0
            return lengths
        if tuple(positions.shape[-2:]) != (len(self), 3):
            raise PoseError(f"positions must have shape (..., {len(self)}, 3), got {tuple(positions.shape)}")
        # A root is its own "parent", so its length comes out as exactly 0.
        par = [p if p >= 0 else j for j, p in enumerate(self.parents)]
        diff = positions - positions[..., par, :]
        if isinstance(positions, torch.Tensor):
            return torch.linalg.vector_norm(diff, dim=-1)
        return np.linalg.norm(diff, axis=-1)

    def chain_length(self, joints: Union[str, Sequence[JointRef]]) -> float:
        """Rest length of a chain: the sum of the bone lengths of the listed joints whose parent
        is also listed. A string names a group, e.g. ``chain_length('left_leg')``."""
        if isinstance(joints, str):
            if joints not in self.groups:
                raise InputError(f"unknown group {joints!r}; groups are {list(self.groups)}")
            joints = self.groups[joints]
        idx = set(self.indices(joints))
        lengths = self.bone_lengths()
        return float(sum(lengths[j] for j in idx if self.parents[j] in idx))

    # ------------------------------------------------------------------ kinematics
    # Overloads so that a caller's type checker knows which of the two returns it gets.
    @overload
    def forward_kinematics(
        self,
        quats: torch.Tensor,
        root_positions: Optional[torch.Tensor] = ...,
        root_rotations: Optional[torch.Tensor] = ...,
        *,
        offsets: Optional[torch.Tensor] = ...,
        return_rotations: Literal[False] = ...,
    ) -> torch.Tensor: ...

    @overload
    def forward_kinematics(
        self,
        quats: torch.Tensor,
        root_positions: Optional[torch.Tensor] = ...,
        root_rotations: Optional[torch.Tensor] = ...,
        *,
        offsets: Optional[torch.Tensor] = ...,
        return_rotations: Literal[True],
    ) -> Tuple[torch.Tensor, torch.Tensor]: ...

    @overload
    def forward_kinematics(
        self,
        quats: torch.Tensor,
        root_positions: Optional[torch.Tensor] = ...,
        root_rotations: Optional[torch.Tensor] = ...,
        *,
        offsets: Optional[torch.Tensor] = ...,
        return_rotations: bool,
    ) -> Union[torch.Tensor, Tuple[torch.Tensor, torch.Tensor]]: ...

    def forward_kinematics(
        self,
        quats: torch.Tensor,
        root_positions: Optional[torch.Tensor] = None,
        root_rotations: Optional[torch.Tensor] = None,
        *,
        offsets: Optional[torch.Tensor] = None,
        return_rotations: bool = False,
    ) -> Union[torch.Tensor, Tuple[torch.Tensor, torch.Tensor]]:
        r"""Joint positions from local rotations, differentiable and batched.

        With :math:`p(j)` the parent of ``j``, :math:`q_j` its local rotation and :math:`o_j` its
        offset: :math:`G_j = G_{p(j)} \otimes q_j` and
        :math:`x_j = x_{p(j)} + \mathrm{rotate}(G_{p(j)}, o_j)`. The root has
        :math:`G_r = R \otimes q_r` and :math:`x_r = t`: the posed body is turned by ``R`` about
        its root and the root placed at ``t``.

        Args:
            quats: ``(..., J, 4)`` local unit quaternions ``(w, x, y, z)`` (not re-normalised).
            root_positions: ``t``, ``(..., 3)``; default the root's offset.
            root_rotations: ``R``, ``(..., 4)``; default the identity.
            offsets: ``(..., J, 3)`` per-pose local translations replacing :attr:`offsets`
                (BVH position channels); default the rest offsets.
            return_rotations: also return the global rotations :math:`G`.

        Returns:
            ``(..., J, 3)`` positions in quats' dtype and device, and with ``return_rotations``
            also ``(..., J, 4)`` global rotations. Leading dimensions broadcast.

        Raises:
            PoseError (a ValueError): a shape does not match, the skeleton has several roots, or
                its offsets are unknown and none are given (a body model is required).
        """
        count = len(self)
        check_poses(quats, count, name="quats", finite=False, unit=False)  # the shape alone: the rotations are used as given
        if len(self.roots) != 1:
            raise PoseError(
                f"forward_kinematics needs a single root, this skeleton has {len(self.roots)}: {[self.names[r] for r in self.roots]}"
            )
        if offsets is None and not self.has_offsets:
            raise PoseError(_NO_OFFSETS)
        like: Dict[str, Any] = {"dtype": quats.dtype, "device": quats.device}
        # torch.tensor copies: the stored offsets are a read-only array torch cannot share.
        off = torch.tensor(self.offsets, **like) if offsets is None else torch.as_tensor(offsets, **like)
        if off.ndim < 2 or tuple(off.shape[-2:]) != (count, 3):
            raise PoseError(f"offsets must have shape (..., {count}, 3), got {tuple(off.shape)}")
        shapes = [quats.shape[:-2], off.shape[:-2]]
        if root_positions is not None:
            root_positions = torch.as_tensor(root_positions, **like)
            if root_positions.ndim < 1 or root_positions.shape[-1] != 3:
                raise PoseError(f"root_positions must have shape (..., 3), got {tuple(root_positions.shape)}")
            shapes.append(root_positions.shape[:-1])
        if root_rotations is not None:
            root_rotations = torch.as_tensor(root_rotations, **like)
            if root_rotations.ndim < 1 or root_rotations.shape[-1] != 4:
                raise PoseError(f"root_rotations must have shape (..., 4), got {tuple(root_rotations.shape)}")
            shapes.append(root_rotations.shape[:-1])
        try:
            batch = torch.broadcast_shapes(*shapes)
        except RuntimeError as exc:
            raise PoseError(
                f"leading dimensions do not broadcast: quats {tuple(quats.shape)}, offsets "
                f"{tuple(off.shape)}, root_positions/root_rotations {[tuple(s) for s in shapes[2:]]}"
            ) from exc

        # One level of the tree at a time (every joint of a level at once: a chain's depth in
        # small ops, not its joint count); tensors per level then one gather back to joint
        # order, as in-place writes into one tensor would break autograd.
        levels = self._levels()
        root = levels[0][0][0]
        q0 = quats[..., root, :]
        g = q0 if root_rotations is None else qmul(root_rotations, q0)
        x = off[..., root, :] if root_positions is None else root_positions
        g_level, x_level = g.expand(*batch, 4)[..., None, :], x.expand(*batch, 3)[..., None, :]
        rot_levels, pos_levels = [g_level], [x_level]
        for joints, parents_in_level in levels[1:]:
            gp, xp = g_level[..., parents_in_level, :], x_level[..., parents_in_level, :]
            g_level = qmul(gp, quats[..., joints, :])
            x_level = xp + qrotate(gp, off[..., joints, :].expand(*batch, len(joints), 3))
            rot_levels.append(g_level)
            pos_levels.append(x_level)
        back = self._level_order()
        positions = torch.cat(pos_levels, dim=-2)[..., back, :]
        if return_rotations:
            return positions, torch.cat(rot_levels, dim=-2)[..., back, :]
        return positions

    def _levels(self) -> List[Tuple[List[int], List[int]]]:
        """The tree by depth: per level its joints and each one's parent's position in the level
        above (cached; a skeleton is immutable)."""
        cached = self.__dict__.get("_levels_cache")
        if cached is None:
            depth = [0] * len(self.parents)
            for j, p in enumerate(self.parents):
                depth[j] = 0 if p < 0 else depth[p] + 1
            cached = []
            for d in range(max(depth) + 1 if depth else 0):
                joints = [j for j in range(len(self.parents)) if depth[j] == d]
                above = cached[-1][0] if cached else []
                cached.append((joints, [above.index(self.parents[j]) for j in joints] if d else []))
            object.__setattr__(self, "_levels_cache", cached)
        return cached

    def _level_order(self) -> List[int]:
        """Position of each joint in the levels concatenated (the gather back to joint order)."""
        order = [j for joints, _ in self._levels() for j in joints]
        where = [0] * len(order)
        for k, j in enumerate(order):
            where[j] = k
        return where

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> Dict[str, Any]:
        """A JSON-serialisable description (plain lists, floats and strings; no pickle)."""
        return {
            "format": _FORMAT,
            "version": _FORMAT_VERSION,
            "names": list(self.names),
            "parents": list(self.parents),
            # null for unknown offsets: JSON has no NaN.
            "offsets": self.offsets.tolist() if self.has_offsets else None,
            "end_sites": [{"parent": j, "offset": o.tolist()} for j, o in sorted(self.end_sites.items())],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Skeleton":
        """Inverse of :meth:`to_dict`; ``ValueError`` on a foreign or newer format."""
        if data.get("format") != _FORMAT:
            raise InputError(f"not a skeleton description: format {data.get('format')!r}, expected {_FORMAT!r}")
        if data.get("version") != _FORMAT_VERSION:
            raise InputError(f"unsupported skeleton format version {data.get('version')!r}")
        try:
            ends = {int(e["parent"]): e["offset"] for e in data.get("end_sites", [])}
            names = tuple(data["names"])
            offsets = np.full((len(names), 3), np.nan) if data["offsets"] is None else np.array(data["offsets"])
            if data["offsets"] is not None and offsets.dtype.kind == "f" and not np.isfinite(offsets).all():
                raise InputError("skeleton offsets must be finite numbers (unknown offsets are stored as null)")
            return cls(names, tuple(data["parents"]), offsets, ends)
        except (KeyError, TypeError, AttributeError) as exc:
            raise InputError(f"malformed skeleton description: {exc!r}") from exc
