"""Limits of the data layer, without torch (``nrdf prepare --help`` states them before importing it)."""

from __future__ import annotations

__all__ = ["MAX_FPS"]

#: Highest frame rate a pose set (and ``nrdf prepare --fps``) accepts.
MAX_FPS = 10_000.0
