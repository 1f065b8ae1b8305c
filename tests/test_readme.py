"""The README's code snippets run as written, and its commands match .ci/run."""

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
