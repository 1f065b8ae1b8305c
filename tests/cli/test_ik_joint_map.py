"""``nrdf ik`` on a skeleton the project has never seen (CMU-style): its length unit, and the body
settings refused with one line without a joint map and working with one."""

from __future__ import annotations

import json

import pytest

from nrdf_manifolds.cli import main
from tests.data.cmu_like import CMU_UNIT_CM, JOINT_MAP, write_cmu_like_bvh

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def cmu(tmp_path_factory):
    """A CMU-style clip and a (tiny, poor) prior trained on it with the commands."""
    here = tmp_path_factory.mktemp("cmu")
    clip = write_cmu_like_bvh(here / "cmu.bvh", frames=80)
    assert main(["prepare", str(clip), "--recenter", "--out", str(here / "set.npz"), "--quiet"]) == 0
    assert (
        main(["make-training-set", str(here / "set.npz"), "--samples", "300", "--samples-only", "--out", str(here / "t.npz"), "--quiet"])
        == 0
    )
    assert (
        main(
            [
                "train",
                str(here / "t.npz"),
                "--out",
                str(here / "prior"),
                "--epochs",
                "1",
                "--batch-size",
                "64",
                "--encoder-hidden",
                "4",
                "--encoder-out",
                "4",
                "--decoder",
                "8",
                "--quiet",
            ]
        )
        == 0
    )
    return here, clip


def test_a_body_setting_without_the_joint_groups_is_one_error_line(cmu, capsys):
    here, clip = cmu
    capsys.readouterr()
    code = main(
        [
            "ik",
            "--observed",
            str(clip),
            "--frame",
            "3",
            "--model",
            str(here / "prior"),
            "--setting",
            "end-effectors",
            "--out",
            str(here / "ik.npz"),
            "--hypotheses",
            "2",
            "--max-steps",
            "2",
            "--quiet",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("nrdf ik: error: --setting end-effectors") and "--joint-map" in err[0]
    assert not (here / "ik.npz").exists()


def test_a_joint_map_makes_the_setting_work_and_lengths_are_in_real_cm(cmu, capsys):
    here, clip = cmu
    joint_map = here / "map.json"
    joint_map.write_text(json.dumps(JOINT_MAP))
    capsys.readouterr()
    assert (
        main(
            [
                "ik",
                "--observed",
                str(clip),
                "--frame",
                "3",
                "--model",
                str(here / "prior"),
                "--setting",
                "end-effectors",
                "--joint-map",
                str(joint_map),
                "--out",
                str(here / "ik.npz"),
                "--hypotheses",
                "2",
                "--max-steps",
                "30",
                "--quiet",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "from 4 of 31 joints visible (end-effectors)" in out
    assert "length unit: 1 skeleton unit = " in out and "estimated" in out
    unit = float(out.split("length unit: 1 skeleton unit = ")[1].split(" cm")[0])
    assert abs(unit / CMU_UNIT_CM - 1) < 0.15  # what --stop-cm and the printed MPJPE are measured in
    assert (
        main(
            [
                "ik",
                "--observed",
                str(clip),
                "--frame",
                "3",
                "--model",
                str(here / "prior"),
                "--setting",
                "end-effectors",
                "--joint-map",
                str(joint_map),
                "--unit-cm",
                str(CMU_UNIT_CM),
                "--out",
                str(here / "ik2.npz"),
                "--hypotheses",
                "2",
                "--max-steps",
                "30",
                "--quiet",
            ]
        )
        == 0
    )
    assert "given (--unit-cm)" in capsys.readouterr().out
    bad = here / "bad.json"
    bad.write_text(json.dumps({"Hand_L": "NoSuchJoint"}))
    assert (
        main(
            [
                "ik",
                "--observed",
                str(clip),
                "--frame",
                "3",
                "--model",
                str(here / "prior"),
                "--setting",
                "end-effectors",
                "--joint-map",
                str(bad),
                "--out",
                str(here / "ik3.npz"),
                "--quiet",
            ]
        )
        == 2
    )
    assert "NoSuchJoint" in capsys.readouterr().err
