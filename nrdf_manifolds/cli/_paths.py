"""Checks on the commands' output paths, made at the start of ``run`` before any expensive work.

A command's output file goes into an existing, writable folder: a missing folder is an error
(a typo in ``--out`` should not silently create a tree), and so is a read-only one. For commands
whose ``--out`` is itself a folder (``train``, ``demo``) the folder may be created, but its parent
must exist and be writable.

Read-only is judged by ``os.access`` and also by the folder's permission bits: ``root`` may write
into a folder without write bits, yet a folder marked read-only (``chmod a-w``) should be refused
for everyone, and before an hour of training rather than at its first checkpoint.

An output that is one of the command's inputs (the same file, however it is named: a symlink or a
hard link included) is refused unless ``--overwrite``: the input would be replaced by the output
(a BVH clip by a pose set, 400 poses by 2). The output's format follows its extension; a name
with another one is refused (:func:`check_suffix`).

While a command writes its output it holds the output's lock (:func:`output_locked`, the policy
of :func:`nrdf_manifolds.files.output_lock`): a second run on the same ``--out`` is refused with
one line while the first goes on (``demo``: its output folder). ``train`` and ``make-training-set``
take theirs in the library (under torchrun, on rank 0 only).
"""

from __future__ import annotations

import contextlib
import os
import stat
from pathlib import Path
from typing import ContextManager, Iterable, Optional, Sequence, Union

from ..errors import OutputPathError

__all__ = ["OutputPathError", "check_not_input", "check_output_file", "check_output_folder", "check_suffix", "output_locked"]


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
    """Refuse an output folder that is a file, a broken symbolic link or read-only, or that is missing with a missing or
    read-only parent (a missing folder itself is fine: the command creates it)."""
    path = Path(path)
    if path.is_symlink() and not path.exists():
        raise OutputPathError(f"{what} {path} is a broken symbolic link (to {os.readlink(path)}); remove it or point it at a folder")
    if path.exists():
        if not path.is_dir():
            raise OutputPathError(f"{what} {path} exists and is not a folder")
        problem = _folder_problem(path)
    else:
        problem = _folder_problem(_parent(path))
    if problem:
        raise OutputPathError(f"{what} {path}: {problem}")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def check_not_input(
    out: Union[None, str, os.PathLike],
    inputs: Iterable[Union[None, str, os.PathLike]],
    overwrite: bool = False,
    what: str = "--out",
) -> None:
    """Refuse an output path that is the same file as one of ``inputs`` (``None`` entries are
    skipped), unless ``overwrite``."""
    if out is None or overwrite:
        return
    out = Path(out)
    for given in inputs:
        if given is not None and _same_file(out, Path(given)):
            raise OutputPathError(f"{what} {out} is the input {given}; writing it would replace the input (pass --overwrite to do so)")


def check_suffix(path: Union[None, str, os.PathLike], suffixes: Sequence[str], what: str, kind: str) -> None:
    """Refuse an output path whose extension is not one of ``suffixes`` (``kind`` names the
    format, e.g. ``"a pose set"``): the format follows the extension."""
    if path is None:
        return
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise OutputPathError(f"{what} {path}: {kind} is written, use a {' or '.join(suffixes)} name")


#: Commands whose ``--out`` file :func:`output_locked` locks (``train`` and ``make-training-set``
#: lock in the library), and those whose ``--out`` is a folder it locks.
LOCKED = ("prepare", "show", "denoise", "generate", "ik", "fit")
LOCKED_FOLDERS = ("demo",)


def output_locked(command: str, out: Union[None, str, os.PathLike]) -> ContextManager[None]:
    """The lock on ``command``'s output ``out`` for the whole run; a no-op for other commands,
    without an output, or for an output the command's own checks refuse (a missing or read-only
    folder, a folder given as a file or the reverse, a broken link): they then report it, and
    nothing is created there."""
    if out is None or command not in LOCKED + LOCKED_FOLDERS:
        return contextlib.nullcontext()
    out = Path(out)
    folder = command in LOCKED_FOLDERS
    if _folder_problem(_parent(out)) or out.is_symlink() and not out.exists():
        return contextlib.nullcontext()
    if out.exists() and (not out.is_dir() or _folder_problem(out) if folder else out.is_dir()):
        return contextlib.nullcontext()
    from ..files import output_lock

    return output_lock(out, OutputPathError, f"nrdf {command}", folder=folder)
