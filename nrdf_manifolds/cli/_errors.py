"""The command line's one error line: a library message with its Python argument names turned
into the running command's flags.

The library names what it was given as Python arguments (``samples=0``,
``"temporal must be a finite number >= 0"``: the form :func:`~nrdf_manifolds.checks.check_finite`
writes); a user of ``nrdf make-training-set`` typed ``--samples``. :func:`cli_message` maps each
such name to the option string of the command's parser whose ``dest`` it is, so that the mapping
lives here once and every check stays in the library.
"""

from __future__ import annotations

import argparse
import re
from typing import Dict, Optional

__all__ = ["cli_message", "flag_names", "command_parser"]


def command_parser(parser: argparse.ArgumentParser, command: Optional[str]) -> Optional[argparse.ArgumentParser]:
    """The subparser of ``command`` in ``parser`` (``None`` when there is none)."""
    if command is None:
        return None
    for action in parser._actions:  # argparse keeps its subparsers there, and nowhere public
        if isinstance(action, argparse._SubParsersAction):
            return action.choices.get(command)
    return None


def flag_names(parser: argparse.ArgumentParser) -> Dict[str, str]:
    """``{dest: its first long option string}`` of every optional argument of ``parser``
    (``{"samples": "--samples", "batch_size": "--batch", "lr": "--lr"}``)."""
    names: Dict[str, str] = {}
    for action in parser._actions:
        longs = [s for s in action.option_strings if s.startswith("--")]
        if longs and action.dest not in names and action.dest != "help":
            names[action.dest] = longs[0]
    return names


def cli_message(parser: Optional[argparse.ArgumentParser], message: str) -> str:
    """``message`` with every Python argument name of the command's options written as its flag.

    A name is taken as an argument where the library writes one: ``name=`` (``samples=0`` ->
    ``--samples 0``, ``samples=`` -> ``--samples``, ``overwrite=True`` -> ``--overwrite``), or
    as the subject that opens the message or a clause after ``": "`` and is followed by ``must``
    or ``should`` (``"samples must be ..."``, the form of
    :func:`~nrdf_manifolds.checks.check_finite`). Names that are no option of the
    command (a positional argument, a word of the sentence, a tensor between backquotes) are
    left as they are.
    """
    if parser is None:
        return message
    names = flag_names(parser)
    if not names:
        return message
    alternatives = "|".join(sorted(map(re.escape, names), key=len, reverse=True))

    message = re.sub(rf"(?<![\w.-])({alternatives})=True\b", lambda m: names[m.group(1)], message)  # a flag: given, no value
    message = re.sub(
        rf"(?<![\w.-])({alternatives})=(?=(\S)?)",
        lambda m: names[m.group(1)] + (" " if m.group(2) and m.group(2) not in ",;)" else ""),
        message,
    )
    message = re.sub(rf"(^|: )({alternatives}) (must|should) ", lambda m: f"{m.group(1)}{names[m.group(2)]} {m.group(3)} ", message)
    return message
