"""What every baseline prior shares (baselines/base.py): loading a saved folder in a process that has
imported none of the prior classes."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from nrdf_manifolds.baselines import GMMSettings, fit_gmm
from nrdf_manifolds.data import PoseSet

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_load_baseline_in_a_fresh_process_finds_the_kind_of_the_folder(tmp_path):
    # nrdf_manifolds.baselines imports its classes on first use, so a process that only loads a prior
    # has registered no kind until load imports the modules that define them
    poses = PoseSet.from_asset("body-train").subset(slice(0, 24128, 16))
    prior = fit_gmm(poses, GMMSettings(n_components=2, seed=0))
    prior.save(tmp_path / "gmm")
    expected = prior.cost(poses.local_quaternions()[:4]).tolist()
    code = (
        "import sys, json, torch\n"
        "from nrdf_manifolds.baselines import load_baseline\n"
        "from nrdf_manifolds.data import PoseSet\n"
        "prior = load_baseline(sys.argv[1])\n"
        "poses = PoseSet.from_asset('body-train').subset(slice(0, 24128, 16))\n"
        "print(type(prior).__name__, json.dumps(prior.cost(poses.local_quaternions()[:4]).tolist()))\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "gmm")], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    name, values = out.stdout.strip().split(" ", 1)
    assert name == "GMMPrior"
    torch.testing.assert_close(torch.tensor(json.loads(values)), torch.tensor(expected))
