"""The files of ``nrdf fit``: the keypoints it reads, the fit it writes, and the BVH of a fit.

Keypoints file (``.npz``, read without pickles, sizes checked first; docs/fitting.md):

============================  ===================  =============================================
array                         shape                meaning
============================  ===================  =============================================
``keypoints``                 ``(T, J, 2)``        pixels ``(u, v)``; NaN allowed where confidence 0
``confidence``                ``(T, J)``           in ``[0, 1]``; 0: missing
``joints``                    ``(J,)`` strings     the skeleton joints the keypoints observe
``intrinsics``                ``(3, 3)``           pinhole intrinsics
``extrinsics`` (optional)     ``(4, 4)``           world-to-camera; default identity
``joint_weights`` (optional)  ``(J,)``             per-joint weights >= 0; default 1
``root_rotation`` (optional)  ``(T, 4)``           known root rotation ``(w, x, y, z)``
``root_translation`` (opt.)   ``(T, 3)``           known root position, skeleton units
``init_rotations`` (optional) ``(T, K, 4)``        a prediction to refine: the prior's joints, local
============================  ===================  =============================================

Fit file (``.npz``): ``rotations (T, K, 4)`` (the prior's joints, local, ``(w, x, y, z)``, the BVH
convention), ``root_rotation (T, 4)``, ``root_translation (T, 3)``, ``positions (T, J, 3)`` (the
keypoint joints in the keypoints file's order, world frame, skeleton units), ``joints (J,)``,
``prior_joints (K,)``, ``reprojection_px (T, J)`` and ``prior_values (T,)`` where there is a prior.
"""

from __future__ import annotations

import dataclasses
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Optional, Sequence, Union

import numpy as np
import torch

from ...data.bvh import Motion, write_bvh
from ...data.skeleton import Skeleton
from ...errors import InputError, KeypointsError, PoseError
from ...files import atomic_path, read_npz
from .camera import PinholeCamera
from .clips import local_root_rotation
from .result import FitResult
from .terms import Keypoints2D, observation_array

__all__ = ["KeypointsError", "KeypointsFile", "read_keypoints", "write_fit", "write_fit_bvh"]

PathLike = Union[str, os.PathLike]


@dataclass(frozen=True)
class KeypointsFile:
    """A validated keypoints file (module docstring): the camera, the observed joints' names,
    the keypoint arrays and the optional known roots and starting poses."""

    path: Path
    camera: PinholeCamera
    joints: tuple
    keypoints: torch.Tensor
    confidence: torch.Tensor
    joint_weights: Optional[torch.Tensor]
    root_rotation: Optional[torch.Tensor]
    root_translation: Optional[torch.Tensor]
    init_rotations: Optional[torch.Tensor]

    @property
    def frames(self) -> int:
        """``T``."""
        return self.keypoints.shape[0]

    def term(self, skeleton: Skeleton, sigma: float = 100.0) -> Keypoints2D:
        """The :class:`~.terms.Keypoints2D` term on ``skeleton``, whose joints must include
        every keypoint joint (an unknown name: a :class:`KeypointsError` listing all of them)."""
        unknown = [n for n in self.joints if n not in skeleton.names]
        if unknown:
            raise KeypointsError(
                f"{self.path}: {len(unknown)} of the {len(self.joints)} keypoint joints are not in the model's skeleton: "
                f"{unknown}; its joints are {list(skeleton.names)}"
            )
        return Keypoints2D.of(self.camera, skeleton.indices(self.joints), self.keypoints, self.confidence, self.joint_weights, sigma)


_KNOWN = (
    "keypoints",
    "confidence",
    "joints",
    "intrinsics",
    "extrinsics",
    "joint_weights",
    "root_rotation",
    "root_translation",
    "init_rotations",
)


