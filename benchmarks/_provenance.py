"""What every benchmark JSON records about the run that wrote it, and the settings without machine paths.

Every script in ``benchmarks/`` puts ``"run": run_record()`` into its JSON and its arguments through
``portable(vars(args))``, so a committed result says which commit and which library versions gave it,
with how many threads, and never where on some machine its files were::

    from benchmarks import _provenance
    payload = {"run": _provenance.run_record(), "settings": _provenance.portable(vars(args)), ...}

The committed results written before this module existed carry a record rebuilt from ``git log``
(the commit that last wrote the file, versions from ``requirements-ci.txt``) marked
``"backfilled": true`` (``python -m benchmarks._provenance --backfill FILE...``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import subprocess
import sys
from pathlib import Path
from typing import Any, Dict, Mapping, Optional

from nrdf_manifolds.files import atomic_path, json_safe

ROOT = Path(__file__).resolve().parents[1]
#: Where benchmarks write what they measured (results and plots, and the pages generated from them):
#: changes there do not change the code a run measures, so they do not make its tree dirty (a benchmark
#: that plots before it records its run, or one that ran beside it in the same checkout, would otherwise).
OUTPUTS = ("benchmarks/results", "docs/results")
#: The libraries whose versions a result depends on, by import name (faiss: the faiss-cpu wheel).
LIBRARIES = ("torch", "geoopt", "pymanopt", "numpy", "faiss")
_PINNED = {"torch": "torch", "geoopt": "geoopt", "pymanopt": "pymanopt", "numpy": "numpy", "faiss": "faiss-cpu"}


def _git(*args: str) -> Optional[str]:
    try:
        out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def run_record() -> Dict[str, Any]:
    """The command, the commit (and whether the work tree's code differed from it: any tracked file outside
    :data:`OUTPUTS`), library versions and thread counts of this run."""
    versions: Dict[str, Optional[str]] = {"python": platform.python_version()}
    for name in LIBRARIES:
        try:
            versions[name] = getattr(__import__(name), "__version__", None)
        except ImportError:
            versions[name] = None
    threads: Dict[str, Any] = {"OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS")}
    if "torch" in sys.modules:
        threads["torch"] = sys.modules["torch"].get_num_threads()
    if "faiss" in sys.modules:
        threads["faiss"] = sys.modules["faiss"].omp_get_max_threads()
    status = _git("status", "--porcelain", "--untracked-files=no", "--", ".", *(f":(exclude){p}" for p in OUTPUTS))
    return {
        "command": command(),
        "commit": _git("rev-parse", "HEAD"),
        "dirty": None if status is None else bool(status),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "versions": versions,
        "threads": threads,
        "cpu_count": os.cpu_count(),
    }


def clean_commit() -> Optional[str]:
    """The commit whose code this run measures, when the work tree's code is that commit's
    (:func:`run_record`'s ``dirty`` is false); ``None`` otherwise. A key for caches of measurements:
    a measurement is only as current as the code that made it."""
    record = run_record()
    return record["commit"] if record["commit"] and record["dirty"] is False else None


def command() -> Optional[str]:
    """How this process was started, ``python -m benchmarks.NAME ARGS`` (paths as :func:`portable` gives them),
    or None outside a ``python -m`` run (a test calling ``main``)."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is None or not spec.name.startswith("benchmarks."):
        return None
    return " ".join(["python", "-m", spec.name, *(str(portable(a)) for a in sys.argv[1:])])


def portable(value: Any) -> Any:
    """``value`` with every filesystem path (a ``Path``, or a string naming an absolute path) reduced to its file name."""
    if isinstance(value, Mapping):
        return {k: portable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [portable(v) for v in value]
    if isinstance(value, os.PathLike):
        return Path(value).name
    if isinstance(value, str) and os.path.isabs(value):
        return Path(value).name
    return value


def write(out: Path, settings: Mapping[str, Any], results: Any) -> None:
    """A benchmark's JSON to ``out``, atomically: the :func:`run_record`, the :func:`portable` ``settings``
    and the ``results``. (Its tables are rendered from this JSON by ``python -m benchmarks.report``.)"""
    record = run_record()
    with atomic_path(out) as tmp:
        tmp.write_text(
            json.dumps(json_safe({"run": record, "settings": portable(settings), "results": results}), allow_nan=False, indent=1)
        )


def _pins() -> Dict[str, str]:
    pins = {}
    for line in (ROOT / "requirements-ci.txt").read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.-]+)==(\S+)", line.strip())
        if m:
            pins[m.group(1).lower()] = m.group(2)
    return pins


def backfill(path: Path) -> Dict[str, Any]:
    """Rewrite a committed result JSON: absolute paths to file names, and a ``"run"`` record from ``git log``.

    The commit is the last one that wrote ``path``; versions are the ones ``requirements-ci.txt`` pinned at that
    commit; the thread count is the one the result itself recorded, if it did (else unknown). Top-level lists
    become ``{"run": ..., "rows": [...]}``. The numbers are left as they are.
    """
    data = json.loads(path.read_text())
    rel = path.resolve().relative_to(ROOT).as_posix()
    commit = _git("log", "-1", "--format=%H", "--", rel)
    date = _git("log", "-1", "--format=%cI", "--", rel)
    pinned = _git("show", f"{commit}:requirements-ci.txt") if commit else None
    pins: Dict[str, str] = {}
    for line in (pinned or "").splitlines():
        m = re.match(r"^([A-Za-z0-9_.-]+)==(\S+)", line.strip())
        if m:
            pins[m.group(1).lower()] = m.group(2)
    pins = pins or _pins()
    body = {"rows": data} if isinstance(data, list) else data
    body.pop("run", None)
    recorded = body.get("threads") or (body.get("settings") or {}).get("threads")
    run = {
        "backfilled": True,
        "commit": commit,
        "date": date,
        "versions": {"python": None, **{name: pins.get(_PINNED[name]) for name in LIBRARIES}},
        "threads": recorded if recorded is not None else None,
        "note": "rebuilt from git log and requirements-ci.txt after the run; python version not recorded",
    }
    out = {"run": run, **portable(body)}
    path.write_text(json.dumps(out, indent=1) + "\n")
    return run


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="backfill the run record of committed result JSONs")
    parser.add_argument("--backfill", type=Path, nargs="+", required=True)
    args = parser.parse_args(argv)
    for path in args.backfill:
        print(path, backfill(path)["commit"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
