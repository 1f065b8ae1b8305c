r"""The NRDF network: a distance field on the product of unit quaternions (paper Sec. 4.2).

:math:`f_\phi(\theta) \ge 0` predicts the distance from a pose :math:`\theta = (q_1..q_K)` to
the nearest pose of the training data; plausible poses are its zero level set.

Architecture (the paper's hierarchical design, supplementary C.2, with two changes):

1. **Re-centring inside the model.** Inputs are local rotations in the convention of the data it
   was trained on (BVH rest frames, as :func:`~nrdf_manifolds.data.load_bvh` gives them); the
   model applies its stored per-joint references, :math:`q'_j = \bar r_j \otimes q_j`.
2. **Antipodally invariant features.** Each joint enters as
   :func:`~nrdf_manifolds.math.outer_features` of :math:`q'_j`, standardised by statistics fixed
   from the training poses, so flipping any joint's sign leaves the output exactly unchanged.

Why both: docs/design.md, "Real data sits at the cut locus".

Per-joint encoders run along the kinematic tree: :math:`e_j = \mathrm{MLP}_j([\phi(q'_j),
e_{p(j)}])` (roots get zeros for the parent code); the concatenated codes go through an MLP
decoder with a Softplus output.

Inputs of any floating dtype are evaluated in the parameters' dtype and the distances returned
in the input's; batches larger than :data:`CHUNK` poses are evaluated :data:`CHUNK` at a time
(with autograd, each chunk is recomputed in the backward pass rather than kept), so memory stays
bounded whatever the batch.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Dict, List, Literal, Mapping, Optional, Tuple, Union, overload

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

from ..checks import check_device, check_finite, check_poses
from ..errors import CheckpointError, InputError
from ..math.quaternion import outer_features, recenter, uncenter
from .checkpoint import PRETRAINED, pretrained_folder, read_checkpoint, save_checkpoint
from .field import JointField
from .network import Folded, FrozenField, depth_levels, distances, encode, fold, fold_inputs, input_gradient, level_plan
from .settings import MAX_WIDTH

if TYPE_CHECKING:
    from ..data.skeleton import Skeleton

__all__ = ["CHUNK", "NRDF", "NRDFConfig", "load_checkpoint", "load_prior", "pose_features"]

#: Poses evaluated at a time by :meth:`NRDF.forward`: about 0.2 GB of activations without
#: autograd, 0.6 GB with (measured: 5.9 KB and 17 KB per pose).
CHUNK = 32768
#: Largest parameter count a configuration may ask for (the shipped priors: 0.36 M; the largest
#: width, :data:`~nrdf_manifolds.model.settings.MAX_WIDTH`, is checked with the training settings).
MAX_PARAMETERS = 1 << 28
#: Smallest feature standardisation a configuration may hold (training clamps the scale at 1e-2).
MIN_FEATURE_SCALE = 1e-6
#: Largest output scale (training sets the median label, a distance in radians: a sum over K <= 1000 joints of at most pi/2).
MAX_OUTPUT_SCALE = 1e4

#: The per-joint input features (re-exported for users of the model).
pose_features = outer_features


@dataclass(frozen=True)
class NRDFConfig:
    r"""Hyper-parameters and the skeleton facts a model needs (stored in its checkpoint).

    Attributes:
        joint_names: the ``K`` joints the model takes, in order.
        parents: ``K`` parent indices *within these joints* (``-1`` for roots of the prior's
            forest, e.g. the children of the left-out root).
        encoder_hidden / encoder_out: per-joint encoder widths.
        decoder: hidden widths of the decoder MLP.
        reference: ``K`` re-centring quaternions ``(w, x, y, z)`` (identity if not re-centred).
        feature_mean / feature_scale: ``(K, 10)`` standardisation of the per-joint features.
        output_beta: sharpness of the output Softplus, :math:`\mathrm{softplus}_\beta(z) =
            \log(1 + e^{\beta z})/\beta`. 1: the smooth Softplus of the paper's network; larger
            values approach :math:`\max(0, z)`, a field that rises linearly from a flat zero set,
            as a distance field does.
        output_scale: the output is ``output_scale * softplus_beta(decoder)`` (training sets it to the
            median training label, so the decoder's target is O(1) for every label norm).

    Defaults: encoders 10+16 -> 32 -> 16 per joint and a 320 -> 512 -> 256 -> 128 -> 1 decoder
    for K = 20, about 0.36 M parameters (1.4 MB): small enough that an epoch of a million samples
    trains in minutes on a CPU, while the validation error stops improving at widths above these
    (see the model card; each recipe's samples per second and errors: docs/results/train.md,
    "results", a wider decoder under "sharp-gradient-0.03-wide"). The official code's
    (hynann/NRDF at e7dadbc) 1024-wide decoder (1.36 M parameters, about 4x the multiply-adds per
    pose) gives no gain here.
    """

    joint_names: Tuple[str, ...]
    parents: Tuple[int, ...]
    encoder_hidden: int = 32
    encoder_out: int = 16
    decoder: Tuple[int, ...] = (512, 256, 128)
    reference: Optional[Tuple[Tuple[float, float, float, float], ...]] = None
    feature_mean: Optional[Tuple[Tuple[float, ...], ...]] = None
    feature_scale: Optional[Tuple[Tuple[float, ...], ...]] = None
    output_scale: float = 1.0
    output_beta: float = 1.0
    extra: Dict[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        K = len(self.joint_names)
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        if not all(isinstance(n, str) for n in self.joint_names) or len(set(self.joint_names)) != K:
            raise InputError("joint_names must be unique strings")
        object.__setattr__(self, "parents", tuple(check_finite("parents[]", p, -1, integer=True) for p in self.parents))
        if isinstance(self.decoder, (str, bytes)) or not 1 <= len(tuple(self.decoder)) <= 64:
            raise InputError(f"decoder must list 1 to 64 hidden widths, got {self.decoder!r}")
        for name in ("encoder_hidden", "encoder_out"):
            check_finite(name, getattr(self, name), 1, MAX_WIDTH, integer=True)
        object.__setattr__(self, "decoder", tuple(check_finite("decoder widths", w, 1, MAX_WIDTH, integer=True) for w in self.decoder))
        if len(self.parents) != K:
            raise InputError(f"parents has {len(self.parents)} entries for {K} joints")
        for j, p in enumerate(self.parents):
            if not -1 <= p < j:
                raise InputError(f"parents[{j}] = {p}: each parent must precede its child within the prior's joints")
        if self.reference is not None:
            ref = tuple(tuple(float(c) for c in r) for r in self.reference)
            if len(ref) != K or any(len(r) != 4 for r in ref):
                raise InputError(f"reference must hold {K} quaternions")
            object.__setattr__(self, "reference", ref)
        for name in ("feature_mean", "feature_scale"):
            value = getattr(self, name)
            if value is not None:
                value = tuple(tuple(float(c) for c in row) for row in value)
                if len(value) != K or any(len(row) != 10 for row in value):
                    raise InputError(f"{name} must be ({K}, 10)")
                object.__setattr__(self, name, value)
        for name in ("reference", "feature_mean", "feature_scale"):
            value = getattr(self, name)
            if value is not None and not all(math.isfinite(c) for row in value for c in row):
                raise InputError(f"{name} must be finite")
        # Ranges, not only finiteness: a consistent config.json with finite but absurd values
        # would fail at run time (a zero scale divides by zero, 1e308 overflows float32).
        if self.reference is not None:
            off = max(abs(math.sqrt(sum(c * c for c in r)) - 1) for r in self.reference) if K else 0.0
            if off > 1e-3:
                raise InputError(f"reference must hold unit quaternions (| |r| - 1 | up to {off:.3g})")
        if self.feature_mean is not None and max((abs(c) for row in self.feature_mean for c in row), default=0.0) > 2:
            raise InputError("feature_mean must be within [-2, 2] (the features are entries of q q^T)")
        if self.feature_scale is not None and not all(MIN_FEATURE_SCALE <= c <= 10 for row in self.feature_scale for c in row):
            raise InputError(f"feature_scale must be within [{MIN_FEATURE_SCALE:g}, 10] (standard deviations of features within [-2, 2])")
        object.__setattr__(self, "output_scale", check_finite("output_scale", self.output_scale, 0, MAX_OUTPUT_SCALE, lo_open=True))
        object.__setattr__(self, "output_beta", check_finite("output_beta", self.output_beta, 0, 1e6, lo_open=True))
        if self.parameter_count() > MAX_PARAMETERS:
            raise InputError(f"the configuration asks for {self.parameter_count():,} parameters, more than {MAX_PARAMETERS:,}")

    def parameter_count(self) -> int:
        """Number of weights the network of this configuration has."""
        K, H, E = self.num_joints, self.encoder_hidden, self.encoder_out
        widths = [K * E, *self.decoder, 1]
        return K * ((10 + E) * H + H + H * E + E) + sum(a * b + b for a, b in zip(widths[:-1], widths[1:]))

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def to_dict(self) -> Dict[str, object]:
        out = asdict(self)
        out["joint_names"] = list(self.joint_names)
        out["parents"] = list(self.parents)
        out["decoder"] = list(self.decoder)
        for name in ("reference", "feature_mean", "feature_scale"):
            value = getattr(self, name)
            out[name] = None if value is None else [list(r) for r in value]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "NRDFConfig":
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(data) - known
        if unknown:
            raise InputError(f"unknown model configuration keys {sorted(unknown)}")
        return cls(**data)


def _functorch_active() -> bool:
    """Whether a ``torch.func`` transform (grad, vmap, jacrev...) is running (private in torch)."""
    active = getattr(torch._C, "_are_functorch_transforms_active", None)
    return bool(active()) if active is not None else False


class NRDF(JointField, nn.Module):
    """Neural Riemannian distance field for one skeleton (see the module docstring).

    ``forward(poses (..., K, 4)) -> (...)`` non-negative distances. Inputs need not be
    canonical (any joint's sign may be flipped) and are not re-normalised (pass unit
    quaternions). ``model.joint_names`` says which joints it takes, in which order.
    """

    # buffers (register_buffer in __init__), which nn.Module's attribute lookup types as Tensor | Module
    reference: torch.Tensor
    feature_mean: torch.Tensor
    feature_scale: torch.Tensor

    def __init__(self, config: NRDFConfig):
        super().__init__()
        self.config = config
        #: The full :class:`~nrdf_manifolds.data.Skeleton` of the training data (for forward
        #: kinematics in the tasks), set by :meth:`load` when the checkpoint records it.
        self.skeleton: Optional[Skeleton] = None
        K, H, E = config.num_joints, config.encoder_hidden, config.encoder_out
        ref = torch.tensor(config.reference, dtype=torch.float32) if config.reference is not None else None
        if ref is None:
            ref = torch.zeros(K, 4)
            ref[:, 0] = 1
        self.register_buffer("reference", ref)
        # Feature standardisation, fixed from the training poses: after re-centring the data sit
        # near the identity, where most of the 10 features barely vary; unscaled, the network
        # first spends many steps amplifying them.
        mean = torch.tensor(config.feature_mean, dtype=torch.float32) if config.feature_mean is not None else torch.zeros(K, 10)
        scale = torch.tensor(config.feature_scale, dtype=torch.float32) if config.feature_scale is not None else torch.ones(K, 10)
        self.register_buffer("feature_mean", mean)
        self.register_buffer("feature_scale", scale)
        self.levels = depth_levels(config.parents)
        self._level_plan = level_plan(config.parents)
        # Per-joint encoder weights in stacked tensors, so that each depth level of the tree is a
        # single batched matmul instead of one small Linear per joint.
        self.enc_w1 = nn.Parameter(torch.empty(K, 10 + E, H))
        self.enc_b1 = nn.Parameter(torch.zeros(K, H))
        self.enc_w2 = nn.Parameter(torch.empty(K, H, E))
        self.enc_b2 = nn.Parameter(torch.zeros(K, E))
        widths = [K * E, *config.decoder]
        layers: List[nn.Module] = []
        for a, b in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(a, b), nn.SiLU()]
        layers.append(nn.Linear(widths[-1], 1))
        self.decoder = nn.Sequential(*layers)
        # the Linears (the same modules, not registered twice): the fold's cache key reads them every call
        self.__dict__["_linears"] = tuple(layer for layer in layers if isinstance(layer, nn.Linear))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for w in (self.enc_w1, self.enc_w2):
            fan_in = w.shape[1]
            nn.init.uniform_(w, -1 / math.sqrt(fan_in), 1 / math.sqrt(fan_in))
        nn.init.zeros_(self.enc_b1)
        nn.init.zeros_(self.enc_b2)

    def to(self, *args, **kwargs) -> "NRDF":
        """``nn.Module.to``, with a clear error for a device this machine lacks (torch raises an
        ``AssertionError`` for ``"cuda"`` without CUDA)."""
        for value in (*args, kwargs.get("device")):
            if isinstance(value, (str, torch.device)):
                check_device(value)
        return super().to(*args, **kwargs)

    @property
    def joint_names(self) -> Tuple[str, ...]:
        return self.config.joint_names

    @property
    def num_joints(self) -> int:
        return self.config.num_joints

    def extra_repr(self) -> str:
        params = sum(p.numel() for p in self.parameters())
        return f"K={self.num_joints}, parameters={params}"

    def _check(self, poses: torch.Tensor) -> None:
        # the shape alone: the forward pass runs at every projection step, where a NaN check would sync
        check_poses(poses, self.num_joints, name="poses", finite=False, unit=False)

    def encode(self, poses: torch.Tensor) -> torch.Tensor:
        """Per-joint codes ``(..., K, E)`` after re-centring and invariant features."""
        self._check(poses)
        lead = poses.shape[:-2]
        folded = self._folded()[0]  # its plan is on the weights' device
        flat = poses.reshape(-1, self.num_joints, 4).to(folded.feature.dtype)
        q = flat.transpose(0, 1).index_select(0, folded.plan.order)
        codes = encode(folded, q).index_select(0, folded.plan.inverse)  # (K, N, E)
        return codes.transpose(0, 1).reshape(lead + codes.shape[-3:-2] + codes.shape[-1:])

    def _folded(self) -> Tuple[Folded, bool]:
        """``(weights, recording)``: the :func:`~nrdf_manifolds.model.network.fold` of the weights
        and buffers, and whether autograd records it (training). Folded anew while it records,
        else cached until a weight or buffer changes (an optimizer's in-place step and
        ``load_state_dict`` bump their versions) or their dtype or device does."""
        linears: Tuple[nn.Linear, ...] = self.__dict__["_linears"]
        # the tensors from the modules' dicts: attribute lookups through nn.Module.__getattr__
        # would take a tenth of a small call
        params = (*self._parameters.values(), *(t for layer in linears for t in layer._parameters.values()))
        recording = torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in params)
        buffers = (self.reference, self.feature_mean, self.feature_scale)
        dtype = self.enc_w1.dtype
        inputs_key = (dtype,) + tuple((t.data_ptr(), t._version, t.dtype, t.device) for t in buffers)
        key = inputs_key + tuple((t.data_ptr(), t._version, t.dtype, t.device) for t in params if t is not None)
        cached = self.__dict__.get("_fold_cache")
        if not recording and cached is not None and cached[0] == key:
            return cached[1], False
        inputs_cached = self.__dict__.get("_inputs_cache")
        if inputs_cached is None or inputs_cached[0] != inputs_key:
            inputs_cached = (inputs_key, fold_inputs(self._level_plan, buffers, dtype))
            self.__dict__["_inputs_cache"] = inputs_cached
        folded = fold(
            inputs_cached[1],
            (self.enc_w1, self.enc_b1, self.enc_w2, self.enc_b2),
            [(layer.weight, layer.bias) for layer in linears],
            self.config.output_scale,
            self.config.output_beta,
            frozen=not recording,
        )
        if not recording:
            self.__dict__["_fold_cache"] = (key, folded)
        return folded, recording

    def forward(self, poses: torch.Tensor) -> torch.Tensor:
        """Distances ``(...)`` of poses ``(..., K, 4)``, in the poses' dtype (see the module
        docstring for dtypes and memory)."""
        self._check(poses)
        lead = poses.shape[:-2]
        # no reshape or cast that would change nothing: under autograd each is a node to replay
        flat = poses if poses.dim() == 3 else poses.reshape(-1, self.num_joints, 4)
        n = flat.shape[0]
        if n <= CHUNK:
            out = self._distances(flat)
        else:
            parts = [flat[i : i + CHUNK] for i in range(0, n, CHUNK)]
            graph = torch.is_grad_enabled() and (poses.requires_grad or any(p.requires_grad for p in self.parameters()))
            if graph:  # keep only each chunk's input for the backward pass, not its activations
                out = torch.cat([checkpoint(self._distances, part, use_reentrant=False) for part in parts])
            else:
                out = torch.cat([self._distances(part) for part in parts])
        if out.shape != lead:
            out = out.reshape(lead)
        return out if out.dtype == poses.dtype else out.to(poses.dtype)

    def _distances(self, poses: torch.Tensor) -> torch.Tensor:
        # the poses were checked by forward
        # output_scale (the training labels' median) keeps the decoder's target O(1) whatever the
        # label norm: unscaled, the official code's mean-over-joints labels (~0.03 rad) drove the
        # Softplus into its flat tail within an epoch and the model predicted 0 everywhere.
        folded, recording = self._folded()
        dtype = folded.feature.dtype
        if poses.dtype != dtype:
            poses = poses.to(dtype)
        if poses.requires_grad and not recording and torch.is_grad_enabled() and not _functorch_active():
            # frozen weights, gradient to the poses: one node with a hand-written backward
            # (torch.func's transforms differentiate the recorded pass instead)
            return FrozenField.apply(poses, folded)
        return distances(folded, poses)

    def distance_and_grad(self, poses: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """``(f (...), Euclidean gradient (..., K, 4))`` of the field at ``poses``, detached: the
        pass and :func:`~nrdf_manifolds.model.network.input_gradient` without autograd's graph
        (what a projection step needs; inside a ``torch.func`` transform, through autograd)."""
        self._check(poses)
        if _functorch_active():
            return super().distance_and_grad(poses)
        flat = poses.reshape(-1, self.num_joints, 4)
        with torch.no_grad():
            folded, _ = self._folded()
            chunks = []
            for i in range(0, max(flat.shape[0], 1), CHUNK):  # memory bounded as in forward
                part = flat[i : i + CHUNK].to(folded.feature.dtype)
                saved: List[torch.Tensor] = []
                f = distances(folded, part, saved)
                chunks.append((f, input_gradient(folded, saved, torch.ones_like(f))))
        f = torch.cat([c[0] for c in chunks]) if len(chunks) > 1 else chunks[0][0]
        g = torch.cat([c[1] for c in chunks]) if len(chunks) > 1 else chunks[0][1]
        return f.reshape(poses.shape[:-2]).to(poses.dtype), g.reshape(poses.shape).to(poses.dtype)

    # ------------------------------------------------------------------ joints and files
    def recenter(self, poses: torch.Tensor) -> torch.Tensor:
        """BVH rest-frame poses ``(..., K, 4)`` in the model's re-centred frame (canonicalised;
        :func:`~nrdf_manifolds.math.recenter` by :attr:`reference`)."""
        return recenter(poses, self.reference)

    def uncenter(self, centred: torch.Tensor) -> torch.Tensor:
        """The inverse of :meth:`recenter`: re-centred poses back in the BVH rest-frame convention."""
        return uncenter(centred, self.reference)

    def save(
        self,
        folder: Union[str, os.PathLike],
        *,
        skeleton: Optional[Dict[str, Any]] = None,
        provenance: Optional[Dict[str, Any]] = None,
        metrics: Optional[Dict[str, Any]] = None,
    ) -> Path:
        """Write a checkpoint folder (safetensors + JSON; see :mod:`nrdf_manifolds.model.checkpoint`):
        ``skeleton`` (a :meth:`~nrdf_manifolds.data.Skeleton.to_dict`; default the model's own),
        free-form ``provenance`` and ``metrics``. Returns the folder."""
        own: Optional[Skeleton] = getattr(self, "skeleton", None)
        if skeleton is None and own is not None:
            skeleton = own.to_dict()
        return save_checkpoint(self, folder, skeleton=skeleton, provenance=provenance, metrics=metrics)

    @classmethod
    def load(cls, folder: Union[str, os.PathLike]) -> "NRDF":
        """Load and validate a checkpoint folder written by :meth:`save` (never unpickles)."""
        return load_checkpoint(folder)

    @classmethod
    def from_pretrained(cls, name: str = "body") -> "NRDF":
        """A shipped prior: ``"body"`` (Bandai Namco, 20 joints) or ``"hand"`` (ManipNet right
        hand, 16 finger joints); see the model cards in ``nrdf_manifolds/assets/priors``."""
        return load_checkpoint(pretrained_folder(name))


@overload
def load_checkpoint(folder: Union[str, os.PathLike], *, with_extras: Literal[False] = False) -> NRDF: ...


@overload
def load_checkpoint(
    folder: Union[str, os.PathLike], *, with_extras: Literal[True]
) -> Tuple[NRDF, Dict[str, Any], Dict[str, torch.Tensor]]: ...


@overload
def load_checkpoint(
    folder: Union[str, os.PathLike], *, with_extras: bool = False
) -> Union[NRDF, Tuple[NRDF, Dict[str, Any], Dict[str, torch.Tensor]]]: ...


def load_checkpoint(
    folder: Union[str, os.PathLike], *, with_extras: bool = False
) -> Union[NRDF, Tuple[NRDF, Dict[str, Any], Dict[str, torch.Tensor]]]:
    """Rebuild the :class:`NRDF` saved in ``folder`` (validated by
    :func:`~nrdf_manifolds.model.checkpoint.read_checkpoint`, never unpickled); with
    ``with_extras`` also return the config dict and the ``"train/"`` tensors."""
    model, config, extras = read_checkpoint(folder, lambda entry: NRDF(NRDFConfig.from_dict(entry)))
    return (model, config, extras) if with_extras else model


def load_prior(name_or_path: Union[str, os.PathLike]) -> NRDF:
    """A shipped prior by name (``"body"``, ``"hand"``), a checkpoint folder, or
    ``"official:FOLDER"``: the paper's released prior, an official checkpoint folder
    (:func:`~nrdf_manifolds.model.official.load_official`, an
    :class:`~nrdf_manifolds.model.official.OfficialNRDF`).

    A name that is also an existing folder is read as the folder. Every command and example
    loads its model through this function.
    """
    if isinstance(name_or_path, str) and name_or_path.startswith("official:"):
        from .official import load_official

        return load_official(name_or_path[len("official:") :])  # type: ignore[return-value]
    if isinstance(name_or_path, str) and name_or_path in PRETRAINED and not Path(name_or_path).exists():
        return NRDF.from_pretrained(name_or_path)
    folder = Path(name_or_path)
    if not folder.exists():
        raise CheckpointError(f"{folder}: no such checkpoint folder, and not a shipped prior ({', '.join(PRETRAINED)})")
    return load_checkpoint(folder)
