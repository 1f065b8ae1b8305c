"""The training recipe ``nrdf train`` uses by default, chosen by the data (torch-free).

The defaults of :class:`~nrdf_manifolds.model.training.TrainSettings` are the recipe of the
shipped body prior (24,128 poses of 20 joints): 12 epochs and 4 of fine-tuning on normalised
N(0, I) poses with a quarter as many Alg. 1 samples mixed in, batches of 512, L2 labels, the
output Softplus sharpened to beta = 1000, the gradient term (weight 0.03) on a quarter of each
batch, on samples at least 0.3 rad from the data. The shipped hand prior (5,844 poses of 16
joints) was measured best with a heavier gradient term (0.1) and no mix (its card; the choice on
each prior's validation set is recorded in ``tools/build_priors.py``). One recipe does not serve
both, so the recipe follows the number of data poses: :data:`LARGE_SET_POSES` or more take the
body's, fewer the hand's (:data:`SMALL_SET`), and :func:`choose_recipe` says which and why.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, Mapping

__all__ = ["BEFORE_RECIPE", "LARGE_SET_POSES", "SMALL_SET", "Recipe", "choose_recipe"]

#: Data poses from which the body prior's recipe is taken (between the shipped hand set's 5,844
#: and the body set's 24,128; no set between them has been measured).
LARGE_SET_POSES = 10_000

#: The settings in which the recipe for fewer poses (the shipped hand prior's) differs from the
#: defaults (the body prior's).
SMALL_SET: Mapping[str, Any] = {"gradient_weight": 0.1, "finetune_mix": 0.0}


#: The training settings that were the defaults before the recipe (the paper's loss and Softplus
#: output, 10 epochs of batches of 2048, no gradient term, no second stage), which the training
#: benchmarks' rows are defined against: ``TrainSettings(**{**BEFORE_RECIPE, ...})``.
BEFORE_RECIPE: Mapping[str, Any] = {
    "epochs": 10,
    "finetune_epochs": 0,
    "batch_size": 2048,
    "finetune_mix": 0.0,
    "gradient_weight": 0.0,
    "gradient_fraction": 1.0,
    "gradient_min_distance": 0.0,
    "output_beta": 1.0,
}


@dataclass(frozen=True)
class Recipe:
    """A named recipe: the :class:`~nrdf_manifolds.model.training.TrainSettings` fields it
    changes from the defaults (``overrides``) and why it was chosen (``reason``, one sentence)."""

    name: str
    reason: str
    overrides: Dict[str, Any] = field(default_factory=dict)


def choose_recipe(poses: int, joints: int) -> Recipe:
    """The recipe for a training set whose data (label) poses number ``poses``, of ``joints``
    joints: ``"large-set"`` (the shipped body prior's) for at least :data:`LARGE_SET_POSES`
    poses, ``"small-set"`` (the shipped hand prior's) below."""
    if poses >= LARGE_SET_POSES:
        return Recipe(
            "large-set",
            f"{poses:,} data poses of {joints} joints, at least {LARGE_SET_POSES:,}: the shipped body prior's "
            "recipe (gradient weight 0.03, a quarter as many Alg. 1 samples mixed into the second stage)",
        )
    return Recipe(
        "small-set",
        f"{poses:,} data poses of {joints} joints, fewer than {LARGE_SET_POSES:,}: the shipped hand prior's "
        "recipe (gradient weight 0.1, no Alg. 1 samples mixed into the second stage)",
        dict(SMALL_SET),
    )
