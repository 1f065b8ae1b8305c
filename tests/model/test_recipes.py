"""nrdf train's recipe follows the skeleton: the hand's for a hand, the body's for every other set, of any size."""

from __future__ import annotations

import pytest

from nrdf_manifolds.cli import main
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.model import training as T
from nrdf_manifolds.model.recipes import BODY_MAX_EPOCHS, BODY_MIN_EPOCHS, RECIPES, body_epochs, choose_recipe
from nrdf_manifolds.model.settings import TrainSettings


@pytest.mark.parametrize("poses", [40, 4_043, 24_128, 1_000_000])
@pytest.mark.parametrize("kind, expected", [("hand", "hand"), ("body", "body"), ("smpl", "body"), ("unknown", "body")])
def test_the_recipe_follows_the_skeleton_not_the_size(poses, kind, expected):
    recipe = choose_recipe(poses, 20, kind, 100_000)
    sized = {} if expected == "hand" else {"epochs": body_epochs(poses, 100_000)}
    assert recipe.name == expected and recipe.overrides == {**RECIPES[expected], **sized}
    assert f"{poses:,} data poses" in recipe.reason


@pytest.mark.parametrize(
    "poses, samples, epochs",
    [(24_128, 100_000, 12), (4_043, 100_000, 6), (488, 100_000, 3), (40, 1_000_000, 3), (4_043, 20_000, 12), (10, 0, 12)],
)
def test_the_body_main_stage_is_sized_to_the_data(poses, samples, epochs):
    """12 epochs for the shipped body set, fewer where the samples would visit each pose more often."""
    assert body_epochs(poses, samples) == epochs
    assert BODY_MIN_EPOCHS <= epochs <= BODY_MAX_EPOCHS
    reason = choose_recipe(poses, 20, "body", samples).reason
    assert f"{epochs} epochs of the main stage" in reason and (("not 12" in reason) == (epochs < 12))


def test_the_body_recipe_caps_at_the_shipped_epochs():
    assert BODY_MAX_EPOCHS == TrainSettings().epochs


def test_the_hand_recipe_differs_from_the_defaults_where_it_says():
    assert "epochs" not in choose_recipe(300, 16, "hand", 1_000_000).overrides
    d = TrainSettings()
    assert RECIPES["body"] == {}
    assert RECIPES["hand"]["gradient_weight"] != d.gradient_weight and RECIPES["hand"]["finetune_mix"] != d.finetune_mix


@pytest.mark.parametrize(
    "asset, given, expected",
    [
        ("body-val", [], {"gradient_weight": 0.03, "finetune_mix": 0.25, "recipe": "body"}),
        ("hand-val", [], {"gradient_weight": 0.1, "finetune_mix": 0.0, "recipe": "hand"}),
        ("body-val", ["--gradient-weight", "0.2"], {"gradient_weight": 0.2, "finetune_mix": 0.25, "recipe": "body"}),
        ("body-val", ["--finetune-mix", "0.5"], {"gradient_weight": 0.03, "finetune_mix": 0.5, "recipe": "body"}),
    ],
)
def test_nrdf_train_takes_the_recipe_of_a_small_set_from_its_skeleton(
    asset, given, expected, tmp_path, monkeypatch, capsys, one_torch_thread
):
    """A few hundred poses of a body (fewer than the shipped hand set) still take the body recipe;
    an option given on the command line wins over the recipe and is named."""
    poses = PoseSet.from_asset(asset)
    poses.subset(list(range(0, len(poses), len(poses) // 300))[:300]).save(tmp_path / "few.npz")
    train_set = tmp_path / "train.npz"
    assert (
        main(["make-training-set", str(tmp_path / "few.npz"), "--samples", "40", "--samples-only", "--out", str(train_set), "--quiet"]) == 0
    )
    seen = {}
    real_train = T.train

    def spy(train_set, out, settings, **kw):
        seen["settings"] = settings
        return real_train(train_set, out, settings, **kw)

    monkeypatch.setattr(T, "train", spy)
    capsys.readouterr()
    tiny = ["--epochs", "1", "--batch-size", "16", "--encoder-hidden", "4", "--encoder-out", "4", "--decoder", "8"]
    assert main(["train", str(train_set), "--out", str(tmp_path / "m"), *tiny, *given, "--quiet"]) == 0
    out = capsys.readouterr().out
    assert seen["settings"].gradient_weight == expected["gradient_weight"] and seen["settings"].finetune_mix == expected["finetune_mix"]
    assert f"recipe {expected['recipe']}: 300 data poses" in out
    assert ("given: --gradient-weight 0.2" in out) == (given[:1] == ["--gradient-weight"])
    assert ("given: --finetune-mix 0.5, --epochs 1" in out) == (given[:1] == ["--finetune-mix"])


@pytest.mark.parametrize("samples, given, epochs", [(20_000, [], 3), (40, [], 12), (20_000, ["--epochs", "5"], 5)])
def test_nrdf_train_sizes_the_body_main_stage_to_its_set(samples, given, epochs, tmp_path, monkeypatch):
    """300 body poses and 20,000 samples: 3 epochs, not 12, unless --epochs says otherwise."""
    poses = PoseSet.from_asset("body-val")
    poses.subset(list(range(0, 3000, 10))).save(tmp_path / "few.npz")
    train_set = tmp_path / "train.npz"
    args = ["make-training-set", str(tmp_path / "few.npz"), "--samples", str(samples), "--samples-only", "--candidates", "10"]
    assert main([*args, "--out", str(train_set), "--quiet"]) == 0
    seen = {}
    monkeypatch.setattr(T, "train", lambda train_set, out, settings, **kw: seen.update(settings=settings))
    assert main(["train", str(train_set), "--out", str(tmp_path / "m"), *given, "--quiet"]) == 0
    assert seen["settings"].epochs == epochs
