"""Length units of every skeleton kind: known (Bandai cm, ManipNet dm, AMASS m), given, or estimated (CMU-style BVH)."""

from __future__ import annotations

import numpy as np
import pytest

from nrdf_manifolds.data import load_amass, load_bvh
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.data.units import bone_span, length_unit
from tests.conftest import write_amass_file, write_body_model_file
from tests.data.cmu_like import CMU_UNIT_CM, write_cmu_like_bvh


def test_the_shipped_skeletons_have_their_known_units():
    body = length_unit(PoseSet.from_asset("body-train").skeleton)
    hand = length_unit(PoseSet.from_asset("hand-train").skeleton)
    assert (body.cm, body.estimated) == (1.0, False) and "Bandai" in body.how
    assert (hand.cm, hand.estimated) == (10.0, False) and "ManipNet" in hand.how
    # the hand's index finger is about 8 + 4 + 2.5 cm from the wrist centre in those units
    assert 150 < bone_span(PoseSet.from_asset("body-train").skeleton) * body.cm < 250


def test_amass_is_metres_with_or_without_a_body_model(tmp_path):
    clip = write_amass_file(tmp_path / "clip.npz")
    bare = load_amass(clip)
    modelled = load_amass(clip, body_model=write_body_model_file(tmp_path / "smplh.npz", model="smplh"))
    for motion in (bare, modelled):
        unit = length_unit(motion.skeleton)
        assert (unit.cm, unit.estimated) == (100.0, False) and "metres" in unit.how


def test_a_cmu_style_skeleton_is_estimated_and_says_so(tmp_path):
    motion = load_bvh(write_cmu_like_bvh(tmp_path / "cmu.bvh"))
    assert len(motion.skeleton) == 31 and motion.skeleton.kind == "body"  # classed as a body by its Hips, but not in cm
    unit = length_unit(motion.skeleton)
    assert unit.estimated and abs(unit.cm / CMU_UNIT_CM - 1) < 0.15
    assert "estimated" in unit.describe() and "--unit-cm" in unit.describe() and " cm" in unit.describe()
    given = length_unit(motion.skeleton, unit_cm=CMU_UNIT_CM)
    assert given.cm == CMU_UNIT_CM and not given.estimated
    with pytest.raises(ValueError, match="unit_cm"):
        length_unit(motion.skeleton, unit_cm=-1)
    # a Bandai-sized skeleton scaled to metres is not taken for centimetres
    body = PoseSet.from_asset("body-train").skeleton
    from dataclasses import replace

    metres = replace(body, offsets=np.asarray(body.offsets) / 100)
    assert length_unit(metres).estimated and abs(length_unit(metres).cm - 100) < 1
