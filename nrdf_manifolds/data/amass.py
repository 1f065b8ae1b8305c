r"""AMASS clips (SMPL, SMPL-H, SMPL-X axis-angle poses) in and out, and SMPL-family body models.

Conventions
-----------
* An AMASS ``.npz`` holds ``poses (F, 3 J)``: one axis-angle vector per joint (``angle * axis``,
  radians; the rotation of the joint relative to its parent, the SMPL rest pose being the
  identity), ``J = 24`` (SMPL, width 72), ``52`` (SMPL-H, 156) or ``55`` (SMPL-X, 165); ``trans
  (F, 3)`` (metres); ``mocap_framerate`` (SMPL-H releases) or ``mocap_frame_rate`` (SMPL-X);
  ``betas (B,)``; ``gender``. Quaternions are :func:`~nrdf_manifolds.math.from_axis_angle` of
  each vector, ``(w, x, y, z)`` with ``w >= 0``.
* Joint order and names as the models define them: the 22 body joints
  :data:`~nrdf_manifolds.data.skeleton.SMPL_BODY_JOINTS` (``pelvis``, ``left_hip``, ...,
  ``right_wrist``), then SMPL's ``left_hand, right_hand``; SMPL-H's 15 finger joints per hand
  (``left_index1..3, left_middle1..3, left_pinky1..3, left_ring1..3, left_thumb1..3``, then
  ``right_*``); SMPL-X's ``jaw, left_eye, right_eye`` and then the same 30 finger joints. A pose
  prior models the 21 body joints below the pelvis (:meth:`Skeleton.prior_joints`).
* Forward kinematics needs the rest joint positions, which SMPL computes from the body model and
  the clip's shape: :math:`J = R\,(T + S \beta)` with ``R = J_regressor (J, V)``,
  ``T = v_template (V, 3)``, ``S = shapedirs (V, 3, S)``. The skeleton's offsets are then
  ``J_0`` for the pelvis and ``J_j - J_{p(j)}`` below it, and the pelvis is at ``trans + J_0``:
  exactly SMPL's posed joints (pose blend shapes move vertices, not joints). Without a body
  model the offsets are unknown, and everything that needs positions raises
  :class:`~nrdf_manifolds.errors.AmassError` (or ``PoseError`` from the skeleton) saying so.
* Files are read without unpickling (``allow_pickle=False``) and bounded like every reader of the
  library (:func:`~nrdf_manifolds.files.read_npz_members`); arrays the library does not need,
  pickled ones included, are kept as raw bytes, and :func:`write_amass` copies them bit for bit.
"""

from __future__ import annotations

import dataclasses
import io
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from ..checks import check_array
from ..errors import AmassError, InputError
from ..files import read_npy_member, read_npz_members, write_npz_members
from ..math.quaternion import canonicalize, from_axis_angle, to_axis_angle
from .bvh import Motion
from .skeleton import SMPL_BODY_JOINTS, SMPL_BODY_PARENTS, JointRef, Skeleton

__all__ = [
    "AmassMotion",
    "BodyModel",
    "SMPL_JOINTS",
    "SMPLH_JOINTS",
    "SMPLX_JOINTS",
    "SMPL_MODELS",
    "find_amass_files",
    "is_amass_file",
    "load_amass",
    "load_body_model",
    "write_amass",
]

PathLike = Union[str, os.PathLike]
_FINGERS = ("index", "middle", "pinky", "ring", "thumb")  # SMPL-H / MANO order


def _hand(side: str, wrist: int, first: int) -> Tuple[Tuple[str, ...], Tuple[int, ...]]:
    names, parents = [], []
    for f, finger in enumerate(_FINGERS):
        base = first + 3 * f
        names += [f"{side}_{finger}{k}" for k in (1, 2, 3)]
        parents += [wrist, base, base + 1]
    return tuple(names), tuple(parents)


