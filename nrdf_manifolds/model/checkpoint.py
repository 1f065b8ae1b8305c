"""NRDF checkpoints: weights as safetensors plus a JSON description, validated on load.

A checkpoint is a folder with

* ``model.safetensors``: the parameters and buffers (safetensors never executes code);
* ``config.json``: format and version, the model configuration (joint names, parents, widths,
  re-centring rotations, output scale), the skeleton, the library version, data provenance,
  metrics, the SHA-256 of the weights file (``weights_sha256``, :data:`~nrdf_manifolds.files.DIGEST_KEY`: a weights file from another
  checkpoint, a truncated one or an edited one is refused) and the SHA-256 of everything else
  that changes what the model computes or where its joints are, the ``model`` and ``skeleton``
  entries (``config_sha256``, :func:`config_digest`: an edited output scale, parent, joint name
  or bone offset is refused). Provenance and metrics are free to edit.

Weights are checked to be finite on load: a checkpoint of a diverged run is refused.

The folder is the one tensor-folder format of the library (:func:`~nrdf_manifolds.files.write_tensor_folder`,
shared with the baseline priors): both files are written atomically, the weights first, and while
a checkpoint is replaced the weights matching the old ``config.json`` are kept as
``.model.safetensors.previous`` until the new ``config.json`` is in place, so a crash between the
two renames (a killed training run) still leaves a whole checkpoint: :func:`load_checkpoint` then
reads the previous weights.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Callable, Dict, Mapping, Optional, Protocol, Tuple, TypeVar, Union

import torch

from .._version import __version__
from ..errors import CheckpointError
from ..files import previous_tensors, read_json_object, read_state, tensor_file, write_tensor_folder

__all__ = [
    "CONFIG",
    "PRETRAINED",
    "WEIGHTS",
    "CheckpointError",
    "config_digest",
    "pretrained_folder",
    "read_checkpoint",
    "read_config",
    "save_checkpoint",
]

_FORMAT = "nrdf_manifolds.NRDF"
_FORMAT_VERSION = 1
WEIGHTS = "model.safetensors"
CONFIG = "config.json"
#: The weights of the checkpoint being replaced, kept until its new config.json is written.
PREVIOUS = previous_tensors(".", WEIGHTS).name
_PRETRAINED_DIR = Path(__file__).resolve().parents[1] / "assets" / "priors"
PRETRAINED = ("body", "hand")


class _ModelConfig(Protocol):
    def to_dict(self) -> Dict[str, object]: ...


class _SavedModel(Protocol):
    """What :func:`save_checkpoint` uses of a model (an :class:`~nrdf_manifolds.model.NRDF`): its
    ``config`` (written as the ``"model"`` entry) and its ``state_dict()`` (the weights)."""

    @property
    def config(self) -> _ModelConfig: ...

    def state_dict(self) -> Mapping[str, torch.Tensor]: ...


#: The model class a :func:`read_checkpoint` caller builds (it gets the same class back).
_ModelT = TypeVar("_ModelT", bound=torch.nn.Module)


def config_digest(config: Mapping[str, Any]) -> str:
    """Hex SHA-256 of the parts of a checkpoint's ``config.json`` that change what the model
    computes or how its output is used: the ``model`` configuration (joints, parents, widths,
    re-centring, feature standardisation, output scale) and the ``skeleton`` (tree and offsets,
    used by forward kinematics in IK and drawing). Taken over canonical JSON (sorted keys, no
    spaces), so it is the same before writing and after reading the file back."""
    covered = {"model": config.get("model"), "skeleton": config.get("skeleton")}
    text = json.dumps(json.loads(json.dumps(covered)), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def save_checkpoint(
    model: _SavedModel,
    folder: Union[str, os.PathLike],
    *,
    skeleton: Optional[Mapping[str, Any]] = None,
    provenance: Optional[Mapping[str, Any]] = None,
    metrics: Optional[Mapping[str, Any]] = None,
    extra_tensors: Optional[Mapping[str, torch.Tensor]] = None,
) -> Path:
    """Write ``model`` (a module with a ``config.to_dict()``, e.g. an
    :class:`~nrdf_manifolds.model.NRDF`) to ``folder`` (created if needed); returns the folder.

    ``extra_tensors`` (e.g. optimiser state for resuming) are stored beside the weights under a
    ``"train/"`` prefix and ignored by :func:`load_checkpoint`.
    """
    tensors = dict(model.state_dict())
    for k, v in (extra_tensors or {}).items():
        tensors[f"train/{k}"] = v
    config = {
        "format": _FORMAT,
        "version": _FORMAT_VERSION,
        "library": f"nrdf-manifolds {__version__}",
        "model": model.config.to_dict(),
        "skeleton": dict(skeleton) if skeleton is not None else None,
        "provenance": dict(provenance or {}),
        "metrics": dict(metrics or {}),
    }
    config["config_sha256"] = config_digest(config)
    return write_tensor_folder(folder, WEIGHTS, tensors, config, config_name=CONFIG)


def read_config(folder: Union[str, os.PathLike]) -> Dict[str, Any]:
    """The validated ``config.json`` of a checkpoint folder."""
    folder = Path(folder)
    path = folder / CONFIG
    config = read_json_object(folder, CONFIG, CheckpointError, "checkpoint")
    if config.get("format") != _FORMAT:
        raise CheckpointError(f"{path}: not an NRDF checkpoint")
    if config.get("version") != _FORMAT_VERSION:
        raise CheckpointError(f"{path}: unsupported checkpoint version {config.get('version')!r}")
    if "config_sha256" not in config:
        raise CheckpointError(f"{path}: no config_sha256 (written by an older nrdf-manifolds, or edited); save the model again to use it")
    try:
        digest = config_digest(config)
    except (TypeError, ValueError) as exc:  # NaN or objects json cannot write
        raise CheckpointError(f"{path}: invalid model configuration ({exc})") from exc
    if digest != config["config_sha256"]:
        raise CheckpointError(f"{path}: the model configuration or skeleton was edited (config_sha256 does not match)")
    return config


def read_checkpoint(
    folder: Union[str, os.PathLike], build: Callable[[Mapping[str, Any]], _ModelT]
) -> Tuple[_ModelT, Dict[str, Any], Dict[str, torch.Tensor]]:
    """Read and validate a checkpoint folder; ``build`` makes the (untrained) module from the
    ``"model"`` entry of ``config.json`` (so this module need not know the model class; see
    :func:`nrdf_manifolds.model.load_checkpoint`).

    Returns ``(model with the weights loaded, in eval mode, config dict, the "train/" tensors
    without their prefix)``; sets ``model.skeleton`` when the checkpoint has one. Never unpickles.
    """
    folder = Path(folder)
    config = read_config(folder)
    weights = tensor_file(folder, WEIGHTS, config, CheckpointError, "checkpoint", config_name=CONFIG)
    if not isinstance(config.get("model"), dict):
        raise CheckpointError(f"{folder / CONFIG}: invalid model configuration (no 'model' object)")
    try:
        model = build(config["model"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"{folder / CONFIG}: invalid model configuration ({exc})") from exc
    expected = model.state_dict()
    tensors = read_state(weights, expected, CheckpointError, skip_prefix="train/")
    state = {k: v for k, v in tensors.items() if not k.startswith("train/")}
    bad = [k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise CheckpointError(f"{weights}: NaN or infinite weights in {bad[:3]} (a diverged training run?)")
    for k in ("reference", "feature_mean", "feature_scale"):
        # the configuration's copies of these buffers must be the weights' (an edit would be ignored)
        if getattr(model.config, k, None) is not None and not torch.allclose(state[k].float(), expected[k], atol=1e-6):
            raise CheckpointError(f"{folder / CONFIG}: model.{k} differs from the one in {WEIGHTS} (edited?)")
    model.load_state_dict(state)
    model.eval()
    if config.get("skeleton"):
        from ..data.skeleton import Skeleton

        try:
            model.skeleton = Skeleton.from_dict(config["skeleton"])  # type: ignore[assignment]  # torch's stub of Module.__setattr__ takes Tensor | Module values only; any value sets a plain attribute
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise CheckpointError(f"{folder / CONFIG}: invalid skeleton ({exc})") from exc
    return model, config, {k[len("train/") :]: v for k, v in tensors.items() if k.startswith("train/")}


def pretrained_folder(name: str) -> Path:
    """Folder of a shipped prior, ``"body"`` or ``"hand"``."""
    if name not in PRETRAINED:
        raise CheckpointError(f"unknown pretrained prior {name!r}; shipped: {', '.join(PRETRAINED)}")
    return _PRETRAINED_DIR / name
