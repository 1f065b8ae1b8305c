"""The documentation site: its configuration covers the whole public API, its snippets run, and the
repository cites only itself (docs sections) and public sources, never a file outside the clone."""

from __future__ import annotations

import pkgutil
import re
from pathlib import Path

import pytest

import nrdf_manifolds

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
MKDOCS = (REPO / "mkdocs.yml").read_text()
#: Packages with no Python API of their own (data files only).
NOT_API = {"assets"}


def _nav_pages():
    return re.findall(r"^\s*-\s*(?:[^:\n]+:\s*)?([\w./-]+\.md)\s*$", MKDOCS, flags=re.M)


def _api_targets():
    targets = set()
    for page in _nav_pages():
        if page.startswith("api/"):
            targets |= set(re.findall(r"^::: ([\w.]+)\s*$", (DOCS / page).read_text(), flags=re.M))
    return targets


def test_every_public_subpackage_and_module_is_in_the_api_reference():
    """A new public subpackage (or top-level module) needs its ``::: nrdf_manifolds.NAME`` on a page under docs/api/
    that mkdocs.yml's nav lists."""
    public = {m.name for m in pkgutil.iter_modules(nrdf_manifolds.__path__) if not m.name.startswith("_") and m.name not in NOT_API}
    assert {"math", "manifolds", "data", "labels", "model", "optim", "tasks", "baselines"} <= public
    missing = {f"nrdf_manifolds.{name}" for name in public} - _api_targets()
    assert not missing, f"not in the API reference: {sorted(missing)}"
    assert "nrdf_manifolds" in _api_targets()


def test_the_nav_lists_every_page_and_only_existing_ones():
    nav = set(_nav_pages())
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")}
    assert nav == pages, {"in nav, no file": sorted(nav - pages), "file, not in nav": sorted(pages - nav)}


def test_mkdocs_is_strict_and_uses_mkdocstrings():
    assert re.search(r"^strict: true$", MKDOCS, flags=re.M)
    assert "mkdocstrings" in MKDOCS and "docs_dir: docs" in MKDOCS


@pytest.mark.parametrize("page", ["usage.md", "data.md", "training.md", "fitting.md"])
def test_docs_python_snippets_run(page):
    blocks = re.findall(r"```python\n(.*?)```", (DOCS / page).read_text(), flags=re.S)
    assert blocks, page
    for block in blocks:
        exec(compile(block, f"docs/{page}", "exec"), {})


# What the repository may not cite: files outside it (the clone is all a maintainer has).
_OUTSIDE = ("DESIGN.md", "../shared", "shared/data", "/work/")


def _cited_files():
    for folder in ("nrdf_manifolds", "tests", "benchmarks", "examples", "tools", "docs", ".ci"):
        for path in (REPO / folder).rglob("*"):
            if path.is_file() and path.suffix in {".py", ".md", ".json", ".txt", ".yml", ".toml", ""}:
                yield path
    yield from (REPO / name for name in ("README.md", "mkdocs.yml", "pyproject.toml", "setup.cfg", "requirements-ci.txt"))


def test_nothing_cites_a_file_outside_the_repository():
    this = Path(__file__).resolve()
    found = []
    for path in _cited_files():
        if path.resolve() == this or not path.is_file():
            continue
        text = path.read_text(errors="ignore")
        found += [f"{path.relative_to(REPO)}: {needle}" for needle in _OUTSIDE if needle in text]
    assert not found, found


def test_the_official_code_is_cited_by_repository_and_commit():
    design = (DOCS / "design.md").read_text()
    assert re.search(r"github\.com/hynann/NRDF\S* at commit `[0-9a-f]{40}`", design)


def test_every_cited_docs_section_exists():
    """Code cites rationale as ``docs/<page>.md, "<heading>"``: the page must have a heading starting so."""
    cite = re.compile(r"""docs/([\w/-]+\.md),\s*(?:"([^"\n]+)"|'(.+?)'(?=[).,:;\s]|$))""", flags=re.M)
    bad = []
    for path in _cited_files():
        if not path.is_file():
            continue
        for page, double, single in cite.findall(path.read_text(errors="ignore")):
            heading = double or single
            target = DOCS / page
            headings = re.findall(r"^#+ (.+)$", target.read_text(), flags=re.M) if target.is_file() else []
            if not any(h.startswith(heading) for h in headings):
                bad.append(f"{path.relative_to(REPO)}: docs/{page}, {heading!r}")
    assert not bad, bad
