"""The ``nrdf`` command line: one module per subcommand, each with ``add_parser`` and ``run``.

Errors the user can fix (missing or malformed files, bad arguments) end the command with a one-line
``nrdf <command>: error: ...`` message on stderr and exit status 2, never a traceback. The checks
are the library's: :func:`main` catches :class:`~nrdf_manifolds.errors.NRDFError` once and writes
the Python argument names of its message as the command's flags (:mod:`._errors`); a command
checks by itself only what the library cannot see (combinations of flags, its own caps). Output paths
are checked before any work (:mod:`._paths`): a missing or read-only folder is such an error, and a
failed command leaves no output file and no temporary file behind.
"""

from __future__ import annotations

import argparse
import sys
from typing import List, Optional

from .._version import __version__
from ..errors import NRDFError
from . import demo, denoise, fit, generate, ik, make_training_set, prepare, show, train
from ._errors import cli_message, command_parser

COMMANDS = {
    "prepare": prepare,
    "show": show,
    "make-training-set": make_training_set,
    "train": train,
    "denoise": denoise,
    "generate": generate,
    "ik": ik,
    "fit": fit,
    "demo": demo,
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nrdf",
        description="Neural Riemannian Distance Field pose priors: data preparation and tools.",
    )
    parser.add_argument("--version", action="version", version=f"nrdf-manifolds {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module in COMMANDS.items():
        module.add_parser(sub)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        from ._paths import output_locked

        with output_locked(args.command, getattr(args, "out", None)):  # one run per output (see _paths)
            return int(args.run(args) or 0)
    except (NRDFError, OSError) as exc:
        message = str(exc) if not isinstance(exc, OSError) or not exc.filename else f"{exc.filename}: {exc.strerror}"
        message = " ".join(line.strip() for line in message.splitlines() if line.strip())  # one line, always
        message = cli_message(command_parser(parser, args.command), message)  # samples= -> --samples
        print(f"nrdf {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"nrdf {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
