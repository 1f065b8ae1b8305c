"""BVH (Biovision Hierarchy) reading and writing with numpy and scipy.

Conventions
-----------
* Rotation channels are Euler angles in degrees, applied as *intrinsic* rotations in the order the
  channels are listed: ``Zrotation Xrotation Yrotation`` is ``R = Rz(z) Rx(x) Ry(y)`` acting on
  column vectors, i.e. ``scipy.spatial.transform.Rotation.from_euler('ZXY', [z, x, y],
  degrees=True)``. Quaternions are returned as ``(w, x, y, z)`` with ``w >= 0``.
* Position channels *replace* the matching component of the joint's ``OFFSET``, for every joint
  that has them, as the format defines them (Bandai Namco's files give every joint six channels;
  their ``Hips`` channels hold the absolute translation, and in some clips the ground marker
  ``joint_Root`` translates too). :meth:`Motion.positions` is the forward kinematics with these
  per-frame translations; ``skeleton.forward_kinematics`` alone uses the rest offsets.
* ``End Site`` blocks are not joints; their offsets go to :attr:`Skeleton.end_sites`.

Why not a PyPI reader: tried on malformed copies of a Bandai clip, ``bvh`` 0.3 silently
returned 66 of 195 declared frames for a truncated file and accepted an unknown channel name;
``bvhio`` 1.5.4 accepted the unknown channel and did not return within 20 s on the truncated
file. Neither reports line numbers. The numpy reader below parses the project's 228 clips
(65 MB) in about 3 s, a third of it in ``Rotation.from_euler``.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from ..errors import BvhError, InputError
from ..files import atomic_path, read_text_bounded
from ..math.quaternion import canonicalize, qconj, qrotate
from .skeleton import JointRef, Skeleton

__all__ = ["Motion", "check_rotation_channels", "load_bvh", "write_bvh"]

PathLike = Union[str, os.PathLike]
_CHANNELS = {f"{axis}{kind}".lower(): f"{axis}{kind}" for axis in "XYZ" for kind in ("position", "rotation")}
_WXYZ = [3, 0, 1, 2]  # scipy's (x, y, z, w) -> (w, x, y, z)
_XYZW = [1, 2, 3, 0]
#: Largest magnitude of an OFFSET or motion value (file units, degrees): far above any real clip
#: (cm, or 1e6 degrees of wound-up rotation), far below float32's range, so nothing parsed is
#: written back as inf.
MAX_VALUE = 1e9
#: Largest BVH file read (a million frames of a 60-joint body are about 1 GB; real clips are MBs).
MAX_BYTES = 1 << 30


@dataclass(frozen=True, eq=False)
class Motion:
    """A BVH clip: skeleton, per-frame local rotations and root translation, plus the raw data.

    Attributes:
        skeleton: all ``J`` joints of the file, in file order.
        quaternions: ``(F, J, 4)`` float32 local rotations ``(w, x, y, z)``, ``w >= 0``; the
            identity for joints without rotation channels.
        root_positions: ``(F, 3)`` float32 world position of joint :attr:`root_index`.
        root_index: the joint whose position channels drive the clip (``Hips`` in Bandai files,
            ``WRIST`` in ManipNet; see :func:`load_bvh`), else the first root.
        frame_time: seconds per frame (``Frame Time:``).
        fps: ``1 / frame_time``, snapped to the nearest integer when within 0.01 % of it
            (files store the frame time rounded, e.g. ``0.0333333``).
        channels: per joint, its channel names in file order (``'Xposition'``, ``'Zrotation'``...).
        values: ``(F, C)`` float64 raw channel values, ``C = sum(len(c) for c in channels)``.
        header: the file's text up to the first motion line, verbatim (used by :func:`write_bvh`).
        path: the file read, if any.
        file_format: ``"bvh"`` (class attribute); an AMASS clip
            (:class:`~nrdf_manifolds.data.amass.AmassMotion`) says ``"amass"``, has no channels
            and is written by :func:`~nrdf_manifolds.data.amass.write_amass`.
    """

    file_format: ClassVar[str] = "bvh"

    skeleton: Skeleton
    quaternions: torch.Tensor
    root_positions: torch.Tensor
    root_index: int
    frame_time: float
    fps: float
    channels: Tuple[Tuple[str, ...], ...]
    values: np.ndarray
    header: str
    path: Optional[Path] = None

    @property
    def num_frames(self) -> int:
        """``F``."""
        return int(self.values.shape[0])

    @property
    def names(self) -> Tuple[str, ...]:
        """Joint names, in file order."""
        return self.skeleton.names

    def channel_columns(self, joint: JointRef) -> Dict[str, int]:
        """Column of each channel of ``joint`` in :attr:`values`, ``{'Zrotation': 3, ...}``."""
        return _channel_columns(self.channels, self.skeleton.index(joint))

    def local_translations(self) -> np.ndarray:
        """``(F, J, 3)`` float64 local translations: offsets with position channels substituted."""
        return _local_translations(self.skeleton.offsets, self.values, self.channels)

    def positions(
        self,
        dtype: torch.dtype = torch.float32,
        *,
        quaternions: Optional[torch.Tensor] = None,
        root_positions: Optional[torch.Tensor] = None,
    ) -> torch.Tensor:
        """``(F, J, 3)`` world joint positions: forward kinematics with every joint's per-frame
        translation (its OFFSET with its position channels substituted), as the file defines it.

        Args:
            dtype: of the result (the computation is float64).
            quaternions: ``(F, J, 4)`` local rotations to use instead of the file's (e.g. a
                denoised clip); default the file's, computed in float64 from :attr:`values`.
            root_positions: ``(F, 3)`` world positions of joint :attr:`root_index` (what
                :attr:`root_positions` holds) to place it at; the joints below it move with it,
                the others stay. Default the file's.
        """
        if quaternions is None:
            quats = torch.from_numpy(_euler_to_quaternions(self.values, self.channels))
        else:
            quats = torch.as_tensor(quaternions).detach().to(torch.float64)
            if quats.shape != (self.num_frames, len(self.skeleton), 4):
                raise InputError(f"quaternions must have shape {(self.num_frames, len(self.skeleton), 4)}, got {tuple(quats.shape)}")
        translations = torch.from_numpy(self.local_translations())
        world = self.skeleton.forward_kinematics(quats, offsets=translations)
        if root_positions is not None:
            target = torch.as_tensor(root_positions).detach().to(torch.float64)
            if target.shape != (self.num_frames, 3):
                raise InputError(f"root_positions must have shape {(self.num_frames, 3)}, got {tuple(target.shape)}")
            below = torch.tensor(self._subtree(self.root_index))
            world[:, below] += (target - world[:, self.root_index])[:, None]
        return world.to(dtype)

    def with_rotations(self, quaternions: Union[torch.Tensor, np.ndarray], joints: Optional[Sequence[JointRef]] = None) -> "Motion":
        """A copy of the clip with the rotations of ``joints`` (default all) replaced.

        ``quaternions (F, K, 4)`` ``(w, x, y, z)``, either sign, one per frame and joint. The raw
        channel values are re-encoded exactly as :func:`write_bvh` writes them (each joint's own
        Euler order, degrees rounded to 1e-6), so ``write_bvh(motion.with_rotations(q, joints),
        path)`` writes the same file as ``write_bvh(motion, path, quaternions=q, joints=joints)``.
        Every other channel is untouched.
        """
        values = self.values.copy()
        _replace_rotations(self, values, quaternions, joints)
        idx = list(range(len(self.skeleton))) if joints is None else self.skeleton.indices(joints)
        q = torch.as_tensor(
            np.asarray(quaternions.detach().cpu() if isinstance(quaternions, torch.Tensor) else quaternions), dtype=torch.float32
        )
        rotations = self.quaternions.clone()
        rotations[:, idx] = canonicalize(q / torch.linalg.vector_norm(q, dim=-1, keepdim=True))
        return dataclasses.replace(self, quaternions=rotations, values=values)

    def _subtree(self, joint: int) -> List[int]:
        inside = [joint]
        for j, p in enumerate(self.skeleton.parents):
            if p in inside:  # parents precede children
                inside.append(j)
        return inside


def _channel_columns(channels: Sequence[Tuple[str, ...]], joint: int) -> Dict[str, int]:
    start = sum(len(c) for c in channels[:joint])
    return {name: start + i for i, name in enumerate(channels[joint])}


def _local_translations(offsets: np.ndarray, values: np.ndarray, channels) -> np.ndarray:
    out = np.repeat(offsets[None].astype(np.float64), values.shape[0], axis=0)
    for j in range(len(channels)):
        for name, col in _channel_columns(channels, j).items():
            if name.endswith("position"):
                out[:, j, "XYZ".index(name[0])] = values[:, col]
    return out


def _fail(path: PathLike, line: int, message: str) -> BvhError:
    return BvhError(f"{path}, line {line}: {message}")


def _shorten(text: str, limit: int = 60) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _floats(tokens: Sequence[str], path: PathLike, line: int, what: str) -> List[float]:
    values = []
    for k, tok in enumerate(tokens):
        try:
            value = float(tok)
        except ValueError:
            value = None
        if value is None or not abs(value) <= MAX_VALUE:
            kind = "non-numeric" if value is None else "non-finite" if not np.isfinite(value) else f"out-of-range (|v| > {MAX_VALUE:g})"
            raise _fail(path, line, f"{kind} {what} {tok!r} (value {k + 1} of {len(tokens)})")
        values.append(value)
    return values


class _Node:
    """A ROOT/JOINT (``joint >= 0``) or End Site (``joint = -1``) block while it is parsed."""

    def __init__(self, joint: int, parent: int, line: int, label: str) -> None:
        self.joint, self.parent, self.line, self.label = joint, parent, line, label
        self.offset: Optional[List[float]] = None
        self.channels: Optional[Tuple[str, ...]] = None


def _parse_hierarchy(lines: List[str], path: PathLike):
    """Parse ``HIERARCHY`` up to ``MOTION``; return the skeleton parts and the MOTION line index."""
    names: List[str] = []
    parents: List[int] = []
    nodes: List[_Node] = []  # joints, in file order
    end_sites: Dict[int, List[float]] = {}
    first_line: Dict[str, int] = {}
    stack: List[_Node] = []
    pending: Optional[_Node] = None  # a block header still waiting for its '{'
    seen_hierarchy = False

    for i, raw in enumerate(lines):
        tokens = raw.split()
        if not tokens:
            continue
        line, head = i + 1, tokens[0]
        if not seen_hierarchy:
            if head != "HIERARCHY":
                raise _fail(path, line, f"expected 'HIERARCHY', got {_shorten(raw)!r}")
            seen_hierarchy = True
            continue
        if pending is not None and head != "{":
            raise _fail(path, line, f"expected '{{' to open {pending.label} (line {pending.line})")
        if head in ("ROOT", "JOINT"):
            opens = tokens[-1] == "{" and len(tokens) > 2
            name = " ".join(tokens[1:-1] if opens else tokens[1:])
            if not name:
                raise _fail(path, line, f"{head} without a name")
            if head == "JOINT" and (not stack or stack[-1].joint < 0):
                raise _fail(path, line, f"JOINT {name!r} outside of a joint block")
            if head == "ROOT" and stack:
                raise _fail(path, line, f"ROOT {name!r} inside the block of {stack[-1].label} (missing '}}'?)")
            if name in first_line:
                raise _fail(path, line, f"duplicate joint name {name!r} (first at line {first_line[name]})")
            first_line[name] = line
            parent = stack[-1].joint if stack else -1
            node = _Node(len(names), parent, line, f"joint {name!r}")
            names.append(name)
            parents.append(parent)
            nodes.append(node)
        elif head == "End":
            opens = tokens[-1] == "{" and len(tokens) > 2
            if tokens[1:2] != ["Site"] or len(tokens) != (3 if opens else 2):
                raise _fail(path, line, f"expected 'End Site', got {_shorten(raw)!r}")
            if not stack or stack[-1].joint < 0:
                raise _fail(path, line, "End Site outside of a joint block")
            parent = stack[-1].joint
            if parent in end_sites:
                raise _fail(path, line, f"second End Site under joint {names[parent]!r}")
            node = _Node(-1, parent, line, f"End Site of {names[parent]!r}")
        elif head == "{":
            if pending is None or len(tokens) != 1:
                raise _fail(path, line, "unexpected '{'")
            stack.append(pending)
            pending = None
            continue
        elif head == "}":
            if not stack or len(tokens) != 1:
                raise _fail(path, line, "unmatched '}'" if not stack else f"unexpected {_shorten(raw)!r}")
            node = stack.pop()
            if node.offset is None:
                raise _fail(path, line, f"{node.label} (line {node.line}) has no OFFSET")
            if node.joint < 0:
                end_sites[node.parent] = node.offset
            continue
        elif head in ("OFFSET", "CHANNELS"):
            if not stack:
                raise _fail(path, line, f"{head} outside of a joint block")
            node = stack[-1]
            if head == "OFFSET":
                if node.offset is not None or len(tokens) != 4:
                    raise _fail(path, line, "second OFFSET" if node.offset else "OFFSET needs 3 values")
                node.offset = _floats(tokens[1:], path, line, "OFFSET")
            else:
                node.channels = _parse_channels(tokens, node, path, line)
            continue
        elif head == "MOTION":
            if stack:
                raise _fail(
                    path,
                    line,
                    f"MOTION inside the block of {stack[-1].label} (line {stack[-1].line}): missing '}}'",
                )
            if not names:
                raise _fail(path, line, "MOTION before any ROOT")
            return names, parents, nodes, end_sites, i
        else:
            raise _fail(path, line, f"unexpected {head!r} in HIERARCHY")
        # ROOT / JOINT / End Site: the block opens now or on the next line.
        if opens:
            stack.append(node)
        else:
            pending = node
    last = max(len(lines), 1)
    if pending is not None or stack:
        block = pending or stack[-1]
        raise _fail(path, last, f"file ends inside {block.label} (line {block.line}): missing '}}'")
    if not seen_hierarchy:
        raise _fail(path, last, "empty file: no HIERARCHY")
    raise _fail(path, last, "missing MOTION section")


def _parse_channels(tokens: List[str], node: _Node, path: PathLike, line: int) -> Tuple[str, ...]:
    if node.joint < 0:
        raise _fail(path, line, "CHANNELS inside an End Site")
    if node.channels is not None:
        raise _fail(path, line, f"second CHANNELS for {node.label}")
    try:
        count = int(tokens[1])
    except (IndexError, ValueError):
        raise _fail(path, line, "CHANNELS needs a count") from None
    if count < 0 or len(tokens) != 2 + count:
        raise _fail(path, line, f"CHANNELS says {count} channels but lists {len(tokens) - 2}")
    names = []
    for tok in tokens[2:]:
        name = _CHANNELS.get(tok.lower())
        if name is None:
            raise _fail(path, line, f"unknown channel {tok!r}; expected one of {sorted(_CHANNELS.values())}")
        if name in names:
            raise _fail(path, line, f"channel {name!r} listed twice")
        names.append(name)
    return tuple(names)


def _next_nonblank(lines: List[str], start: int) -> int:
    i = start
    while i < len(lines) and not lines[i].strip():
        i += 1
    return i


def _parse_motion_header(lines: List[str], motion_index: int, path: PathLike) -> Tuple[int, int, float, int]:
    """Read ``Frames:`` and ``Frame Time:``.

    Returns (frames, line of ``Frames:``, frame_time, index of the first data line)."""
    i = _next_nonblank(lines, motion_index + 1)
    tokens = lines[i].split() if i < len(lines) else []
    if len(tokens) != 2 or tokens[0] != "Frames:":
        raise _fail(path, min(i, len(lines) - 1) + 1, f"expected 'Frames: N', got {_shorten(' '.join(tokens))!r}")
    try:
        frames = int(tokens[1])
    except ValueError:
        frames = -1
    if frames < 0:
        raise _fail(path, i + 1, f"bad frame count {tokens[1]!r}")
    frames_line = i + 1
    i = _next_nonblank(lines, i + 1)
    tokens = lines[i].split() if i < len(lines) else []
    if len(tokens) != 3 or tokens[:2] != ["Frame", "Time:"]:
        raise _fail(path, min(i, len(lines) - 1) + 1, f"expected 'Frame Time: T', got {_shorten(' '.join(tokens))!r}")
    (frame_time,) = _floats(tokens[2:], path, i + 1, "frame time")
    if frame_time <= 0:
        raise _fail(path, i + 1, f"frame time must be positive, got {frame_time}")
    return frames, frames_line, frame_time, i + 1


def _parse_values(lines: List[str], start: int, frames: int, width: int, path: PathLike, frames_line: int):
    """The ``(frames, width)`` motion block from ``lines[start:]``, checked line by line."""
    end = len(lines)
    while end > start and not lines[end - 1].strip():
        end -= 1
    rows = [ln.split() for ln in lines[start:end]]
    if len(rows) < frames:
        raise _fail(
            path,
            max(end, start),
            f"truncated motion: 'Frames: {frames}' (line {frames_line}) but only {len(rows)} frame lines",
        )
    if len(rows) > frames:
        raise _fail(path, start + frames + 1, f"more motion lines than 'Frames: {frames}' (line {frames_line})")
    lengths = np.fromiter(map(len, rows), dtype=np.int64, count=len(rows))
    bad = np.flatnonzero(lengths != width)
    if bad.size:
        k = int(bad[0])
        raise _fail(path, start + k + 1, f"expected {width} values (sum of CHANNELS), got {lengths[k]}")
    try:
        values = np.array(rows, dtype=np.float64).reshape(frames, width)
    except ValueError:
        values = None
    if values is None or not (np.abs(values) <= MAX_VALUE).all():  # NaN fails too
        for k, row in enumerate(rows):
            _floats(row, path, start + k + 1, "motion value")
        raise _fail(path, start + 1, "unreadable motion values")  # unreachable: _floats raised
    return values


def _euler_to_quaternions(values: np.ndarray, channels: Sequence[Tuple[str, ...]]) -> np.ndarray:
    """``(F, J, 4)`` float64 ``(w, x, y, z)`` from each joint's rotation channels (identity if none)."""
    frames, count = values.shape[0], len(channels)
    quats = np.zeros((frames, count, 4))
    quats[..., 0] = 1.0
    by_order: Dict[str, Tuple[List[int], List[List[int]]]] = {}
    col = 0
    for j, chans in enumerate(channels):
        rot = [(col + k, c[0]) for k, c in enumerate(chans) if c.endswith("rotation")]
        col += len(chans)
        if rot:
            order = "".join(axis for _, axis in rot)  # uppercase = intrinsic, as BVH means it
            joints, cols = by_order.setdefault(order, ([], []))
            joints.append(j)
            cols.append([c for c, _ in rot])
    if frames == 0:
        return quats
    from scipy.spatial.transform import Rotation  # scipy: loaded when a file is read, not on import

    for order, (joints, cols) in by_order.items():
        angles = values[:, np.array(cols)]  # (F, Jg, k)
        xyzw = Rotation.from_euler(order, angles.reshape(-1, len(order)), degrees=True).as_quat()
        quats[:, joints] = xyzw.reshape(frames, len(joints), 4)[..., _WXYZ]
    return quats


