"""The README's code snippets run as written, its commands match .ci/run, and it stays short (the long form is docs/)."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def _python_blocks():
    return re.findall(r"```python\n(.*?)```", README, flags=re.S)


def test_python_snippets_run():
    blocks = _python_blocks()
    assert len(blocks) >= 2
    for block in blocks:
        exec(compile(block, "README.md", "exec"), {})


def test_ci_runs_the_readme_test_command():
    commands = re.findall(r"^(pip install .*pytest.*)$", README, flags=re.M)
    assert len(commands) == 1
    assert commands[0] in (REPO / ".ci" / "run").read_text()


def test_the_readme_is_short():
    """The README is for users (what it is, set-up, one example per entry point, the headline table);
    the long form lives in docs/."""
    size = len((REPO / "README.md").read_bytes())
    assert size <= 8500, f"README.md is {size} bytes; move long-form content to docs/"


def test_ci_runs_the_readme_main_job_command_prefix():
    commands = re.findall(r"^(pip install .*&& nrdf demo)$", README, flags=re.M)
    assert len(commands) == 1
    install = commands[0].split(" && ")[0]
    assert install in (REPO / ".ci" / "run").read_text()


def _command_lines():
    block = README.split("## The command line", 1)[1]
    block = re.search(r"```bash\n(.*?)```", block, flags=re.S).group(1)
    return [line for line in block.splitlines() if line.strip()]


def test_the_command_lines_write_into_one_ignored_scratch_folder():
    lines = _command_lines()
    assert lines[0].startswith("mkdir -p nrdf-scratch && cd nrdf-scratch")
    assert "nrdf-scratch/" in (REPO / ".gitignore").read_text().splitlines()
    for line in lines[2:]:
        assert line.startswith("nrdf ") and "../" not in line.split("#")[0]


import pytest  # noqa: E402


@pytest.mark.slow  # the README's commands end to end (denoise, generate, IK, prepare, a training set, a 2-epoch training): about a minute
def test_the_command_lines_run_in_a_scratch_folder(tmp_path, monkeypatch, capsys):
    import shlex

    from nrdf_manifolds.cli import main

    lines = _command_lines()
    assert lines[1] == "C=../tests/data/clips; H=../tests/data/held-out"
    monkeypatch.chdir(tmp_path)
    for line in lines[2:]:
        line = line.replace("$C", str(REPO / "tests" / "data" / "clips")).replace("$H", str(REPO / "tests" / "data" / "held-out"))
        argv = shlex.split(line, comments=True)
        assert argv[0] == "nrdf" and main(argv[1:]) == 0, line
    out = capsys.readouterr().out
    assert "moved the poses a median" in out and "the added noise put the poses" in out  # denoising shows its effect
    assert "quality on" in out and "warning: trained on only" in out  # the poor prior is reported as poor
    written = sorted(p.name for p in tmp_path.iterdir())
    for name in (
        "clean.bvh",
        "poses.npz",
        "grid.png",
        "hyps.npz",
        "ik.png",
        "mine.npz",
        "train.npz",
        "train.finetune.npz",
        "train.val.npz",
        "prior",
    ):
        assert name in written