_LEFT, _LEFT_P = _hand("left", 20, 22)
_RIGHT, _RIGHT_P = _hand("right", 21, 37)
_LEFT_X, _LEFT_XP = _hand("left", 20, 25)
_RIGHT_X, _RIGHT_XP = _hand("right", 21, 40)
#: SMPL's 24 joints: the body and one joint per hand.
SMPL_JOINTS: Tuple[str, ...] = SMPL_BODY_JOINTS + ("left_hand", "right_hand")
#: SMPL-H's 52 joints: the body and 15 finger joints per hand.
SMPLH_JOINTS: Tuple[str, ...] = SMPL_BODY_JOINTS + _LEFT + _RIGHT
#: SMPL-X's 55 joints: the body, jaw, eyes and 15 finger joints per hand.
SMPLX_JOINTS: Tuple[str, ...] = SMPL_BODY_JOINTS + ("jaw", "left_eye", "right_eye") + _LEFT_X + _RIGHT_X
#: ``{poses width: (model, joint names, parents)}``; the parents are the models' ``kintree_table[0]``.
SMPL_MODELS: Dict[int, Tuple[str, Tuple[str, ...], Tuple[int, ...]]] = {
    72: ("smpl", SMPL_JOINTS, SMPL_BODY_PARENTS + (20, 21)),
    156: ("smplh", SMPLH_JOINTS, SMPL_BODY_PARENTS + _LEFT_P + _RIGHT_P),
    165: ("smplx", SMPLX_JOINTS, SMPL_BODY_PARENTS + (15, 15, 15) + _LEFT_XP + _RIGHT_XP),
}
_MODEL_NAMES = {"smpl": "SMPL", "smplh": "SMPL-H", "smplx": "SMPL-X"}
# Arrays some AMASS releases (SMPL-X G) store besides `poses`, as copies of its columns; kept
# consistent by write_amass when they were copies in the source.
_SLICES: Dict[str, Dict[str, Tuple[int, int]]] = {
    "smpl": {"root_orient": (0, 3), "pose_body": (3, 66)},
    "smplh": {"root_orient": (0, 3), "pose_body": (3, 66), "pose_hand": (66, 156)},
    "smplx": {"root_orient": (0, 3), "pose_body": (3, 66), "pose_jaw": (66, 69), "pose_eye": (69, 75), "pose_hand": (75, 165)},
}
_FRAME_RATE_KEYS = ("mocap_framerate", "mocap_frame_rate")
#: Largest magnitude of an axis-angle entry (rad): real clips stay within a few pi; beyond this
#: a rotation's angle has no float precision left (1e308 makes the eigen-solvers fail).
MAX_ANGLE = 1e4
#: Largest magnitude of a translation or a body model's vertex, joint-regressor or shape entry (m).
MAX_TRANSLATION = 1e6
#: Largest magnitude of a shape coefficient (real betas are within a few units).
MAX_BETA = 1e3
_NEEDS_MODEL = "a body model is required for joint positions: load_amass(path, body_model='smpl_neutral.npz')"


@dataclass(frozen=True, eq=False)
class BodyModel:
    r"""The parts of an SMPL-family body model that place the joints (nothing else is read).

    Attributes:
        J_regressor: ``(J, V)`` float64 joint regressor (dense).
        v_template: ``(V, 3)`` float64 mean-shape vertices (metres).
        shapedirs: ``(V, 3, S)`` float64 shape blend directions.
        parents: ``J`` parent indices, ``kintree_table[0]`` with the root's entry as ``-1``.
        path: the file read, if any.
    """

    J_regressor: np.ndarray
    v_template: np.ndarray
    shapedirs: np.ndarray
    parents: Tuple[int, ...]
    path: Optional[Path] = None

    @property
    def num_joints(self) -> int:
        """``J``."""
        return int(self.J_regressor.shape[0])

    @property
    def num_betas(self) -> int:
        """``S``, the number of shape coefficients the model has."""
        return int(self.shapedirs.shape[2])

    def joint_positions(self, betas: Union[np.ndarray, Sequence[float], None] = None) -> np.ndarray:
        r"""``(J, 3)`` float64 rest joint positions for shape ``betas``:
        :math:`J = R\,(T + S \beta)`, with the first ``min(S, len(betas))`` coefficients (the
        others count as 0; default the mean shape), as SMPL and AMASS's own code do."""
        beta = np.zeros(self.num_betas)
        if betas is not None:
            given = np.asarray(betas, dtype=np.float64).reshape(-1)
            n = min(self.num_betas, given.size)
            beta[:n] = given[:n]
        return self.J_regressor @ (self.v_template + self.shapedirs @ beta)


