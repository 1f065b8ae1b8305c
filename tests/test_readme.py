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
    """Issue 15: the README is for users (what it is, set-up, one example per entry point, the headline table);
    the long form lives in docs/."""
    size = len((REPO / "README.md").read_bytes())
    assert size <= 8500, f"README.md is {size} bytes; move long-form content to docs/"


def test_ci_runs_the_readme_main_job_command_prefix():
    commands = re.findall(r"^(pip install .*&& nrdf demo)$", README, flags=re.M)
    assert len(commands) == 1
    install = commands[0].split(" && ")[0]
    assert install in (REPO / ".ci" / "run").read_text()
