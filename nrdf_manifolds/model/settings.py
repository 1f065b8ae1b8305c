"""What determines a training run, without torch: :class:`TrainSettings` and the limits it checks.

``nrdf train --help`` shows these defaults before it imports the numerical stack; the training
loop (:mod:`~nrdf_manifolds.model.training`) and the network (:mod:`~nrdf_manifolds.model.nrdf`)
import them from here, so each default is defined once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from ..checks import check_finite
from ..errors import TrainingError
from ..labels.choices import LABEL_NORMS
from ..math.choices import DEFAULT_POSE_NORM, POSE_NORMS

__all__ = ["EIKONAL_NORM", "FEATURE_STATS", "MAX_WIDTH", "TrainSettings", "TrainingError"]

#: Largest layer width a configuration may ask for (the shipped priors: 512): a ``config.json``
#: saying ``encoder_hidden: 1e9`` is refused, not allocated.
MAX_WIDTH = 1 << 16


#: Settings renamed since checkpoints were first written: recorded key -> field.
RENAMED = {"label": "norm"}

#: The poses the feature standardisation can be measured on (:attr:`TrainSettings.feature_stats`).
FEATURE_STATS = ("clean", "noisy")


@dataclass(frozen=True)
class TrainSettings:
    """Everything that determines a training run (recorded in the checkpoint).

    ``norm`` is the label norm (:data:`~nrdf_manifolds.labels.choices.LABEL_NORMS`): the pose norm
    the network learns the distance in, or ``"chord"``; checkpoints written before it was named
    ``norm`` record it as ``label`` (:meth:`from_dict` reads both).
    """

    norm: str = DEFAULT_POSE_NORM
    # The defaults are the shipped body prior's recipe (model/recipes.py; tests/test_defaults.py
    # holds them to the settings its checkpoint records).
    epochs: int = 12
    finetune_epochs: int = 4
    batch_size: int = 512
    clean_fraction: float = 0.25
    clean_weight: float = 0.2
    lr: float = 1e-3
    min_lr: float = 1e-5
    seed: int = 0
    encoder_hidden: int = 32
    encoder_out: int = 16
    decoder: Sequence[int] = (512, 256, 128)
    val_samples: int = 20000
    eikonal_weight: float = 0.0
    eikonal_fraction: float = 0.25
    finetune_mix: float = 0.25
    gradient_weight: float = 0.03
    gradient_fraction: float = 0.25
    gradient_min_distance: float = 0.3
    segment_fraction: float = 0.0
    output_beta: float = 1000.0
    #: which poses fix the per-feature standardisation (:data:`FEATURE_STATS`): ``"clean"``, the
    #: data poses, or ``"noisy"``, the training samples the network is fitted on.
    feature_stats: str = "clean"

    def __post_init__(self) -> None:
        if self.norm not in LABEL_NORMS:
            raise TrainingError(f"unknown label norm {self.norm!r}; expected one of {LABEL_NORMS}")
        if self.feature_stats not in FEATURE_STATS:
            raise TrainingError(f"unknown feature_stats {self.feature_stats!r}; expected one of {FEATURE_STATS}")

        def check(name: str, *bounds, **kind):  # named as the argument; the command line maps it to its flag
            return check_finite(name, getattr(self, name), *bounds, error=TrainingError, **kind)

        check("epochs", 1, 100_000, integer=True)
        check("finetune_epochs", 0, 100_000, integer=True)
        check("batch_size", 1, 10_000_000, integer=True)
        check("clean_fraction", 0, 1)
        check("clean_weight", 0)
        check("lr", 0, 1e3, lo_open=True)  # above, Adam's float32 step overflows (1e300 is not even a float32)
        check("min_lr", 0)
        check("seed", 0, 2**62, integer=True)
        check("encoder_hidden", 1, MAX_WIDTH, integer=True)
        check("encoder_out", 1, MAX_WIDTH, integer=True)
        check("val_samples", 1, integer=True)
        check("eikonal_weight", 0)
        check("eikonal_fraction", 0, 1, lo_open=True)
        check("finetune_mix", 0, 1000)
        if isinstance(self.decoder, (str, bytes)) or not 1 <= len(tuple(self.decoder)) <= 64:
            raise TrainingError(f"decoder must list 1 to 64 hidden widths, got {self.decoder!r}")
        object.__setattr__(
            self, "decoder", tuple(check_finite("decoder", w, 1, MAX_WIDTH, integer=True, error=TrainingError) for w in self.decoder)
        )
        if self.eikonal_weight > 0 and self.norm not in EIKONAL_NORM:
            raise TrainingError(f"the eikonal term needs a label norm with a known gradient norm {tuple(EIKONAL_NORM)}, got {self.norm!r}")
        check("gradient_weight", 0)
        check("gradient_fraction", 0, 1, lo_open=True)
        check("gradient_min_distance", 0, 10)
        check("segment_fraction", 0, 1)
        check("output_beta", 0, 1e6, lo_open=True)
        if self.segment_fraction > 0 and self.norm != "l2":
            raise TrainingError(f"segment samples are exact for L2 labels only, got norm {self.norm!r}")
        if self.gradient_weight > 0 and self.norm not in POSE_NORMS:
            raise TrainingError(f"the gradient term needs a geodesic label norm {POSE_NORMS}, got {self.norm!r}")

    @classmethod
    def from_dict(cls, recorded: Mapping[str, Any]) -> "TrainSettings":
        """The settings a checkpoint records (``provenance["training"]["settings"]``), old key names included."""
        return cls(**{RENAMED.get(k, k): v for k, v in recorded.items()})

    @property
    def double_backward(self) -> bool:
        """Whether a term of the loss differentiates the field's gradient (single-process only)."""
        return self.eikonal_weight > 0 or self.gradient_weight > 0


#: Riemannian gradient norm of the exact distance field, away from the data and its medial axis,
#: as a function of K: each joint's distance has a unit gradient, and the pose norm combines them.
EIKONAL_NORM = {"l2": lambda K: 1.0, "l1": lambda K: math.sqrt(K), "mean": lambda K: 1.0 / math.sqrt(K)}
