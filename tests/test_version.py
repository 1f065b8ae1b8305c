"""The version comes from git tags (setuptools-scm) and is the one the installed distribution records."""

from __future__ import annotations

import importlib.metadata
import re

import nrdf_manifolds
from nrdf_manifolds.cli import main


def test_version_is_the_installed_distributions_and_nrdf_prints_it(capsys):
    installed = importlib.metadata.version("nrdf-manifolds")
    assert nrdf_manifolds.__version__ == installed
    # a tag vX.Y.Z gives X.Y.Z; commits after it (or no tag) a .devN+gHASH version
    assert re.fullmatch(r"\d+\.\d+(\.\d+)?(\.dev\d+)?(\+[\w.]+)?", installed), installed
    try:
        main(["--version"])
    except SystemExit as stop:
        assert stop.code == 0
    assert capsys.readouterr().out.strip() == f"nrdf-manifolds {installed}"
