"""Start-up: the commands parse their arguments before importing the numerical stack, and
``import nrdf_manifolds`` imports only what the names used need (each check in a fresh interpreter).

How long start-up takes, against ``import torch``, is measured by ``benchmarks/throughput.py``.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from nrdf_manifolds.cli import COMMANDS

HEAVY = ("torch", "geoopt", "faiss", "scipy", "matplotlib", "sklearn", "pymanopt")


def _loaded_after(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; ``{"heavy": [HEAVY modules it imported], **whatever code put in out}``."""
    script = (
        "import io, json, sys, contextlib\nout = {}\n"
        + code
        + f"\nout['heavy'] = sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))\nprint(json.dumps(out))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_help_of_every_command_imports_no_torch():
    helps = ", ".join(repr(a) for a in [["--help"]] + [[name, "--help"] for name in COMMANDS])
    out = _loaded_after(
        "from nrdf_manifolds.cli import main\nout['codes'] = []; out['lengths'] = []\n"
        f"for argv in [{helps}]:\n"
        "    buf = io.StringIO()\n"
        "    with contextlib.redirect_stdout(buf):\n"
        "        try:\n"
        "            main(argv)\n"
        "        except SystemExit as exc:\n"
        "            out['codes'].append(exc.code)\n"
        "    out['lengths'].append(len(buf.getvalue()))\n"
    )
    assert out["codes"] == [0] * (len(COMMANDS) + 1)
    assert min(out["lengths"]) > 200  # each printed its help
    assert out["heavy"] == []


@pytest.mark.slow  # a fresh interpreter importing the stack (seconds)
def test_a_command_imports_the_numerical_stack_once_it_runs():
    # the check above could pass by never importing anything: a real command does import torch
    out = _loaded_after(
        "from nrdf_manifolds.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    out['code'] = main(['ik', '--list-joints', '--model', 'hand'])\n"
    )
    assert out["code"] == 0 and "torch" in out["heavy"]


@pytest.mark.slow  # a fresh interpreter importing the stack (seconds)
def test_import_nrdf_manifolds_loads_nothing_heavy_until_a_name_is_used():
    out = _loaded_after("import nrdf_manifolds\nout['version'] = nrdf_manifolds.__version__\n")
    assert out["heavy"] == [] and out["version"]
    # the public names the projection needs load torch and geoopt, and not FAISS, matplotlib, scikit-learn or pymanopt
    out = _loaded_after(
        "import nrdf_manifolds as n\n"
        "prior = n.load_prior('hand')\n"
        "x = prior.uncenter(prior.reference.expand(2, -1, -1).clone())\n"
        "out['steps'] = n.project(prior, x).steps.tolist()\n"
        "out['names'] = [name for name in n.__all__ if getattr(n, name) is None]\n"
    )
    assert out["names"] == [] and len(out["steps"]) == 2
    assert {"torch", "geoopt"} <= set(out["heavy"]) and not {"faiss", "matplotlib", "sklearn", "pymanopt"} & set(out["heavy"])


def test_the_lazy_names_are_the_modules_objects():
    import nrdf_manifolds
    from nrdf_manifolds.model.nrdf import NRDF
    from nrdf_manifolds.optim.projection import project

    assert nrdf_manifolds.NRDF is NRDF and nrdf_manifolds.project is project
    assert {"NRDF", "project", "data", "math"} <= set(dir(nrdf_manifolds))
    with pytest.raises(AttributeError, match="no_such_name"):
        nrdf_manifolds.no_such_name
