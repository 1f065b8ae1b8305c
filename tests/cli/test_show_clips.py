"""``nrdf show`` of BVH and AMASS clips, ``--quiet`` keeping the final line, and the prepare report's units."""

from __future__ import annotations

from pathlib import Path

import pytest

from nrdf_manifolds.cli import main
from tests.conftest import write_amass_file, write_body_model_file

CLIPS = Path(__file__).resolve().parents[1] / "data" / "clips"


def test_show_draws_a_bvh_clip(tmp_path, capsys):
    png = tmp_path / "walk.png"
    assert main(["show", str(CLIPS / "dataset-1_walk_normal_001.bvh"), "--index", "0", "60", "--out", str(png)]) == 0
    assert png.stat().st_size > 1000 and "wrote" in capsys.readouterr().out


def test_show_draws_an_amass_clip_with_its_body_model(tmp_path, capsys):
    clip = write_amass_file(tmp_path / "clip.npz", frames=4)
    model = write_body_model_file(tmp_path / "smplh.npz", model="smplh")
    assert main(["show", str(clip), "--index", "0", "3", "--out", str(tmp_path / "a.png")]) == 2
    assert "--body-model" in capsys.readouterr().err
    assert main(["show", str(clip), "--body-model", str(model), "--index", "0", "3", "--out", str(tmp_path / "a.png")]) == 0
    assert (tmp_path / "a.png").stat().st_size > 1000


@pytest.mark.parametrize("kind", ["bvh", "amass"])
def test_prepare_quiet_keeps_the_final_line_and_the_report_names_format_and_unit(kind, tmp_path, capsys):
    clip = CLIPS / "dataset-1_walk_normal_001.bvh" if kind == "bvh" else write_amass_file(tmp_path / "clip.npz", frames=6)
    out = tmp_path / "set.npz"
    assert main(["prepare", str(clip), "--recenter", "--out", str(out), "--quiet"]) == 0
    quiet = capsys.readouterr().out.strip().splitlines()
    assert len(quiet) == 1 and quiet[0].startswith(f"wrote {out}")
    assert main(["prepare", str(clip), "--recenter", "--out", str(out), "--overwrite"]) == 0
    report = capsys.readouterr().out
    assert ("AMASS p50/p90/max" in report) == (kind == "amass") and ("BVH p50/p90/max" in report) == (kind == "bvh")
    assert "rotation angles in degrees" in report
    assert ("1 skeleton unit = 100 cm, metres" in report) if kind == "amass" else ("1 skeleton unit = 1 cm, centimetres" in report)
    assert report.strip().splitlines()[-1].startswith(f"wrote {out}")