def load_body_model(path: PathLike) -> BodyModel:
    """Read an SMPL / SMPL-H / SMPL-X body model from an ``.npz`` (never a pickle).

    Needs the arrays ``J_regressor (J, V)`` (dense), ``v_template (V, 3)``, ``shapedirs (V, 3, S)``
    and ``kintree_table (2, J)``; other arrays (pickled ones included) are not read. AMASS's
    SMPL+H ``model.npz`` files and SMPL-X's ``.npz`` models have them; SMPL's ``.pkl`` needs
    converting (``docs/data.md``, "AMASS input").

    Raises:
        AmassError: not a readable ``.npz``, an array missing, of the wrong shape, NaN, or a
            kinematic tree whose parents do not precede their children.
    """
    path = Path(path)
    members = read_npz_members(path, AmassError, "body model")
    arrays = {
        k: read_npy_member(members, k, path, AmassError, "body model") for k in ("J_regressor", "v_template", "shapedirs", "kintree_table")
    }
    for k, a in arrays.items():
        if a.dtype.kind not in "fiu":
            raise AmassError(f"{path}: body model array {k!r} is not numeric (dtype {a.dtype})")
    reg, template, dirs, tree = (arrays[k] for k in ("J_regressor", "v_template", "shapedirs", "kintree_table"))
    if template.ndim != 2 or template.shape[1] != 3:
        raise AmassError(f"{path}: v_template must have shape (V, 3), got {template.shape}")
    V = template.shape[0]
    if reg.ndim != 2 or reg.shape[1] != V:
        raise AmassError(f"{path}: J_regressor must have shape (J, V={V}) (a dense array), got {reg.shape}")
    J = reg.shape[0]
    if dirs.ndim != 3 or dirs.shape[:2] != (V, 3):
        raise AmassError(f"{path}: shapedirs must have shape (V={V}, 3, S), got {dirs.shape}")
    if tree.shape != (2, J):
        raise AmassError(f"{path}: kintree_table must have shape (2, J={J}), got {tree.shape}")
    for k, a in arrays.items():
        if not np.isfinite(a.astype(np.float64)).all():
            raise AmassError(f"{path}: body model array {k!r} has NaN or infinite values")
        if k != "kintree_table":  # indices (the root's parent may be 2**32 - 1), checked below
            check_array(f"{path}: body model array {k!r}", a, error=AmassError, bound=MAX_TRANSLATION)
    if list(tree[1].astype(np.int64)) != list(range(J)):
        raise AmassError(f"{path}: kintree_table[1] must list the joints 0..{J - 1} in order")
    # The root's parent is stored as -1 or as the uint32 4294967295.
    raw = tree[0].astype(np.int64)
    parents = tuple(-1 if j == 0 else int(p) for j, p in enumerate(raw))
    bad = [j for j, p in enumerate(parents) if j and not 0 <= p < j]
    if bad:
        raise AmassError(f"{path}: kintree_table: the parent of joint {bad[0]} is {parents[bad[0]]}, it must precede it")
    return BodyModel(reg.astype(np.float64), template.astype(np.float64), dirs.astype(np.float64), parents, path)


