r"""The interface every baseline pose prior implements, and its file format.

A :class:`PosePrior` models the ``K`` prior joints of one skeleton (local rotations in the BVH
rest-frame convention, unit quaternions ``(w, x, y, z)``, either sign), like
:class:`~nrdf_manifolds.model.NRDF`:

* ``sample(n, generator=None) -> (n, K, 4)``: unit quaternions with ``w >= 0``;
* ``cost(poses (..., K, 4)) -> (...)``, where the prior has one (``HAS_COST``): differentiable,
  lower = more plausible (each prior says what its cost is and whether it is ``>= 0``); also
  ``forward``. Priors that only predict a direction or a score (gradient prediction, flow
  matching, score models) have none and say so;
* ``denoise(poses) -> Denoised`` (:class:`~nrdf_manifolds.optim.Denoised`), where the prior has its own way of mapping a noisy pose to a
  plausible one (``DENOISES``: a learned projection or a reverse diffusion);
* ``joint_names``, ``num_joints``, ``reference`` (``(K, 4)`` re-centring rotations: the priors
  model :math:`q'_j = \bar r_j \otimes q_j`, which moves the data away from the 180-degree cut
  locus, docs/design.md, "Real data sits at the cut locus");
* ``save(folder)`` / ``load(folder)``;
* ``OPTIMISED_AS``: how the optimisation tasks (IK, motion fitting) move a pose towards the prior:
  ``"cost"`` (its cost is minimised beside the data term), ``"latent"`` (a latent code ``z`` is
  optimised and decoded, ``decode(z)`` with ``latent_dim``), ``"field"`` (a distance field: the
  pose is projected onto its zero set by RDFGrad; the library's fields,
  :class:`~nrdf_manifolds.model.NRDF` and :class:`~nrdf_manifolds.model.OfficialNRDF`, take
  part in this protocol through :class:`~nrdf_manifolds.model.field.JointField`), or ``None``
  (no cost: ``sample()`` and ``denoise()`` only).

Files: a folder with ``prior.safetensors`` (the tensors; safetensors never executes code) and
``config.json`` (format and version, the prior's settings, joint names, provenance, metrics and
the SHA-256 of the tensor file, ``weights_sha256``, so that a tensor file from another prior, a
truncated or an edited one is refused; folders written before it had that name hold it as
``tensors_sha256`` and still load): the library's one tensor-folder format
(:func:`~nrdf_manifolds.files.write_tensor_folder`, shared with NRDF checkpoints: atomic writes,
the tensors first, the previous tensors kept until the new ``config.json`` is in place). Never pickled.
"""

from __future__ import annotations

import abc
import importlib
import math
import os
from pathlib import Path
from typing import Any, ClassVar, Dict, Mapping, Optional, Sequence, Tuple, Type, Union

import torch
from torch import nn

from .._version import __version__
from ..checks import check_poses
from ..errors import BaselineFileError, InputError, InputTypeError, PoseError
from ..files import read_json_object, read_state, tensor_file, write_tensor_folder
from ..math.mean import karcher_mean
from ..math.quaternion import canonicalize, qnormalize, recenter, uncenter
from ..optim.denoised import Denoised

__all__ = ["BaselineFileError", "Denoised", "PosePrior", "load_baseline", "training_poses", "TENSORS", "CONFIG"]

TENSORS = "prior.safetensors"
CONFIG = "config.json"
PathLike = Union[str, os.PathLike]

#: format string -> class, filled by subclasses (see ``PosePrior.__init_subclass__``).
_REGISTRY: Dict[str, Type["PosePrior"]] = {}
#: The modules that define the kinds: :meth:`PosePrior.load` imports them when a folder's format is not
#: registered yet (``nrdf_manifolds.baselines`` imports its names on first use, so a fresh process that
#: only loads a prior has imported none of them).
_KIND_MODULES = ("direction", "gan", "gmm", "score", "vae")