def read_keypoints(path: PathLike) -> KeypointsFile:
    """Read and validate a keypoints file (module docstring).

    Raises:
        KeypointsError: one line naming the file and the problem (a missing or unknown array, a
            shape, NaN, a confidence outside ``[0, 1]``, singular intrinsics, duplicate joints).
    """
    path = Path(path)
    arrays = read_npz(path, KeypointsError, "keypoints file", ("keypoints", "confidence", "joints", "intrinsics"))
    unknown = sorted(set(arrays) - set(_KNOWN))
    if unknown:
        raise KeypointsError(f"{path}: unknown arrays {unknown}; a keypoints file holds {', '.join(_KNOWN)}")
    try:
        joints = arrays["joints"]
        if joints.dtype.kind != "U" or joints.ndim != 1 or joints.size == 0:
            raise PoseError(f"joints should be a (J,) array of joint names, got dtype {joints.dtype} shape {joints.shape}")
        names = tuple(str(n) for n in joints)
        if len(set(names)) != len(names):
            raise PoseError(f"joints names some joint twice: {sorted({n for n in names if names.count(n) > 1})}")
        J = len(names)
        kp = observation_array(arrays["keypoints"], (None, J, 2), "keypoints", allow_nan=True)
        T = kp.shape[0]
        if T == 0:
            raise PoseError("keypoints hold no frame")
        conf = observation_array(arrays["confidence"], (T, J), "confidence")
        if bool(((conf < 0) | (conf > 1)).any()):
            raise PoseError(f"confidence should lie in [0, 1], got values in [{float(conf.min()):g}, {float(conf.max()):g}]")
        if bool((torch.isnan(kp).any(-1) & (conf > 0)).any()):
            raise PoseError("keypoints are NaN where their confidence is positive")
        camera = PinholeCamera.of(arrays["intrinsics"], arrays.get("extrinsics"))
        weights = observation_array(arrays["joint_weights"], (J,), "joint_weights") if "joint_weights" in arrays else None
        if weights is not None and bool((weights < 0).any()):
            raise PoseError("joint_weights should be >= 0")
        root_r = observation_array(arrays["root_rotation"], (T, 4), "root_rotation") if "root_rotation" in arrays else None
        if root_r is not None and bool(((torch.linalg.vector_norm(root_r, dim=-1) - 1).abs() > 1e-3).any()):
            raise PoseError("root_rotation should hold unit quaternions (w, x, y, z)")
        root_t = observation_array(arrays["root_translation"], (T, 3), "root_translation") if "root_translation" in arrays else None
        init = observation_array(arrays["init_rotations"], (T, None, 4), "init_rotations") if "init_rotations" in arrays else None
    except PoseError as exc:
        raise KeypointsError(f"{path}: {exc}") from None
    return KeypointsFile(path, camera, names, kp, conf, weights, root_r, root_t, init)


def _npz_atomic(path: Path, arrays: Dict[str, np.ndarray]) -> Path:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)  # type: ignore[arg-type]  # numpy's stub matches a ** dict against allow_pickle: bool
    return path


def write_fit(path: PathLike, result: FitResult, joints: Sequence[str], reprojection_px: Optional[torch.Tensor] = None) -> Path:
    """Write ``result`` as a fit file (module docstring), atomically; ``positions`` are those of
    ``joints`` (the keypoints file's order)."""
    rows = result.skeleton.indices(joints)
    arrays = {
        "rotations": result.poses.numpy().astype(np.float32),
        "root_rotation": result.root_rotations.numpy().astype(np.float32),
        "root_translation": result.root_positions.numpy().astype(np.float32),
        "positions": result.positions[:, rows].numpy().astype(np.float32),
        "joints": np.array(list(joints)),
        "prior_joints": np.array(list(result.joint_names)),
    }
    if reprojection_px is not None:
        arrays["reprojection_px"] = reprojection_px.detach().numpy().astype(np.float32)
    if result.prior_values is not None:
        arrays["prior_values"] = result.prior_values.numpy().astype(np.float32)
    return _npz_atomic(Path(path), arrays)


def _frames_header(header: str, frames: int) -> str:
    out, count = re.subn(r"(?m)^(\s*Frames:\s*)\d+", lambda m: f"{m.group(1)}{frames}", header, count=1)
    if count != 1:
        raise InputError("the BVH template's header has no 'Frames:' line")
    return out


def write_fit_bvh(path: PathLike, result: FitResult, template: Motion) -> Path:
    """Write ``result`` as a BVH clip of ``template``'s skeleton (its header, with the frame
    count of the fit): the prior's joints' fitted rotations, the root's fitted world rotation and
    position, the identity for the model's other joints, and every other channel as in the
    template's first frame.

    Raises:
        NRDFError: the template lacks the model's joints, or its moving root is not the model's root.
    """
    sk = result.skeleton
    missing = [n for n in sk.names if n not in template.skeleton.names]
    if missing:
        raise InputError(f"{template.path}: the BVH template lacks {len(missing)} of the model's joints: {missing}")
    root = sk.names[sk.roots[0]]
    if template.names[template.root_index] != root:
        raise InputError(
            f"{template.path}: the template's root motion drives {template.names[template.root_index]!r}, the model's root is {root!r}"
        )
    T = result.frames
    first = template.values[:1]
    motion = dataclasses.replace(
        template,
        quaternions=template.quaternions[:1].expand(T, -1, -1).clone(),
        root_positions=template.root_positions[:1].expand(T, -1).clone(),
        values=np.repeat(first, T, axis=0),
        header=_frames_header(template.header, T),
    )
    full = sk.fill_rotations(result.poses, result.joint_names).clone()
    full[:, sk.roots[0]] = local_root_rotation(motion, root, result.root_rotations)
    return write_bvh(motion, path, quaternions=full, joints=list(sk.names), root_positions=result.root_positions)