@dataclass(frozen=True, eq=False)
class AmassMotion(Motion):
    r"""An AMASS clip: a :class:`~nrdf_manifolds.data.bvh.Motion` of an SMPL-family skeleton, and
    the source file's arrays.

    The :class:`Motion` fields mean what they mean for BVH: ``skeleton`` (all ``J`` joints of
    the model, :data:`SMPL_MODELS`; offsets from the body model, unknown (NaN) without one),
    ``quaternions (F, J, 4)`` float32 ``(w, x, y, z)``, ``w >= 0``, ``root_index = 0`` (the
    pelvis), ``fps`` (the file's frame rate, not snapped), ``frame_time = 1 / fps``.
    ``root_positions (F, 3)`` is the pelvis' world position ``trans + J_0`` with a body model, and
    the file's ``trans`` without one (SMPL's translation, which places the pelvis at
    ``trans + J_0(betas)``). There are no BVH channels: ``channels`` are empty, ``values`` is
    ``(F, 0)`` and ``header`` is ``""``; :func:`~nrdf_manifolds.data.bvh.write_bvh` refuses it.

    Attributes:
        model: ``"smpl"``, ``"smplh"`` or ``"smplx"``, from the width of ``poses``.
        poses: ``(F, 3 J)`` the file's axis-angle array, as stored (read-only).
        trans: ``(F, 3)`` the file's translation, as stored (read-only).
        betas: ``(B,)`` float64 shape coefficients (zeros when the file has none).
        gender: the file's ``gender`` (``"male"``, ``"female"``, ``"neutral"``), ``None`` if absent.
        body_model: the body model the offsets came from, if any.
        members: every array of the source file, ``{member name: (raw .npy bytes, zip
            compression)}``, for :func:`write_amass`.
    """

    file_format: ClassVar[str] = "amass"

    model: str = "smpl"
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 72)))
    trans: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    betas: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gender: Optional[str] = None
    body_model: Optional[BodyModel] = None
    members: Mapping[str, Tuple[bytes, int]] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        """``F``."""
        return int(self.poses.shape[0])

    def positions(
        self,
        dtype: torch.dtype = torch.float32,
        *,
        quaternions: Optional[torch.Tensor] = None,
        root_positions: Optional[torch.Tensor] = None,
    ) -> torch.Tensor:
        """``(F, J, 3)`` world joint positions (metres): SMPL's forward kinematics of the rest
        joints of the clip's shape (module docstring), pelvis at ``trans + J_0``.

        Args:
            dtype: of the result (the computation is float64).
            quaternions: ``(F, J, 4)`` local rotations instead of the file's (computed in
                float64 from ``poses``).
            root_positions: ``(F, 3)`` world positions to put the pelvis at instead.

        Raises:
            AmassError: the clip was read without a body model.
        """
        if not self.skeleton.has_offsets:
            raise AmassError(f"{self.path or 'clip'}: {_NEEDS_MODEL}")
        if quaternions is None:
            quats = self._file_quaternions()
        else:
            quats = torch.as_tensor(quaternions).detach().to(torch.float64)
            if quats.shape != (self.num_frames, len(self.skeleton), 4):
                raise InputError(f"quaternions must have shape {(self.num_frames, len(self.skeleton), 4)}, got {tuple(quats.shape)}")
        if root_positions is None:
            root = torch.from_numpy(self.trans.astype(np.float64)) + torch.from_numpy(self.skeleton.offsets[0].copy())
        else:
            root = torch.as_tensor(root_positions).detach().to(torch.float64)
            if root.shape != (self.num_frames, 3):
                raise InputError(f"root_positions must have shape {(self.num_frames, 3)}, got {tuple(root.shape)}")
        return self.skeleton.forward_kinematics(quats, root_positions=root).to(dtype)

    def _file_quaternions(self) -> torch.Tensor:
        aa = torch.from_numpy(self.poses.astype(np.float64)).reshape(self.num_frames, -1, 3)
        return canonicalize(from_axis_angle(aa))

    def with_rotations(self, quaternions: Union[torch.Tensor, np.ndarray], joints: Optional[Sequence[JointRef]] = None) -> "AmassMotion":
        """A copy of the clip with the rotations of ``joints`` (default all) replaced.

        ``quaternions (F, K, 4)`` ``(w, x, y, z)``, either sign. Their axis-angle vectors
        (:func:`~nrdf_manifolds.math.to_axis_angle`, angle in ``[0, pi]``, computed in float64 and
        stored in ``poses``' dtype) replace those joints' columns of ``poses``; every other column
        and array keeps its bits, except the copies of ``poses``' columns some releases store
        (``root_orient``, ``pose_body``, ``pose_hand``, ``pose_jaw``, ``pose_eye``), rewritten
        when they were exact copies in the source. ``write_amass(motion.with_rotations(q,
        joints), path)`` writes what ``write_amass(motion, path, quaternions=q, joints=joints)``
        does.
        """
        idx = list(range(len(self.skeleton))) if joints is None else self.skeleton.indices(joints)
        if isinstance(quaternions, torch.Tensor):
            quaternions = quaternions.detach().cpu().numpy()
        q = np.asarray(quaternions, dtype=np.float64)
        expected = (self.num_frames, len(idx), 4)
        if q.shape != expected:
            raise InputError(f"quaternions must have shape {expected} (frames, joints, 4), got {q.shape}")
        if not np.isfinite(q).all() or (np.linalg.norm(q, axis=-1) == 0).any():
            raise InputError("quaternions must be finite and non-zero")
        aa = to_axis_angle(torch.from_numpy(q)).numpy()
        poses = np.array(self.poses)  # a writable copy in the file's dtype and layout
        for k, j in enumerate(idx):
            poses[:, 3 * j : 3 * j + 3] = aa[:, k]
        members = dict(self.members)
        members["poses.npy"] = (_npy_bytes(poses), members.get("poses.npy", (b"", 0))[1])
        for name, (lo, hi) in _SLICES[self.model].items():
            key = f"{name}.npy"
            if key not in members:
                continue
            try:
                old = np.lib.format.read_array(io.BytesIO(members[key][0]), allow_pickle=False)
            except Exception:  # not a copy of poses we can read: leave it as it is
                continue
            if old.shape == (self.num_frames, hi - lo) and np.array_equal(old, self.poses[:, lo:hi]):
                members[key] = (_npy_bytes(poses[:, lo:hi].astype(old.dtype)), members[key][1])
        rotations = self.quaternions.clone()
        unit = q / np.linalg.norm(q, axis=-1, keepdims=True)
        rotations[:, idx] = canonicalize(torch.from_numpy(unit)).to(torch.float32)
        poses.setflags(write=False)
        return dataclasses.replace(self, quaternions=rotations, poses=poses, members=members)


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def _scalar(members, key: str, path: Path) -> float:
    value = read_npy_member(members, key, path, AmassError, "AMASS file")
    if value.dtype.kind not in "fiu" or value.size != 1:
        raise AmassError(f"{path}: {key!r} must be one number, got shape {value.shape}, dtype {value.dtype}")
    number = float(value.reshape(()))
    if not np.isfinite(number) or number <= 0:
        raise AmassError(f"{path}: {key!r} must be a positive frame rate, got {number}")
    return number