class PosePrior(nn.Module, abc.ABC):
    """Base class of the baseline priors (module docstring).

    Subclasses set ``FORMAT`` (the ``config.json`` format string), implement :meth:`sample`,
    :meth:`_settings` (JSON-serialisable constructor arguments) and ``_from_settings``, and
    :meth:`cost` (``HAS_COST``) and/or :meth:`denoise` (``DENOISES``) where they have one; their
    state (parameters and buffers) is what is saved.
    """

    FORMAT: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1
    #: Whether :meth:`cost` is defined (a scalar plausibility one can minimise).
    HAS_COST: ClassVar[bool] = True
    #: Whether :meth:`denoise` is defined.
    DENOISES: ClassVar[bool] = False
    #: How optimisation tasks use the prior (module docstring): ``"cost"``, ``"latent"``, ``"field"`` or ``None``.
    OPTIMISED_AS: ClassVar[Optional[str]] = "cost"
    #: ``(K, 4)`` re-centring rotations (a buffer, registered in ``__init__``).
    reference: torch.Tensor

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.FORMAT:
            _REGISTRY[cls.FORMAT] = cls

    def __init__(self, joint_names: Sequence[str], reference: Optional[torch.Tensor] = None) -> None:
        super().__init__()
        names = tuple(str(n) for n in joint_names)
        if not names or len(set(names)) != len(names):
            raise InputError(f"joint_names should be unique and non-empty, got {list(names)}")
        self._joint_names = names
        K = len(names)
        ref = torch.zeros(K, 4)
        ref[:, 0] = 1
        if reference is not None:
            reference = torch.as_tensor(reference, dtype=torch.float32)
            check_poses(reference, K, name="reference", atol=1e-3)
            if reference.shape != (K, 4):
                raise PoseError(f"reference should be ({K}, 4) unit quaternions, got {tuple(reference.shape)}")
            ref = canonicalize(qnormalize(reference))
        self.register_buffer("reference", ref)
        #: Free-form facts saved with the prior (training data, timings).
        self.provenance: Dict[str, Any] = {}

    # ------------------------------------------------------------------ joints
    @property
    def joint_names(self) -> Tuple[str, ...]:
        return self._joint_names

    @property
    def num_joints(self) -> int:
        return len(self._joint_names)

    def check_poses(self, poses: torch.Tensor, name: str = "poses") -> torch.Tensor:
        """Raise :class:`~nrdf_manifolds.errors.PoseError` unless ``poses`` is ``(..., K, 4)``
        finite unit quaternions (norms within 1e-3 of 1); returns it."""
        return check_poses(poses, self.num_joints, name=name, atol=1e-3)

    def recenter(self, poses: torch.Tensor) -> torch.Tensor:
        r""":math:`q'_j = \bar r_j \otimes q_j`, canonicalised to ``w >= 0`` (``(..., K, 4)``)."""
        return recenter(poses, self.reference)

    def uncenter(self, centred: torch.Tensor) -> torch.Tensor:
        r""":math:`q_j = r_j \otimes q'_j`, canonicalised (the inverse of :meth:`recenter`)."""
        return uncenter(centred, self.reference)

    # ------------------------------------------------------------------ the interface
    def cost(self, poses: torch.Tensor) -> torch.Tensor:
        """``(...)`` differentiable cost of ``poses (..., K, 4)``; lower = more plausible.

        Raises :class:`~nrdf_manifolds.errors.InputTypeError` for priors without one (``HAS_COST`` false)."""
        raise InputTypeError(
            f"{type(self).__name__} has no cost function: it predicts a direction or a score, not a plausibility; use sample() or denoise()"
        )

    def denoise(self, poses: torch.Tensor, *, generator: Optional[torch.Generator] = None) -> "Denoised":
        """Map noisy poses ``(B, K, 4)`` to plausible ones with the prior's own procedure.

        Raises :class:`~nrdf_manifolds.errors.InputTypeError` for priors without one (``DENOISES``
        false); minimise :meth:`cost` instead."""
        raise InputTypeError(f"{type(self).__name__} has no denoising procedure of its own; minimise its cost()")

    @abc.abstractmethod
    def sample(self, n: int, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """``(n, K, 4)`` unit quaternions (``w >= 0``) drawn from the prior."""

    def forward(self, poses: torch.Tensor) -> torch.Tensor:
        return self.cost(poses)

    @abc.abstractmethod
    def _settings(self) -> Dict[str, Any]:
        """JSON-serialisable constructor arguments (beyond joint names)."""

    @classmethod
    @abc.abstractmethod
    def _from_settings(cls, joint_names: Sequence[str], settings: Mapping[str, Any]) -> "PosePrior":
        """An untrained instance with the given settings (its tensors are then loaded)."""

    def _validate_state(self, path: Path) -> None:
        """Subclass hook: raise :class:`BaselineFileError` if the loaded tensors are invalid."""

    # ------------------------------------------------------------------ files
    def save(self, folder: PathLike, *, metrics: Optional[Mapping[str, Any]] = None) -> Path:
        """Write the prior to ``folder`` (created if needed; see the module docstring)."""
        config = {
            "format": self.FORMAT,
            "version": self.VERSION,
            "library": f"nrdf-manifolds {__version__}",
            "joint_names": list(self.joint_names),
            "settings": self._settings(),
            "provenance": dict(self.provenance),
            "metrics": dict(metrics or {}),
        }
        return write_tensor_folder(folder, TENSORS, self.state_dict(), config, config_name=CONFIG)

    @classmethod
    def load(cls, folder: PathLike) -> "PosePrior":
        """Read and validate a prior written by :meth:`save`. ``PosePrior.load`` accepts any
        kind; ``GMMPrior.load`` / ``VAEPrior.load`` refuse a folder holding another kind."""
        folder = Path(folder)
        config = read_config(folder)
        kind = _REGISTRY.get(config.get("format", ""))
        if kind is None:
            for module in _KIND_MODULES:
                importlib.import_module(f"{__package__}.{module}")
            kind = _REGISTRY.get(config.get("format", ""))
        if kind is None:
            raise BaselineFileError(f"{folder / CONFIG}: unknown prior format {config.get('format')!r}; known: {sorted(_REGISTRY)}")
        if cls is not PosePrior and kind is not cls:
            raise BaselineFileError(f"{folder}: holds a {kind.__name__} ({config['format']}), not a {cls.__name__}")
        if config.get("version") != kind.VERSION:
            raise BaselineFileError(f"{folder / CONFIG}: unsupported {kind.__name__} version {config.get('version')!r}")
        path = tensor_file(folder, TENSORS, config, BaselineFileError, "prior", config_name=CONFIG)
        problem = _settings_problem(config.get("settings"))
        if problem:
            raise BaselineFileError(f"{folder / CONFIG}: invalid settings ({problem})")
        try:
            prior = kind._from_settings(config["joint_names"], config["settings"])
        except (KeyError, TypeError, ValueError) as exc:
            raise BaselineFileError(f"{folder / CONFIG}: invalid settings ({exc})") from exc
        expected = prior.state_dict()
        tensors = read_state(path, expected, BaselineFileError)
        for k, v in tensors.items():
            if v.is_floating_point() and not bool(torch.isfinite(v).all()):
                raise BaselineFileError(f"{path}: {k} contains NaN or infinite values")
        prior.load_state_dict({k: v.to(expected[k].dtype) for k, v in tensors.items()})
        ref_off = float((torch.linalg.vector_norm(prior.reference, dim=-1) - 1).abs().max())
        if ref_off > 1e-3:
            raise BaselineFileError(f"{path}: reference rotations are not unit quaternions (| |r| - 1 | up to {ref_off:.3g})")
        prior._validate_state(path)
        prior.provenance = dict(config.get("provenance") or {})
        prior.eval()
        return prior


#: Settings that size a network or a mixture: bounded like a model's widths before anything is
#: allocated (a consistent config.json saying ``hidden: 1e9`` is refused, not built).
_SIZES = ("hidden", "embed", "blocks", "latent_dim", "joint_features", "disc_hidden", "n_components")
_MAX_SIZE = 1 << 16


def _settings_problem(settings: Any) -> Optional[str]:
    """What is wrong with a saved prior's ``settings`` before its constructor sees them: not an
    object, a NaN or infinite number (JSON's ``NaN``/``Infinity``), a number beyond 2**62, or a
    size beyond :data:`_MAX_SIZE`; ``None`` when they are in range."""
    if not isinstance(settings, dict):
        return "not an object"
    for key, value in settings.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if not (math.isfinite(value) and abs(value) <= 2**62):
            return f"{key} must be a finite number, got {value!r}"
        if key in _SIZES and not 0 <= value <= _MAX_SIZE:
            return f"{key} must be in [0, {_MAX_SIZE}], got {value!r}"
    return None


def read_config(folder: PathLike) -> Dict[str, Any]:
    """The ``config.json`` of a saved prior, checked to be one."""
    config = read_json_object(folder, CONFIG, BaselineFileError, "prior")
    if not str(config.get("format", "")).startswith("nrdf_manifolds."):
        raise BaselineFileError(f"{Path(folder) / CONFIG}: not a saved baseline prior")
    return config


def load_baseline(folder: PathLike) -> PosePrior:
    """Load any saved baseline prior (its kind is read from ``config.json``)."""
    return PosePrior.load(folder)


def training_poses(
    poses: Any, joint_names: Optional[Sequence[str]] = None, reference: Optional[torch.Tensor] = None
) -> Tuple[torch.Tensor, Tuple[str, ...], torch.Tensor]:
    """``(poses (N, K, 4) float32, joint names, reference (K, 4))`` for fitting a prior.

    ``poses`` is a :class:`~nrdf_manifolds.data.PoseSet` (its BVH-convention rotations, joint
    names and re-centring reference; ``joint_names`` may pick and order a subset, e.g.
    ``model.joint_names``) or a tensor of BVH-convention rotations (then ``joint_names`` is
    required and ``reference`` defaults to the per-joint Karcher mean of the poses).
    """
    from ..data.poseset import PoseSet, select_joints

    if isinstance(poses, PoseSet):
        names = tuple(joint_names) if joint_names is not None else poses.joint_names
        local = select_joints(poses, names)
        if reference is None:
            pos = {n: i for i, n in enumerate(poses.joint_names)}
            # PoseSet.__post_init__ sets the identity where no reference was given: never None here.
            assert poses.reference is not None
            reference = poses.reference[[pos[n] for n in names]]
    else:
        if joint_names is None:
            raise InputError("fitting a prior on a tensor of poses needs joint_names")
        names = tuple(joint_names)
        local = poses
    if not isinstance(local, torch.Tensor):
        raise PoseError(f"poses should be a PoseSet or a tensor (N, K, 4), got {type(local).__name__}")
    check_poses(local, len(names), name="poses", atol=1e-3)
    if local.dim() != 3 or local.shape[0] < 2:
        raise PoseError(f"poses should be (N, {len(names)}, 4) with N >= 2, got {tuple(local.shape)}")
    local = qnormalize(local.detach().to(torch.float32))
    ref = karcher_mean(local) if reference is None else torch.as_tensor(reference, dtype=torch.float32)
    return local, names, ref
