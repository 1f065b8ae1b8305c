r"""The paper's released prior: the official NRDF network (github.com/hynann/NRDF at commit
e7dadbc) rebuilt here, and its checkpoint folders read without unpickling.

``load_prior("official:FOLDER")`` (and ``--model official:FOLDER`` on ``nrdf denoise``,
``generate`` and ``ik``) reads the folder the official README's "Download pre-trained models"
describes, ``FOLDER/config.yaml`` and ``FOLDER/checkpoints/checkpoint_epoch_best.tar``, into an
:class:`OfficialNRDF`, a field for :func:`~nrdf_manifolds.optim.project`,
:class:`~nrdf_manifolds.optim.RDFGrad`, :func:`~nrdf_manifolds.tasks.denoise`,
:func:`~nrdf_manifolds.tasks.generate` and :func:`~nrdf_manifolds.tasks.solve_ik` like
:class:`~nrdf_manifolds.model.NRDF`.

Conventions of the official model (all handled here; an AMASS clip read by
:func:`~nrdf_manifolds.data.load_amass` goes in as it is):

* **Joints**: SMPL's 21 body joints below the pelvis, in SMPL's order (``left_hip``,
  ``right_hip``, ``spine1``, ..., ``right_wrist``: :data:`OFFICIAL_JOINTS`), i.e. the 63 numbers
  of SMPL's ``body_pose``, columns 3 to 65 of AMASS's ``poses``. The global orientation (pelvis),
  hands, jaw and eyes are not modelled.
* **Frame**: each joint's rotation relative to its parent, the SMPL rest pose (T-pose) being the
  identity: what AMASS stores as axis-angle. No re-centring (:attr:`OfficialNRDF.reference` is the
  identity).
* **Quaternions**: ``(w, x, y, z)`` of the axis-angle vector (``w = cos(angle / 2)``), fed to the
  network raw (no features). The network is not antipodally symmetric; the official projection
  keeps every joint at ``w >= 0`` (its ``exp_map`` flips joints with ``w < 0`` after each step),
  so :class:`OfficialNRDF` evaluates each joint at its ``w >= 0`` representative (``w = 0`` kept
  as given): a field on rotations, equal to the official network on ``w >= 0`` inputs, whose
  gradient for a flipped joint is the flipped gradient.
* **Label**: the network was trained to predict the *mean over the 21 joints* of
  :math:`\arccos|\langle q_j, p_j\rangle|` to the nearest training pose (the official
  ``lib/data/gen_data.py``; ``norm="mean"`` of :func:`~nrdf_manifolds.math.pose_distance`), radians.
  So Eq. 8 with step scale :math:`\alpha` moves :math:`\alpha f`, the *mean* joint distance, per
  step: the paper's Eq. 8 settings (``"paper"``) undershoot by a factor between
  :math:`\sqrt{21}` and 21 on this field, the official code runs 200 steps of
  :math:`\alpha = 0.01` (``settings="official-code"``), and the library's default Polyak step
  (:math:`f g / \lVert g\rVert^2`) does not depend on the label's scale.

Architecture (read from ``config.yaml``; paper supplementary C.2): a structure encoder of one
two-layer MLP per joint along the tree ``model.StrEnc.smpl_mapping``, :math:`e_j =
\mathrm{MLP}_j([q_j, e_{p(j)}])` (roots: :math:`\mathrm{MLP}_j(q_j)`), widths ``4 (+6) -> 10
-> 6``, then a distance MLP ``126 -> model.DFNet.dims -> 1`` on the concatenated codes, every
layer followed by ``model.DFNet.act`` / ``model.StrEnc.act`` (``softplus`` with
``beta``, ``relu`` or ``lrelu``; the distance MLP's last activation is the Softplus, or a ReLU
for the other two). The official checkpoint also holds a structure decoder (``dec.*``) that its
forward pass never uses: its shapes are checked and its weights dropped.

The ``.tar`` is read with ``torch.load(weights_only=True, map_location="cpu")`` only: a file whose
pickle needs any object other than tensors, containers and numbers is refused before anything in
it runs (:class:`~nrdf_manifolds.errors.CheckpointError` naming the object).
"""

from __future__ import annotations

import math
import os
import pickle
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch import nn

