"""The package's architecture as a test: imports point one way down the pipeline, no module
imports itself back through others, and no package attribute hides one of its modules.

Every ``import`` counts, at module level or inside a function: a lazy import is still a
dependency a maintainer has to know about, and so is one under ``if TYPE_CHECKING:``.
"""

from __future__ import annotations

import ast
import importlib
import pkgutil
from pathlib import Path
from typing import Dict, Iterator, List, Set, Tuple

import pytest

import nrdf_manifolds

PACKAGE = Path(nrdf_manifolds.__file__).resolve().parent

#: Layers, bottom first: a module may import from its own layer and the ones before it.
LAYERS: Tuple[Tuple[str, ...], ...] = (
    ("_version", "_scm_version", "_lazy", "errors", "checks", "files", "assets"),
    ("math",),
    ("manifolds", "geoopt", "pymanopt"),
    ("data",),
    ("viz",),
    ("labels",),
    ("model",),
    ("optim",),
    ("baselines",),
    ("tasks",),
    ("cli",),
)
RANK = {name: i for i, names in enumerate(LAYERS) for name in names}


def _modules() -> Iterator[Tuple[str, Path]]:
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield ".".join(("nrdf_manifolds",) + parts), path


def _imports(module: str, path: Path) -> Set[str]:
    """Every nrdf_manifolds module ``module`` imports (absolute names, relative ones resolved)."""
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found: Set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            # "from . import data": the names may be modules themselves
            found.update(f"{target}.{a.name}" for a in node.names if _is_module(f"{target}.{a.name}"))
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
    return {m for m in found if m == "nrdf_manifolds" or m.startswith("nrdf_manifolds.")}


def _is_package(name: str) -> bool:
    rel = name.split(".")[1:]
    return (PACKAGE.joinpath(*rel) / "__init__.py").is_file() if rel else True


def _is_module(name: str) -> bool:
    rel = name.split(".")[1:]
    return bool(rel) and (PACKAGE.joinpath(*rel).with_suffix(".py").is_file() or _is_package(name))


def _layer(module: str) -> int:
    top = module.split(".")[1]
    assert top in RANK, f"{module}: top-level name {top!r} is in no layer of tests/test_layers.py; place it"
    return RANK[top]


GRAPH: Dict[str, Set[str]] = {m: _imports(m, p) for m, p in _modules()}


def test_every_top_level_module_has_a_layer():
    tops = {m.split(".")[1] for m in GRAPH if m != "nrdf_manifolds"}
    assert tops <= set(RANK), sorted(tops - set(RANK))


@pytest.mark.parametrize("module", sorted(m for m in GRAPH if m != "nrdf_manifolds"))
def test_imports_point_down_the_pipeline(module):
    upward = sorted(dep for dep in GRAPH[module] if dep != "nrdf_manifolds" and _layer(dep) > _layer(module))
    assert not upward, f"{module} (layer {LAYERS[_layer(module)]}) imports from a later layer: {upward}"
    # only the package's facade (nrdf_manifolds/__init__.py) may import the facade
    assert "nrdf_manifolds" not in GRAPH[module], f"{module} imports the top-level package; import the module it needs"


def _cycles(graph: Dict[str, Set[str]]) -> List[List[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: Dict[str, int] = {}
    low: Dict[str, int] = {}
    stack: List[str] = []
    on: Set[str] = set()
    out: List[List[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    # A package's __init__ re-exports its modules: the edge module -> its own package is the
    # language's, not a design choice, so it is left out.
    graph = {m: {d for d in deps if not m.startswith(d + ".")} for m, deps in GRAPH.items()}
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def _packages() -> Iterator[str]:
    yield "nrdf_manifolds"
    for info in pkgutil.walk_packages(nrdf_manifolds.__path__, "nrdf_manifolds."):
        if info.ispkg:
            yield info.name


@pytest.mark.parametrize("package", sorted(_packages()))
def test_no_attribute_hides_a_module(package):
    pkg = importlib.import_module(package)
    for info in pkgutil.iter_modules(pkg.__path__):
        if info.name == "__main__":  # importing it runs the command
            continue
        module = importlib.import_module(f"{package}.{info.name}")
        assert getattr(pkg, info.name) is module, (
            f"{package}.{info.name} is {getattr(pkg, info.name)!r}, not the module {module.__name__}: rename the module or the attribute"
        )
