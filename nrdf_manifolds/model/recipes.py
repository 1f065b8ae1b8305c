"""The training recipe ``nrdf train`` uses by default, chosen by the data (torch-free).

The defaults of :class:`~nrdf_manifolds.model.training.TrainSettings` are the recipe of the
shipped body prior (24,128 poses of 20 joints): 12 epochs and 4 of fine-tuning on normalised
N(0, I) poses with a quarter as many Alg. 1 samples mixed in, batches of 512, L2 labels, the
output Softplus sharpened to beta = 1000, the gradient term (weight 0.03) on a quarter of each
batch, on samples at least 0.3 rad from the data. The shipped hand prior (5,844 poses of 16
joints) was measured best with a heavier gradient term (0.1) and no mix (its card; the choice on
each prior's validation set is recorded in ``tools/build_priors.py``). One recipe does not serve
both, and what tells them apart is the skeleton, not the number of poses: body sets of 4,043
poses (body-val's clips) and of 488 train a better prior with the body's recipe than with the
hand's, at every seed measured, on poses of other recordings and on poses of the same one
(``benchmarks/own_prior.py``; docs/benchmarks.md, "A user's own body prior"). So hands
(:attr:`~nrdf_manifolds.data.skeleton.Skeleton.kind` ``"hand"``) take :data:`RECIPES`
``["hand"]`` and every other skeleton (Bandai, SMPL-family, any other) the body's, and
:func:`choose_recipe` says which and why.

The body's main stage is sized to the data: a set of few poses for its samples is seen too often
in 12 epochs and the prior memorises it. Its epochs are ``BODY_VISITS_PER_POSE * poses /
samples`` (rounded), between :data:`BODY_MIN_EPOCHS` and the shipped 12: 12 for the shipped body
set (24,128 poses, 100,000 samples), 6 for body-val's clips (4,043 poses, 100,000 samples), 3
for a few hundred poses. On body-val's clips 6 epochs give body-test's noisy poses back closer to
their sources than 12 at both seeds measured, in fewer ``project()`` steps, and on three clips 3
beat 12 (``benchmarks/own_prior.py``). The hand's recipe keeps its 12 epochs, which its
validation set chose.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, Mapping

__all__ = [
    "BEFORE_RECIPE",
    "BODY_MAX_EPOCHS",
    "BODY_MIN_EPOCHS",
    "BODY_VISITS_PER_POSE",
    "RECIPES",
    "Recipe",
    "body_epochs",
    "choose_recipe",
]

#: Recipe name -> the settings in which it differs from the defaults (which are the body's).
RECIPES: Mapping[str, Mapping[str, Any]] = {"body": {}, "hand": {"gradient_weight": 0.1, "finetune_mix": 0.0}}

#: The body's main stage: samples times epochs per data pose it aims at, and its fewest epochs.
BODY_VISITS_PER_POSE = 150
BODY_MIN_EPOCHS = 3
#: The body's most epochs: the shipped body prior's (TrainSettings' default, kept here so this module stays torch-free).
BODY_MAX_EPOCHS = 12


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


def body_epochs(poses: int, samples: int) -> int:
    """The body recipe's main-stage epochs for ``poses`` data poses and ``samples`` training samples:
    ``round(BODY_VISITS_PER_POSE * poses / samples)`` clamped to [:data:`BODY_MIN_EPOCHS`, 12]."""
    if samples <= 0:
        return BODY_MAX_EPOCHS
    return int(min(BODY_MAX_EPOCHS, max(BODY_MIN_EPOCHS, round(BODY_VISITS_PER_POSE * poses / samples))))


def choose_recipe(poses: int, joints: int, kind: str, samples: int) -> Recipe:
    """The recipe for a training set of ``samples`` samples around ``poses`` data poses of
    ``joints`` joints on a skeleton of ``kind`` (:attr:`~nrdf_manifolds.data.skeleton.Skeleton.kind`):
    ``"hand"`` (the shipped hand prior's) for a hand, ``"body"`` (the shipped body prior's, its
    main stage sized by :func:`body_epochs`) for any other skeleton."""
    if kind == "hand":
        return Recipe(
            "hand",
            f"{poses:,} data poses of a hand ({joints} joints): the shipped hand prior's recipe "
            "(gradient weight 0.1, no Alg. 1 samples mixed into the second stage)",
            dict(RECIPES["hand"]),
        )
    what = "a body" if kind in ("body", "smpl") else "a skeleton that is not a hand"
    epochs = body_epochs(poses, samples)
    sized = (
        f"{epochs} epochs of the main stage"
        if epochs == BODY_MAX_EPOCHS
        else f"{epochs} epochs of the main stage, not {BODY_MAX_EPOCHS}: {samples:,} samples over only {poses:,} poses"
    )
    return Recipe(
        "body",
        f"{poses:,} data poses of {what} ({joints} joints): the shipped body prior's recipe "
        f"(gradient weight 0.03, a quarter as many Alg. 1 samples mixed into the second stage, {sized})",
        {**RECIPES["body"], "epochs": epochs},
    )