from ..checks import check_poses
from ..data.skeleton import SMPL_BODY_JOINTS, SMPL_BODY_PARENTS, Skeleton
from ..errors import CheckpointError, PoseError
from ..files import read_text_bounded
from ..math.quaternion import canonicalize, hemisphere_sign
from .field import JointField

__all__ = [
    "CHECKPOINT",
    "CONFIG",
    "OFFICIAL_JOINTS",
    "OFFICIAL_PARENTS",
    "SCHEME",
    "OfficialConfig",
    "OfficialNRDF",
    "load_official",
]

#: The prefix of :func:`~nrdf_manifolds.model.load_prior` names that load an official folder.
SCHEME = "official:"
#: The files of an official checkpoint folder, relative to it.
CONFIG = "config.yaml"
CHECKPOINT = "checkpoints/checkpoint_epoch_best.tar"
#: SMPL's 21 body joints below the pelvis, the official model's joints in its order.
OFFICIAL_JOINTS: Tuple[str, ...] = SMPL_BODY_JOINTS[1:]
#: Their parents among themselves (``-1``: a child of the pelvis): the official
#: ``smpl_mapping``, SMPL's tree shifted by one.
OFFICIAL_PARENTS: Tuple[int, ...] = tuple(p - 1 if p > 0 else -1 for p in SMPL_BODY_PARENTS[1:])
#: Size of a joint's code in the structure encoder, and of the decoder's (fixed by the official code).
CODE = 6
DECODER_CODE = 4
ACTIVATIONS = ("softplus", "relu", "lrelu")
#: Largest ``.tar`` read (the released prior, with its optimiser state, is about 16 MiB).
MAX_CHECKPOINT_BYTES = 1 << 30
#: Largest layer width and weight count a ``config.yaml`` may ask for (the released prior: 1024
#: and 1.37 M), so that an edited one is refused rather than allocated.
MAX_WIDTH = 1 << 16
MAX_PARAMETERS = 1 << 28


@dataclass(frozen=True)
class OfficialConfig:
    """The parts of an official ``config.yaml`` that define the network.

    Attributes:
        parents: ``model.StrEnc.smpl_mapping``, 21 parents within the joints (``-1``: roots).
        dims: ``model.DFNet.dims``, hidden widths of the distance MLP.
        act / beta: ``model.DFNet.act`` and ``beta`` (the Softplus sharpness).
        enc_act / enc_beta: ``model.StrEnc.act`` and ``beta``.
    """

    parents: Tuple[int, ...] = OFFICIAL_PARENTS
    dims: Tuple[int, ...] = (256, 512, 1024, 512, 256, 64)
    act: str = "softplus"
    beta: float = 100.0
    enc_act: str = "softplus"
    enc_beta: float = 100.0

    @property
    def num_joints(self) -> int:
        return len(self.parents)

    @classmethod
    def from_yaml(cls, cfg: object, where: str = CONFIG) -> "OfficialConfig":
        """Validate a parsed ``config.yaml``; a bad or missing entry raises
        :class:`~nrdf_manifolds.errors.CheckpointError` naming its key."""

        def get(*keys: str) -> object:
            node = cfg
            for i, k in enumerate(keys):
                if not isinstance(node, dict) or k not in node:
                    raise CheckpointError(f"{where}: no {'.'.join(keys[: i + 1])} (not an official NRDF config.yaml)")
                node = node[k]
            return node

        def ints(key: Tuple[str, ...]) -> Tuple[int, ...]:
            value = get(*key)
            items = value.split(",") if isinstance(value, str) else value
            try:
                if isinstance(items, (list, tuple)) and not any(isinstance(v, (bool, float)) for v in items):
                    return tuple(int(v) for v in items)
            except (TypeError, ValueError):
                pass
            raise CheckpointError(f"{where}: {'.'.join(key)} must be a comma-separated list of integers, got {value!r}")

        def act(key: Tuple[str, ...]) -> str:
            value = get(*key)
            if value not in ACTIVATIONS:
                raise CheckpointError(f"{where}: {'.'.join(key)} must be one of {ACTIVATIONS}, got {value!r}")
            return str(value)

        def beta(section: str, activation: str) -> float:
            if activation != "softplus":
                return 1.0  # unused
            value = get("model", section, "beta")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise CheckpointError(f"{where}: model.{section}.beta must be a positive number, got {value!r}")
            return float(value)

        parents = ints(("model", "StrEnc", "smpl_mapping"))
        if len(parents) != len(OFFICIAL_JOINTS):
            raise CheckpointError(
                f"{where}: model.StrEnc.smpl_mapping has {len(parents)} joints; the official model takes SMPL's "
                f"{len(OFFICIAL_JOINTS)} body joints below the pelvis"
            )
        bad = [j for j, p in enumerate(parents) if not -1 <= p < j]
        if bad:
            raise CheckpointError(f"{where}: model.StrEnc.smpl_mapping[{bad[0]}] = {parents[bad[0]]}: a parent must precede its child")
        dims = ints(("model", "DFNet", "dims"))
        if not 1 <= len(dims) <= 64 or any(not 1 <= d <= MAX_WIDTH for d in dims):
            raise CheckpointError(f"{where}: model.DFNet.dims must list 1 to 64 widths in [1, {MAX_WIDTH}], got {dims}")
        for key, want in ((("model", "DFNet", "in_dim"), CODE * len(parents)), (("model", "DFNet", "output_size"), 1)):
            value = get(*key)
            if value != want or isinstance(value, bool):
                raise CheckpointError(f"{where}: {'.'.join(key)} is {value!r}; the official network needs {want}")
        a, e = act(("model", "DFNet", "act")), act(("model", "StrEnc", "act"))
        config = cls(parents=parents, dims=dims, act=a, beta=beta("DFNet", a), enc_act=e, enc_beta=beta("StrEnc", e))
        widths = [CODE * len(parents), *dims, 1]
        if sum(x * y + y for x, y in zip(widths[:-1], widths[1:])) > MAX_PARAMETERS:
            raise CheckpointError(f"{where}: model.DFNet.dims {dims} ask for more than {MAX_PARAMETERS:,} parameters")
        return config