def _snap_fps(frame_time: float) -> float:
    fps = 1.0 / frame_time
    nearest = round(fps)
    return float(nearest) if nearest > 0 and abs(fps - nearest) <= 1e-4 * nearest else fps


def load_bvh(path: PathLike) -> Motion:
    """Read a BVH file into a :class:`Motion` (see the module docstring for the conventions).

    Any per-joint channel order and any mix of position and rotation channels is accepted.
    The root translation (:attr:`Motion.root_positions`) is the world position of the joint
    whose position channels drive the clip: the first joint (file order) whose position channels
    vary, followed down through children whose position channels also vary (``Hips`` in Bandai
    files, ``WRIST`` in ManipNet); the file root when no position channel varies (e.g. one
    frame).

    Raises:
        BvhError: the file is malformed; the message names the file and the line.
        BvhError: the file is missing, not a regular file, larger than :data:`MAX_BYTES`, or holds a value beyond :data:`MAX_VALUE`.
    """
    path = Path(path)
    # surrogateescape keeps undecodable bytes, so the writer can copy the header byte for byte.
    text = read_text_bounded(path, BvhError, MAX_BYTES, encoding="utf-8-sig", errors="surrogateescape")
    lines = text.splitlines(keepends=True)
    names, parents, nodes, end_sites, motion_index = _parse_hierarchy(lines, path)
    frames, frames_line, frame_time, data_start = _parse_motion_header(lines, motion_index, path)
    channels = tuple(n.channels or () for n in nodes)
    width = sum(len(c) for c in channels)
    values = _parse_values(lines, data_start, frames, width, path, frames_line)

    skeleton = Skeleton(tuple(names), tuple(parents), np.array([n.offset for n in nodes]), end_sites)
    header = "".join(lines[:data_start])
    if header and not header.endswith(("\n", "\r")):
        header += "\n"
    quats = torch.from_numpy(_euler_to_quaternions(values, channels))
    translations = torch.from_numpy(_local_translations(skeleton.offsets, values, channels))
    root = _moving_joint(skeleton, values, channels)
    if root is None:
        root = skeleton.roots[0]
    if root in skeleton.roots:
        root_positions = translations[:, root]
    else:
        # World position: the ancestors (Bandai's joint_Root) may move or turn.
        chain = sorted([root, *skeleton.ancestors(root)])
        fk = skeleton.select(chain).forward_kinematics(quats[:, chain], offsets=translations[:, chain])
        root_positions = fk[:, -1]
    return Motion(
        skeleton=skeleton,
        quaternions=canonicalize(quats).to(torch.float32),
        root_positions=root_positions.to(torch.float32),
        root_index=root,
        frame_time=frame_time,
        fps=_snap_fps(frame_time),
        channels=channels,
        values=values,
        header=header,
        path=path,
    )


