"""``nrdf ik`` end to end on a real clip and on npz/json observations, and its one-line errors.

(Named ``test_ik_command.py``, not ``test_ik.py``: the test folders have no ``__init__.py``, so two
test modules with one basename would collide under pytest's default import mode.)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nrdf_manifolds.cli import main
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.model import NRDF

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CLIPS = Path(__file__).resolve().parents[1] / "data" / "clips"
WALK = CLIPS / "dataset-1_walk_normal_001.bvh"


def test_ik_from_a_bvh_frame_with_hidden_joints(tmp_path, capsys):
    out, png = tmp_path / "hyp.npz", tmp_path / "hyp.png"
    args = [
        "ik",
        "--observed",
        str(WALK),
        "--frame",
        "40",
        "--setting",
        "end-effectors",
        "--hypotheses",
        "3",
        "--out",
        str(out),
        "--png",
        str(png),
        "--quiet",
    ]
    assert main(args) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("ik: 3 hypotheses from 4 of 21 joints visible (end-effectors)") and "3/3 below 3 cm" in line
    hyp = PoseSet.load(out)
    model = NRDF.from_pretrained("body")
    assert len(hyp) == 3 and hyp.joint_names == model.joint_names
    info = hyp.provenance["ik"]
    assert info["visible_joints"] == ["Hand_L", "Hand_R", "Foot_L", "Foot_R"] and max(info["mpjpe_cm"]) < 3.0
    assert len(info["root_positions"]) == 3 and all(info["converged"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_ik_from_npz_and_json_observations(tmp_path, capsys):
    hand = NRDF.from_pretrained("hand")
    names = hand.skeleton.names
    positions = PoseSet.from_asset("hand-val").positions(10)[0].numpy()
    visible = np.zeros(len(names), dtype=bool)
    visible[[names.index(n) for n in hand.skeleton.groups["fingertips"]]] = True
    src = tmp_path / "obs.npz"
    np.savez(src, positions=np.where(visible[:, None], positions, np.nan), visible=visible, joint_names=np.array(names))
    out = tmp_path / "a.npz"
    assert main(["ik", "--model", "hand", "--observed", str(src), "--out", str(out), "--hypotheses", "2", "--stop-cm", "1", "--quiet"]) == 0
    assert "from 5 of 17 joints visible" in capsys.readouterr().out
    assert len(PoseSet.load(out)) == 2
    given = tmp_path / "obs.json"
    given.write_text(json.dumps({"positions": {n: positions[names.index(n)].tolist() for n in hand.skeleton.groups["fingertips"]}}))
    assert main(["ik", "--model", "hand", "--observed", str(given), "--out", str(tmp_path / "b.npz"), "--hypotheses", "2", "--quiet"]) == 0
    assert "from 5 of 17 joints visible" in capsys.readouterr().out


@pytest.mark.parametrize(
    "content, message",
    [
        ({"positions": {"Hand_X": [0, 0, 0]}}, "unknown joints ['Hand_X']"),
        ({"positions": {}}, "no joint as visible"),
        ({"positions": [[0, 0, 0]] * 20, "visible": [True] * 20}, "'positions' has 20 rows, the skeleton has 21"),
        ({"positions": {"Hand_L": [0, "a", 0]}}, "position of Hand_L should be three numbers"),
    ],
)
def test_bad_json_gives_a_one_line_error_and_no_output(tmp_path, capsys, content, message):
    src = tmp_path / "obs.json"
    src.write_text(json.dumps(content))
    out = tmp_path / "out.npz"
    assert main(["ik", "--observed", str(src), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("nrdf ik: error:") and message in err and "\n" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == [src]


def test_other_bad_inputs(tmp_path, capsys):
    out = tmp_path / "out.npz"
    bad_npz = tmp_path / "obs.npz"
    np.savez(bad_npz, positions=np.zeros((21, 3)), visible=np.ones(21))  # float mask
    cases = [
        (["--observed", str(bad_npz)], "boolean mask"),
        (["--observed", str(WALK)], "needs --frame"),
        (["--observed", str(WALK), "--frame", "9999"], "out of range"),
        (["--observed", str(WALK), "--frame", "0", "--setting", "fingertips"], "not one for a body skeleton"),
        (["--observed", str(tmp_path / "missing.npz")], "no such observation file"),
    ]
    for extra, message in cases:
        assert main(["ik", *extra, "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("nrdf ik: error:") and message in err and "\n" not in err, (extra, err)
        assert not out.exists()
