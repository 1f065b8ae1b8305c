"""A checkpoint is refused when anything that changes what it computes was edited: its configuration and skeleton are covered by ``config_sha256``, its weights
by ``weights_sha256`` and must be finite, and ``config.json`` is read with bounds."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from nrdf_manifolds import NRDF
from nrdf_manifolds.errors import CheckpointError
from nrdf_manifolds.files import file_sha256
from nrdf_manifolds.model.checkpoint import CONFIG, WEIGHTS, config_digest, pretrained_folder


@pytest.fixture
def copy(tmp_path) -> Path:
    folder = tmp_path / "body"
    shutil.copytree(pretrained_folder("body"), folder)
    return folder


def _edit(folder: Path, edit, rehash: bool = False) -> None:
    config = json.loads((folder / CONFIG).read_text())
    edit(config)
    if rehash:
        config["config_sha256"] = config_digest(config)
    (folder / CONFIG).write_text(json.dumps(config))


def _swap_hands(config):
    names = config["model"]["joint_names"]
    i, j = names.index("Hand_L"), names.index("Hand_R")
    names[i], names[j] = names[j], names[i]


EDITS = {
    "output_scale x1000": lambda c: c["model"].update(output_scale=c["model"]["output_scale"] * 1000),
    "parents a star": lambda c: c["model"].update(parents=[-1] * len(c["model"]["parents"])),
    "Hand_L and Hand_R swapped": _swap_hands,
    "skeleton offsets x10": lambda c: c["skeleton"].update(offsets=[[10 * v for v in row] for row in c["skeleton"]["offsets"]]),
    "config_sha256 removed": lambda c: c.pop("config_sha256"),
}


@pytest.mark.parametrize("name", list(EDITS))
def test_an_edited_configuration_or_skeleton_is_refused(copy, name):
    _edit(copy, EDITS[name])
    with pytest.raises(CheckpointError, match="edited"):
        NRDF.load(copy)


def test_the_shipped_priors_carry_both_digests_and_load():
    for name in ("body", "hand"):
        config = json.loads((pretrained_folder(name) / CONFIG).read_text())
        assert config["config_sha256"] == config_digest(config)
        assert config["weights_sha256"] == file_sha256(pretrained_folder(name) / WEIGHTS)
        assert NRDF.from_pretrained(name).joint_names == tuple(config["model"]["joint_names"])


def test_provenance_and_metrics_may_be_edited(copy):
    _edit(copy, lambda c: c["provenance"].update(note="moved to another disk") or c["metrics"].clear())
    assert NRDF.load(copy).num_joints == 20


def test_non_finite_weights_are_refused(copy):
    tensors = load_file(str(copy / WEIGHTS))
    tensors["enc_w1"][0, 0, 0] = float("nan")
    save_file(tensors, str(copy / WEIGHTS))
    _edit(copy, lambda c: c.update(weights_sha256=file_sha256(copy / WEIGHTS)))
    with pytest.raises(CheckpointError, match=r"NaN or infinite weights in \['enc_w1'\]"):
        NRDF.load(copy)


def test_a_huge_width_is_refused_before_anything_is_allocated(copy):
    _edit(copy, lambda c: c["model"].update(encoder_hidden=1e9), rehash=True)
    with pytest.raises(CheckpointError, match=r"encoder_hidden must be an integer in \[1, 65536\], got 1000000000.0"):
        NRDF.load(copy)
    _edit(copy, lambda c: c["model"].update(encoder_hidden=60000, decoder=[60000, 60000]), rehash=True)
    with pytest.raises(CheckpointError, match="parameters, more than"):
        NRDF.load(copy)


def test_deep_json_and_a_device_as_config_are_one_line_errors(copy):
    (copy / CONFIG).write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(CheckpointError, match="corrupted JSON .nested too deeply."):
        NRDF.load(copy)
    (copy / CONFIG).unlink()
    os.symlink("/dev/zero", copy / CONFIG)
    with pytest.raises(CheckpointError, match="not a regular file"):
        NRDF.load(copy)
    (copy / CONFIG).unlink()
    (copy / CONFIG).write_text(" " * (17 << 20))
    with pytest.raises(CheckpointError, match="larger than 16 MiB"):
        NRDF.load(copy)


def test_a_checkpoint_saved_again_carries_the_digest_of_what_it_computes(copy, tmp_path):
    model = NRDF.load(copy)
    again = model.save(tmp_path / "again", skeleton=json.loads((copy / CONFIG).read_text())["skeleton"])
    config = json.loads((again / CONFIG).read_text())
    assert config["config_sha256"] == config_digest(config)
    x = torch.nn.functional.normalize(torch.randn(5, 20, 4, generator=torch.Generator().manual_seed(0)), dim=-1)
    assert torch.equal(NRDF.load(again)(x), model(x))
