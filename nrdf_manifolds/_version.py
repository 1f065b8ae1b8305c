"""The package version: the latest git tag (``vX.Y.Z``), through setuptools-scm (pyproject.toml's
``[tool.setuptools_scm]``), which writes ``_scm_version.py`` whenever the package is built or installed."""

try:
    from ._scm_version import version as __version__
except ImportError:  # a source tree that was never built or installed
    __version__ = "0+unknown"