def _gender(members, path: Path) -> Optional[str]:
    if "gender.npy" not in members:
        return None
    try:
        value = read_npy_member(members, "gender", path, AmassError, "AMASS file")
    except AmassError:  # a pickled gender (older exports) is not worth unpickling
        return None
    if value.dtype.kind not in "US" or value.size != 1:
        return None
    item = value.reshape(()).item()
    return item.decode("utf-8", errors="replace") if isinstance(item, bytes) else str(item)


def _lists_poses(path: PathLike) -> Optional[bool]:
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            return "poses.npy" in zf.namelist()
    except (OSError, zipfile.BadZipFile, ValueError):
        return None


def is_amass_file(path: PathLike) -> bool:
    """Whether ``path`` is a readable zip (``.npz``) holding a ``poses`` array: what an AMASS clip
    has and AMASS's ``shape.npz`` / ``*_stagei.npz`` shape files and pose sets lack. Reads the
    zip's directory only."""
    return _lists_poses(path) is True


def find_amass_files(folder: PathLike) -> List[Path]:
    """The AMASS clips under ``folder``, recursively, sorted: every ``*.npz`` with a ``poses``
    array (AMASS's shape-only files and pose sets are skipped), and every unreadable ``*.npz``,
    so that reading it says what is wrong instead of the file silently going missing."""
    return [p for p in sorted(Path(folder).rglob("*.npz")) if p.is_file() and _lists_poses(p) is not False]