def _moving_joint(skeleton: Skeleton, values: np.ndarray, channels) -> Optional[int]:
    """The joint whose translation drives the clip, or ``None`` when no position channel varies.

    Start at the first joint (file order) whose position channels vary and go down to a child
    whose channels also vary, as long as there is one: the translation then reaches every joint
    below. Bandai files move ``Hips`` and, in four short loops, ``joint_Root`` too (both stay
    unrotated); this picks ``Hips`` either way. "Vary" means a range above 1e-6 of the largest
    offset: Bandai's constant channels wobble by 1e-12 cm of export noise.
    """
    tolerance = 1e-6 * max(float(np.abs(skeleton.offsets).max(initial=0.0)), 1e-12)

    def moves(j: int) -> bool:
        cols = [c for name, c in _channel_columns(channels, j).items() if name.endswith("position")]
        return bool(cols) and bool(np.ptp(values[:, cols], axis=0).max() > tolerance)

    if values.shape[0] == 0:
        return None
    joint = next((j for j in range(len(skeleton)) if moves(j)), None)
    while joint is not None:
        child = next((c for c in skeleton.children(joint) if moves(c)), None)
        if child is None:
            return joint
        joint = child
    return None


def write_bvh(
    source: Union[Motion, PathLike],
    out_path: PathLike,
    quaternions: Union[None, torch.Tensor, np.ndarray] = None,
    joints: Optional[Sequence[JointRef]] = None,
    root_positions: Union[None, torch.Tensor, np.ndarray] = None,
) -> Path:
    """Write a copy of a BVH clip with some joints' rotations (and the root's positions) replaced.

    The header is copied verbatim and every channel not replaced keeps its value (every joint's
    position channels included, so per-joint translations round-trip exactly); replaced
    rotations are written back in each joint's own Euler order, in degrees, rounded to 1e-6
    degree. ``root_positions`` are written into the position channels of
    :attr:`Motion.root_index` as the local translation that puts it there, so that
    ``load_bvh(out).root_positions`` gives them back. The file is written to a temporary file in the destination folder
    and moved into place with :func:`os.replace`, so ``out_path`` is never half-written.

    Args:
        source: a :class:`Motion` or the path of the BVH file to copy.
        out_path: destination (may equal the source path).
        quaternions: ``(F, K, 4)`` local rotations ``(w, x, y, z)`` (either sign), with ``F``
            the clip's frame count; ``None`` writes the clip unchanged.
        joints: the ``K`` joints (names or indices) the quaternions are for; default all ``J``.
        root_positions: ``(F, 3)`` world positions of the root joint (the meaning of
            :attr:`Motion.root_positions`); ``None`` keeps the file's.

    Returns:
        ``out_path`` as a :class:`Path`.

    Raises:
        ValueError: wrong shape, non-finite or zero quaternions, or (:class:`BvhError`) a replaced
            joint without exactly three rotation channels, a root without three position
            channels, a clip that is not BVH (an AMASS clip: write it with
            :func:`~nrdf_manifolds.data.amass.write_amass`).
    """
    motion = source if isinstance(source, Motion) else load_bvh(source)
    if motion.file_format != "bvh":
        raise BvhError(
            f"{motion.path or 'clip'}: an {motion.file_format.upper()} clip has no BVH header or channels to write; "
            f"write it back with write_{motion.file_format}"
        )
    values = motion.values.copy()
    if quaternions is not None:
        _replace_rotations(motion, values, quaternions, joints)
    if root_positions is not None:
        _replace_root_positions(motion, values, root_positions)
    newline = "\r\n" if motion.header.endswith("\r\n") else "\n"
    out_path = Path(out_path)
    with atomic_path(out_path) as tmp:
        with open(tmp, "w", encoding="utf-8", errors="surrogateescape", newline="") as f:
            f.write(motion.header)
            # repr is the shortest text that reads back to the same float: untouched channels
            # survive exactly.
            f.writelines(" ".join(map(repr, row)) + newline for row in values.tolist())
    return out_path


