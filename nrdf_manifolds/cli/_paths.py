"""Checks on the commands' output paths, made at the start of ``run`` before any expensive work.

A command's output file goes into an existing, writable folder: a missing folder is an error
(a typo in ``--out`` should not silently create a tree), and so is a read-only one. For commands
whose ``--out`` is itself a folder (``train``, ``demo``) the folder may be created, but its parent
must exist and be writable.

Read-only is judged by ``os.access`` and also by the folder's permission bits: ``root`` may write
into a folder without write bits, yet a folder marked read-only (``chmod a-w``) should be refused
for everyone, and before an hour of training rather than at its first checkpoint.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Optional, Union

from ..errors import NRDFError

__all__ = ["OutputPathError", "check_output_file", "check_output_folder"]


class OutputPathError(NRDFError, ValueError):
    """An output path cannot be written: its folder is missing, not a folder, or read-only."""


def _folder_problem(folder: Path) -> Optional[str]:
    if not folder.exists():
        return f"{folder} does not exist"
    if not folder.is_dir():
        return f"{folder} is not a folder"
    mode = stat.S_IMODE(folder.stat().st_mode)
    if not os.access(folder, os.W_OK | os.X_OK) or mode & 0o222 == 0:
        return f"{folder} is read-only"
    return None


def _parent(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def check_output_file(path: Union[None, str, os.PathLike], what: str = "--out") -> None:
    """Refuse an output file path whose folder is missing or read-only, or that is a folder."""
    if path is None:
        return
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{what} {path} is a folder; give a file name")
    problem = _folder_problem(_parent(path))
    if problem:
        raise OutputPathError(f"{what} {path}: {problem}")


def check_output_folder(path: Union[str, os.PathLike], what: str = "--out") -> None:
    """Refuse an output folder that is a file or read-only, or that is missing with a missing or
    read-only parent (a missing folder itself is fine: the command creates it)."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise OutputPathError(f"{what} {path} exists and is not a folder")
        problem = _folder_problem(path)
    else:
        problem = _folder_problem(_parent(path))
    if problem:
        raise OutputPathError(f"{what} {path}: {problem}")
