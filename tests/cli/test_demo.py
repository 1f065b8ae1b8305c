"""``nrdf demo``: the README's main job, on the shipped prior and pose sets only."""

from __future__ import annotations

import json

import pytest

from nrdf_manifolds.cli import main

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_demo_prints_the_table_and_writes_every_png(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--poses", "6", "--generate", "2", "--hypotheses", "2", "--max-steps", "30", "--quiet"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    for needle in ("RDFGrad", "Euclidean SGD + renorm", "generate", "IK", str(out.resolve())):
        assert needle in text
    for name in ("denoise.png", "convergence.png", "generated.png", "ik.png", "results.json"):
        assert (out / name).stat().st_size > 0
    text = (out / "results.json").read_text()
    # strict JSON: the cells that do not apply are null, not NaN (which other readers reject)
    rows = json.loads(text, parse_constant=lambda c: pytest.fail(f"results.json holds {c}"))["rows"]
    assert any(v is None for r in rows for v in r.values())
    denoise = [r for r in rows if r["task"] == "denoise"]
    assert len(denoise) == 2
    for r in denoise:  # projection brings the noisy poses onto the prior's zero set
        before, after = (float(v) for v in r["f before -> after (median)"].split(" -> "))
        assert after < 0.1 * before


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--poses", "0"], "--poses must be an integer in [1, 10000], got 0"),
        (["--sigma", "-1"], "--sigma must be a finite number in (0, 1000000], got -1.0"),
        (["--sigma", "nan"], "--sigma must be a finite number in (0, 1000000], got nan"),
        (["--max-steps", "-1"], "--max-steps must be an integer in [1, 1000000], got -1"),
    ],
)
def test_demo_rejects_bad_settings_in_one_line(tmp_path, capsys, argv, message):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_demo_refuses_a_file_as_its_folder(tmp_path, capsys):
    f = tmp_path / "taken"
    f.write_text("keep me")
    assert main(["demo", "--out", str(f)]) == 2
    assert "is not a folder" in capsys.readouterr().err
    assert f.read_text() == "keep me"