def check_rotation_channels(motion: Motion, joints: Optional[Sequence[JointRef]] = None) -> None:
    """Raise :class:`BvhError` unless each of ``joints`` (default all) has exactly three rotation
    channels, which :func:`write_bvh` needs to write an arbitrary rotation into it. A clip of
    another format (AMASS: axis-angle per joint) holds any rotation, so it always passes."""
    if motion.file_format != "bvh":
        return
    idx = list(range(len(motion.skeleton))) if joints is None else motion.skeleton.indices(joints)
    for j in idx:
        count = sum(name.endswith("rotation") for name in motion.channels[j])
        if count != 3:
            raise BvhError(
                f"{motion.path or 'clip'}: joint {motion.names[j]!r} has {count} rotation channels; only 3-axis "
                "Euler channels can hold an arbitrary rotation"
            )


def _replace_root_positions(motion: Motion, values: np.ndarray, root_positions) -> None:
    target = torch.as_tensor(np.asarray(root_positions, dtype=np.float64))
    if target.shape != (motion.num_frames, 3) or not bool(torch.isfinite(target).all()):
        raise InputError(f"root_positions must be finite, of shape {(motion.num_frames, 3)}, got {tuple(target.shape)}")
    root = motion.root_index
    cols = motion.channel_columns(root)
    names = [f"{axis}position" for axis in "XYZ"]
    if not all(n in cols for n in names):
        raise BvhError(f"{motion.path or 'clip'}: the root joint {motion.names[root]!r} has no X/Y/Z position channels to write")
    parent = motion.skeleton.parents[root]
    if parent < 0:
        local = target
    else:  # the local translation that puts the root at the target, below its (moving) ancestors
        quats = torch.from_numpy(_euler_to_quaternions(values, motion.channels))
        world, rot = motion.skeleton.forward_kinematics(
            quats, offsets=torch.from_numpy(_local_translations(motion.skeleton.offsets, values, motion.channels)), return_rotations=True
        )
        local = qrotate(qconj(rot[:, parent]), target - world[:, parent])
    for k, n in enumerate(names):
        values[:, cols[n]] = local[:, k].numpy()


