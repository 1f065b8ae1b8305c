"""The tasks' named options, without torch (``nrdf generate --help`` lists them before importing it)."""

from __future__ import annotations

__all__ = ["INITS"]

#: Initial-pose schemes of :func:`~nrdf_manifolds.tasks.generation.generate` (its module docstring).
INITS = ("data", "reference", "uniform")
