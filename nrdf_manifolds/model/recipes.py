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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, Mapping

__all__ = ["BEFORE_RECIPE", "RECIPES", "Recipe", "choose_recipe"]

#: Recipe name -> the settings in which it differs from the defaults (which are the body's).
RECIPES: Mapping[str, Mapping[str, Any]] = {"body": {}, "hand": {"gradient_weight": 0.1, "finetune_mix": 0.0}}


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


def choose_recipe(poses: int, joints: int, kind: str) -> Recipe:
    """The recipe for a training set of ``poses`` data poses of ``joints`` joints on a skeleton of
    ``kind`` (:attr:`~nrdf_manifolds.data.skeleton.Skeleton.kind`): ``"hand"`` (the shipped hand
    prior's) for a hand, ``"body"`` (the shipped body prior's) for any other skeleton."""
    if kind == "hand":
        return Recipe(
            "hand",
            f"{poses:,} data poses of a hand ({joints} joints): the shipped hand prior's recipe "
            "(gradient weight 0.1, no Alg. 1 samples mixed into the second stage)",
            dict(RECIPES["hand"]),
        )
    what = "a body" if kind in ("body", "smpl") else "a skeleton that is not a hand"
    return Recipe(
        "body",
        f"{poses:,} data poses of {what} ({joints} joints): the shipped body prior's recipe "
        "(gradient weight 0.03, a quarter as many Alg. 1 samples mixed into the second stage)",
        dict(RECIPES["body"]),
    )
