"""The help layout every ``nrdf`` command uses: defaults shown, paragraphs and lists kept."""

from __future__ import annotations

import argparse
import textwrap
from typing import List

__all__ = ["HelpFormatter"]


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with each option's default, ``(default: X)``, after its text.

    No default is shown for flags (``False``), for options without one (``None``), or where the
    text already says what the default is. Descriptions and epilogs are wrapped paragraph by
    paragraph (blank lines between them are kept), and a paragraph of ``*`` items is wrapped item
    by item, so that a list of input formats stays a list.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default is None or action.default is False or action.default is argparse.SUPPRESS or "default" in text.lower():
            return text
        return super()._get_help_string(action) or ""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        out = []
        for paragraph in textwrap.dedent(text).strip().split("\n\n"):
            lines = paragraph.splitlines()
            if lines and lines[0].lstrip().startswith("* "):
                items: List[str] = []
                current: List[str] = []
                for line in lines:
                    if line.lstrip().startswith("* ") and current:
                        items.append(" ".join(current))
                        current = []
                    current.append(line.strip())
                items.append(" ".join(current))
                out.append("\n".join(textwrap.fill(i, width, initial_indent=indent, subsequent_indent=indent + "  ") for i in items))
            else:
                out.append(textwrap.fill(" ".join(line.strip() for line in lines), width, initial_indent=indent, subsequent_indent=indent))
        return "\n\n".join(out)
