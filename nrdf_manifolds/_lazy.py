"""Package attributes imported on first use (PEP 562), so that ``import nrdf_manifolds`` and the
``nrdf`` command's argument parsing do not pay for torch, FAISS, matplotlib or pymanopt.

A package lists what it re-exports as ordinary ``from .module import name`` statements under
``if TYPE_CHECKING:`` (so type checkers, readers and ``tests/test_layers.py`` see every import),
and ends with ``__getattr__, __dir__ = lazy(__name__, __file__)``: the first lookup of a name imports
its module then, and caches the value on the package. That block is the only table of names.
"""

from __future__ import annotations

import ast
import importlib
import sys
from pathlib import Path
from typing import Any, Callable, Dict, List, Tuple

__all__ = ["lazy"]


def _exports(path: str) -> Dict[str, Tuple[str, str]]:
    """``{public name: (relative module, name in it)}`` from the ``if TYPE_CHECKING:`` block of ``path``."""
    table: Dict[str, Tuple[str, str]] = {}
    for node in ast.parse(Path(path).read_text(encoding="utf-8")).body:
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            for stmt in node.body:
                if isinstance(stmt, ast.ImportFrom) and stmt.level:
                    module = "." * stmt.level + (stmt.module or "")
                    for alias in stmt.names:
                        table[alias.asname or alias.name] = (module, alias.name)
    return table


def lazy(package: str, path: str) -> Tuple[Callable[[str], Any], Callable[[], List[str]]]:
    """``(__getattr__, __dir__)`` for the package ``package`` whose ``__init__.py`` is ``path``."""
    table = _exports(path)

    def __getattr__(name: str) -> Any:
        try:
            module, attr = table[name]
        except KeyError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        if module.strip(".") == "":  # ``from . import data``: a submodule
            value = importlib.import_module(f"{package}.{attr}")
        else:
            value = getattr(importlib.import_module(module, package), attr)
        setattr(sys.modules[package], name, value)  # later lookups do not come here
        return value

    def __dir__() -> List[str]:
        return sorted(set(vars(sys.modules[package])) | set(table))

    return __getattr__, __dir__