def _activation(name: str, beta: float, *, last: bool = False) -> nn.Module:
    if name == "softplus":
        return nn.Softplus(beta=beta)
    if name == "lrelu" and not last:
        return nn.LeakyReLU()
    return nn.ReLU()  # "relu", and the last layer of "lrelu"


class _JointMLP(nn.Module):
    """One joint's encoder: ``[q_j (4), parent code (code)] -> 4 + code -> code`` (``net.0``, ``net.2``)."""

    def __init__(self, root: bool, code: int, act: str, beta: float, bone: int = 4):
        super().__init__()
        width = bone + code
        self.net = nn.Sequential(
            nn.Linear(bone if root else width, width), _activation(act, beta), nn.Linear(width, code), _activation(act, beta)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class _StructureEncoder(nn.Module):
    def __init__(self, config: OfficialConfig):
        super().__init__()
        self.parents = config.parents
        self.net = nn.ModuleList([_JointMLP(p < 0, CODE, config.enc_act, config.enc_beta) for p in config.parents])

    def forward(self, quats: torch.Tensor) -> torch.Tensor:
        codes: List[torch.Tensor] = []
        for j, (mlp, p) in enumerate(zip(self.net, self.parents)):
            x = quats[:, j] if p < 0 else torch.cat((quats[:, j], codes[p]), dim=-1)
            codes.append(mlp(x))
        return torch.cat(codes, dim=-1)


class _DistanceNet(nn.Module):
    """``lin0 .. lin{L}``: the concatenated codes to one distance."""

    lin0: nn.Linear  # set in __init__ with the others (setattr: the official parameter names), always there

    def __init__(self, config: OfficialConfig):
        super().__init__()
        widths = [CODE * config.num_joints, *config.dims, 1]
        self.num_linear = len(widths) - 1
        for i in range(self.num_linear):
            setattr(self, f"lin{i}", nn.Linear(widths[i], widths[i + 1]))
        self.actv = _activation(config.act, config.beta)
        self.out_actv = _activation(config.act, config.beta, last=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i in range(self.num_linear):
            x = getattr(self, f"lin{i}")(x)
            x = self.actv(x) if i < self.num_linear - 1 else self.out_actv(x)
        return x


class OfficialNRDF(JointField, nn.Module):
    """The official NRDF network (module docstring), a distance field on SMPL's 21 body joints.

    ``forward(poses (..., 21, 4)) -> (...)`` non-negative distances (radians, the mean over joints
    of the joint angle on :math:`S^3`), poses ``(w, x, y, z)`` local SMPL rotations in
    :data:`OFFICIAL_JOINTS` order, either sign per joint; evaluated in the parameters' dtype and
    returned in the input's. It has what the tasks use of :class:`~nrdf_manifolds.model.NRDF`:
    ``joint_names``, ``num_joints``, ``reference`` (identity), ``skeleton`` (SMPL's 22 body
    joints; offsets unknown: pass a skeleton from :func:`~nrdf_manifolds.data.load_amass` with a
    body model where positions are needed), ``select``, ``check_joints``, ``recenter`` /
    ``uncenter`` (canonicalisation only) and ``distance_and_grad``. Its ``state_dict`` keys are
    the official ones (``enc.net.{j}.net.{0,2}.*``, ``dfnet.lin{i}.*``).
    """

    FIELD = "the official prior"

    def __init__(self, config: Optional[OfficialConfig] = None):
        super().__init__()
        self.config = config or OfficialConfig()
        K = self.config.num_joints
        self.enc = _StructureEncoder(self.config)
        self.dfnet = _DistanceNet(self.config)
        ref = torch.zeros(K, 4)
        ref[:, 0] = 1
        # not in the state dict: the official checkpoints have no such entry
        self.register_buffer("reference", ref, persistent=False)
        self.skeleton: Optional[Skeleton] = Skeleton(SMPL_BODY_JOINTS, SMPL_BODY_PARENTS, np.full((len(SMPL_BODY_JOINTS), 3), np.nan))

    @property
    def joint_names(self) -> Tuple[str, ...]:
        return OFFICIAL_JOINTS

    @property
    def num_joints(self) -> int:
        return self.config.num_joints

    def extra_repr(self) -> str:
        return f"K={self.num_joints}, parameters={sum(p.numel() for p in self.parameters())}, act={self.config.act}"

    def _check(self, poses: torch.Tensor) -> None:
        try:  # the shape alone, as NRDF's
            check_poses(poses, self.num_joints, name="poses", finite=False, unit=False)
        except PoseError as exc:
            raise PoseError(f"the official NRDF takes SMPL's {self.num_joints} body joints: {exc}") from None

    def recenter(self, poses: torch.Tensor) -> torch.Tensor:
        """Poses in the model's frame: the same poses (no re-centring), each joint at ``w >= 0``."""
        return canonicalize(poses)

    def uncenter(self, centred: torch.Tensor) -> torch.Tensor:
        """The inverse of :meth:`recenter` (canonicalisation only)."""
        return canonicalize(centred)

    def forward(self, poses: torch.Tensor) -> torch.Tensor:
        """Distances ``(...)`` of poses ``(..., 21, 4)`` (class docstring)."""
        self._check(poses)
        lead = poses.shape[:-2]
        dtype = self.dfnet.lin0.weight.dtype
        flat = poses.reshape(-1, self.num_joints, 4).to(dtype)
        # the official projection keeps w >= 0; a joint's sign is a constant factor, so its
        # gradient is the flipped one (and stays finite at w = 0)
        flat = flat * hemisphere_sign(flat).detach()
        out = self.dfnet(self.enc(flat))
        return out.reshape(lead).to(poses.dtype)


def _decoder_shapes(parents: Sequence[int]) -> Dict[str, Tuple[int, ...]]:
    """Shapes of the official structure decoder's weights (``dec.*``: in the checkpoints, unused)."""
    shapes: Dict[str, Tuple[int, ...]] = {}
    width = CODE + DECODER_CODE
    for j, p in enumerate(parents):
        first = CODE if p < 0 else width
        shapes.update(
            {
                f"dec.net.{j}.net.0.weight": (width, first),
                f"dec.net.{j}.net.0.bias": (width,),
                f"dec.net.{j}.net.2.weight": (DECODER_CODE, width),
                f"dec.net.{j}.net.2.bias": (DECODER_CODE,),
            }
        )
    return shapes


def _refused_global(message: str) -> Optional[str]:
    """The object a refused pickle asks for, from torch's weights-only error message (``None``
    when the pickle is refused for another reason: not a pickle at all, a truncated one)."""
    found = re.search(r"GLOBAL ([\w.]+)", message)
    return found.group(1) if found else None


def _first_line(message: str) -> str:
    """The reason in a torch load error, one line: torch puts its advice first and the reason
    after ``WeightsUnpickler error:``."""
    if "WeightsUnpickler error:" in message:
        message = message.split("WeightsUnpickler error:", 1)[1]
    lines = [s.strip() for s in message.splitlines() if s.strip()]
    return (lines[0] if lines else "")[:200]


def _read_tar(path: Path) -> Mapping[str, Any]:
    try:
        info = os.stat(path)
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read ({exc.strerror or exc}); an official folder has {CHECKPOINT}") from None
    if not stat.S_ISREG(info.st_mode):
        raise CheckpointError(f"{path}: not a regular file")
    if info.st_size > MAX_CHECKPOINT_BYTES:
        raise CheckpointError(f"{path}: larger than {MAX_CHECKPOINT_BYTES >> 20} MiB; not an NRDF checkpoint")
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as exc:  # a refused pickle, or a truncated or foreign file: torch raises many kinds
        name = _refused_global(str(exc)) if isinstance(exc, pickle.UnpicklingError) else None
        if name is not None:
            raise CheckpointError(
                f"{path}: refused: its pickle asks for {name!r}, which is not a tensor, number or container (nothing in the file was run)"
            ) from None
        raise CheckpointError(f"{path}: not a readable torch checkpoint ({_first_line(str(exc)) or type(exc).__name__})") from None
    if not isinstance(payload, Mapping) or not isinstance(payload.get("model_state_dict"), Mapping):
        raise CheckpointError(f"{path}: no 'model_state_dict' (not a checkpoint saved by the official NRDF trainer)")
    return payload["model_state_dict"]


def _check_state(state: Mapping[str, Any], model: OfficialNRDF, path: Path, config_path: Path) -> Dict[str, torch.Tensor]:
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    optional = _decoder_shapes(model.config.parents)
    for key, value in state.items():
        if not isinstance(key, str):
            raise CheckpointError(f"{path}: model_state_dict has a key {key!r} that is not a name")
        want = expected.get(key, optional.get(key))
        if want is None:
            raise CheckpointError(f"{path}: model_state_dict has {key!r}, which the network of {config_path.name} does not have")
        if not isinstance(value, torch.Tensor) or not value.is_floating_point():
            raise CheckpointError(f"{path}: model_state_dict[{key!r}] is not a floating-point tensor")
        if tuple(value.shape) != want:
            raise CheckpointError(f"{path}: model_state_dict[{key!r}] has shape {tuple(value.shape)}, {config_path.name} needs {want}")
    missing = [k for k in expected if k not in state]
    if missing:
        raise CheckpointError(
            f"{path}: model_state_dict lacks {missing[0]!r}"
            + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else "")
            + f", which the network of {config_path.name} has"
        )
    bad = [k for k in expected if not bool(torch.isfinite(state[k]).all())]
    if bad:
        raise CheckpointError(f"{path}: NaN or infinite weights in {bad[:3]}")
    return {k: state[k] for k in expected}


def load_official(folder: Union[str, os.PathLike]) -> OfficialNRDF:
    """Read an official NRDF checkpoint folder (``config.yaml`` and
    ``checkpoints/checkpoint_epoch_best.tar``, as the official README lays it out) into an
    :class:`OfficialNRDF` in eval mode, float32.

    Raises:
        CheckpointError: the folder or a file is missing; ``config.yaml`` is not YAML or lacks an
            entry the network needs (named); the ``.tar`` needs unpickling an object (named; it is
            never run), or its state dict lacks a key, has an unknown one or a wrong shape (named),
            or NaN weights.
    """
    folder = Path(folder).expanduser()  # "official:~/x" reaches here unexpanded by the shell
    if not folder.is_dir():
        raise CheckpointError(
            f"{folder}: {'not a folder' if folder.exists() else 'no such folder'} (an official NRDF folder holds {CONFIG} and {CHECKPOINT})"
        )
    config_path = folder / CONFIG
    text = read_text_bounded(config_path, CheckpointError)
    import yaml  # only here: nothing else needs it, and the commands should not pay its import

    try:
        parsed = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CheckpointError(f"{config_path}: not valid YAML ({' '.join(str(exc).split())[:200]})") from None
    config = OfficialConfig.from_yaml(parsed, str(config_path))
    model = OfficialNRDF(config)
    tar = folder / CHECKPOINT
    state = _check_state(_read_tar(tar), model, tar, config_path)
    model.load_state_dict(state)
    return model.eval()