def _replace_rotations(motion: Motion, values: np.ndarray, quaternions, joints) -> None:
    idx = list(range(len(motion.skeleton))) if joints is None else motion.skeleton.indices(joints)
    if isinstance(quaternions, torch.Tensor):
        quaternions = quaternions.detach().cpu().numpy()
    q = np.asarray(quaternions, dtype=np.float64)
    expected = (motion.num_frames, len(idx), 4)
    if q.shape != expected:
        raise InputError(f"quaternions must have shape {expected} (frames, joints, 4), got {q.shape}")
    norms = np.linalg.norm(q, axis=-1)
    if not np.isfinite(q).all() or (norms == 0).any():
        raise InputError("quaternions must be finite and non-zero")
    check_rotation_channels(motion, idx)
    if motion.num_frames == 0:
        return
    for k, j in enumerate(idx):
        rot = [(c, name[0]) for name, c in motion.channel_columns(j).items() if name.endswith("rotation")]
        order = "".join(axis for _, axis in rot)
        from scipy.spatial.transform import Rotation  # scipy: loaded when a file is written, not on import

        with warnings.catch_warnings():
            # Gimbal lock only makes the angle triple non-unique; the rotation is still exact.
            warnings.filterwarnings("ignore", message="Gimbal lock")
            angles = Rotation.from_quat(q[:, k, _XYZW]).as_euler(order, degrees=True)
        values[:, [c for c, _ in rot]] = np.round(angles, 6)