def load_amass(path: PathLike, *, body_model: Union[None, PathLike, BodyModel] = None) -> AmassMotion:
    """Read an AMASS ``.npz`` clip (SMPL, SMPL-H or SMPL-X) into an :class:`AmassMotion`.

    Args:
        path: the ``.npz``: ``poses (F, 72 | 156 | 165)`` axis-angle, ``trans (F, 3)``,
            ``mocap_framerate`` or ``mocap_frame_rate``; ``betas (B,)`` and ``gender`` optional
            (module docstring). Read with ``allow_pickle=False``.
        body_model: an SMPL-family body model (``.npz`` path or :class:`BodyModel`) with as many
            joints as the clip (24, 52, 55): it gives the skeleton's offsets for the clip's
            ``betas``, which forward kinematics and :meth:`AmassMotion.positions` need. Without
            one, rotations, :meth:`Skeleton.prior_joints` and pose sets work; positions raise.

    Raises:
        AmassError: not a readable ``.npz``; ``poses``, ``trans`` or the frame rate missing; a
            wrong width or shape; NaN or infinite values; a pickled array among those read; a body
            model whose joints or tree do not fit the clip. The message names the file and array.
    """
    path = Path(path)
    members = read_npz_members(path, AmassError, "AMASS file")
    poses = read_npy_member(members, "poses", path, AmassError, "AMASS file")
    if poses.dtype.kind not in "fiu" or poses.ndim != 2 or poses.shape[1] not in SMPL_MODELS:
        raise AmassError(
            f"{path}: 'poses' must be numeric of shape (F, 72 | 156 | 165) (SMPL, SMPL-H, SMPL-X axis-angle), "
            f"got shape {poses.shape}, dtype {poses.dtype}"
        )
    frames = poses.shape[0]
    if frames == 0:
        raise AmassError(f"{path}: 'poses' has no frames")
    if not np.isfinite(poses).all():
        bad = np.argwhere(~np.isfinite(poses))[0]
        raise AmassError(f"{path}: 'poses' has NaN or infinite values (first at frame {bad[0]}, column {bad[1]})")
    check_array(f"{path}: 'poses'", poses, error=AmassError, bound=MAX_ANGLE)
    trans = read_npy_member(members, "trans", path, AmassError, "AMASS file")
    if trans.dtype.kind not in "fiu" or trans.shape != (frames, 3):
        raise AmassError(f"{path}: 'trans' must be numeric of shape ({frames}, 3), got shape {trans.shape}, dtype {trans.dtype}")
    if not np.isfinite(trans).all():
        raise AmassError(f"{path}: 'trans' has NaN or infinite values")
    check_array(f"{path}: 'trans'", trans, error=AmassError, bound=MAX_TRANSLATION)
    rate_key = next((k for k in _FRAME_RATE_KEYS if f"{k}.npy" in members), None)
    if rate_key is None:
        raise AmassError(f"{path}: no frame rate: an AMASS file has 'mocap_framerate' or 'mocap_frame_rate'")
    fps = _scalar(members, rate_key, path)
    betas = np.zeros(0)
    if "betas.npy" in members:
        betas = read_npy_member(members, "betas", path, AmassError, "AMASS file")
        if betas.dtype.kind not in "fiu" or betas.ndim != 1 or not np.isfinite(betas).all():
            raise AmassError(f"{path}: 'betas' must be a finite vector (B,), got shape {betas.shape}, dtype {betas.dtype}")
        betas = check_array(f"{path}: 'betas'", betas, error=AmassError, bound=MAX_BETA).astype(np.float64)

    model, names, parents = SMPL_MODELS[poses.shape[1]]
    if body_model is None:
        offsets = np.full((len(names), 3), np.nan)
        model_data = None
    else:
        model_data = body_model if isinstance(body_model, BodyModel) else load_body_model(body_model)
        where = model_data.path or "the body model"
        if model_data.num_joints != len(names):
            raise AmassError(
                f"{where}: has {model_data.num_joints} joints, {path.name}'s {_MODEL_NAMES[model]} poses need "
                f"{len(names)} (a {_MODEL_NAMES[model]} body model)"
            )
        if model_data.parents != parents:
            j = next(j for j, (a, b) in enumerate(zip(model_data.parents, parents)) if a != b)
            raise AmassError(
                f"{where}: its kintree_table gives joint {j} ({names[j]}) the parent {model_data.parents[j]}, "
                f"{_MODEL_NAMES[model]} has {parents[j]}"
            )
        rest = model_data.joint_positions(betas)
        offsets = rest - np.where(np.array(parents)[:, None] >= 0, rest[np.maximum(parents, 0)], 0.0)
    skeleton = Skeleton(names, parents, offsets)

    poses.setflags(write=False)
    trans.setflags(write=False)
    quats = canonicalize(from_axis_angle(torch.from_numpy(poses.astype(np.float64)).reshape(frames, -1, 3)))
    root = trans.astype(np.float64) + (offsets[0] if model_data is not None else 0.0)
    return AmassMotion(
        skeleton=skeleton,
        quaternions=quats.to(torch.float32),
        root_positions=torch.from_numpy(root).to(torch.float32),
        root_index=0,
        frame_time=1.0 / fps,
        fps=fps,
        channels=tuple(() for _ in names),
        values=np.zeros((frames, 0)),
        header="",
        path=path,
        model=model,
        poses=poses,
        trans=trans,
        betas=betas,
        gender=_gender(members, path),
        body_model=model_data,
        members=members,
    )


def write_amass(
    source: Union[AmassMotion, PathLike],
    out_path: PathLike,
    quaternions: Union[None, torch.Tensor, np.ndarray] = None,
    joints: Optional[Sequence[JointRef]] = None,
) -> Path:
    """Write a copy of an AMASS clip with some joints' rotations replaced, atomically.

    Every array of the source is copied bit for bit (same bytes, same zip compression, pickled
    ones included), except ``poses``, in which the replaced joints' axis-angle columns are
    rewritten (:meth:`AmassMotion.with_rotations`; the other columns keep their bits), and the
    copies of ``poses``' columns that some releases store (``pose_body``...). The result reads
    with ``np.load(out, allow_pickle=False)`` wherever the source did, and with
    :func:`load_amass`.

    Args:
        source: an :class:`AmassMotion` (e.g. a denoised one) or the path of the file to copy.
        out_path: destination (may equal the source path); written to a temporary file beside
            it and moved into place, so it is never half-written.
        quaternions: ``(F, K, 4)`` local rotations ``(w, x, y, z)`` (either sign); ``None``
            writes the clip as it is.
        joints: the ``K`` joints (names or indices) the quaternions are for; default all ``J``.

    Returns:
        ``out_path`` as a :class:`Path`.
    """
    motion = source if isinstance(source, AmassMotion) else load_amass(source)
    if quaternions is not None:
        motion = motion.with_rotations(quaternions, joints)
    elif joints is not None:
        raise InputError("joints without quaternions: pass the rotations to write")
    return write_npz_members(out_path, motion.members)
