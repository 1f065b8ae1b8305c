"""One error policy (``nrdf_manifolds/errors.py``): one hierarchy under ``NRDFError``, defined in
one module, raised by the library instead of bare built-in exceptions."""

from __future__ import annotations

import ast
import builtins
import inspect
import re
from pathlib import Path

import pytest
import torch

import nrdf_manifolds
from nrdf_manifolds import errors
from nrdf_manifolds.checks import check_finite, check_poses
from nrdf_manifolds.errors import InputError, InputTypeError, NRDFError, PoseError, SettingError

PACKAGE = Path(nrdf_manifolds.__file__).parent

#: Built-in exceptions the library may raise, where and why (module path, name): the rest of the
#: built-ins are refused.
ALLOWED_BUILTIN_RAISES = {
    # PEP 562: a module's __getattr__ must raise AttributeError for hasattr() and getattr(..., default).
    ("_lazy.py", "AttributeError"),
    # An OS failure re-raised with its errno and the user's path instead of a hidden temporary
    # one: it stays an OSError (the command line prints "path: strerror").
    ("files.py", "OSError"),
    ("labels/shards.py", "OSError"),
    # A missing index file is an OSError like any other missing file, which callers catch as one.
    ("labels/knn/index_file.py", "FileNotFoundError"),
    # ShardedArrays.gather: out-of-range rows, the sequence protocol's error for an internal accessor.
    ("labels/shards.py", "IndexError"),
}


def _classes():
    return [c for _, c in inspect.getmembers(errors, inspect.isclass) if c.__module__ == errors.__name__]


def test_every_class_in_errors_derives_from_nrdf_error_and_is_exported():
    classes = _classes()
    assert len(classes) >= 18
    for cls in classes:
        assert issubclass(cls, NRDFError), cls
        assert cls.__name__ in errors.__all__
        assert getattr(nrdf_manifolds, cls.__name__) is cls, f"nrdf_manifolds.{cls.__name__}"
        assert cls.__doc__, cls


def test_bad_input_raises_an_input_error_which_is_a_value_error():
    for call in (
        lambda: check_poses(torch.zeros(2, 3, 4), 3),  # not unit quaternions
        lambda: check_poses(torch.zeros(2, 3), 3),
        lambda: nrdf_manifolds.project(None, torch.zeros(2, 3, 4), method="no-such-method"),
    ):
        with pytest.raises(InputError) as info:
            call()
        assert isinstance(info.value, ValueError) and isinstance(info.value, NRDFError)
    with pytest.raises(SettingError, match="tol must be a finite number >= 0, got nan") as info:
        check_finite("tol", float("nan"), 0)
    assert isinstance(info.value, InputError) and isinstance(info.value, ValueError)
    with pytest.raises(PoseError, match="should be a torch.Tensor"):
        check_poses([[1.0, 0.0, 0.0, 0.0]])
    assert issubclass(InputTypeError, TypeError) and issubclass(InputTypeError, InputError)


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        yield path.relative_to(PACKAGE).as_posix(), ast.parse(path.read_text(encoding="utf-8"), str(path))


def _raised_name(node: ast.Raise):
    exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
    return exc.id if isinstance(exc, ast.Name) else None


def test_no_module_defines_an_exception_class_outside_errors():
    builtin_exceptions = {n for n, v in vars(builtins).items() if isinstance(v, type) and issubclass(v, BaseException)}
    defined = {c.__name__ for c in _classes()}
    found = []
    for name, tree in _modules():
        if name == "errors.py":
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                bases = {b.id if isinstance(b, ast.Name) else getattr(b, "attr", None) for b in node.bases}
                if bases & (builtin_exceptions | defined):
                    found.append(f"{name}:{node.lineno} class {node.name}")
    assert found == [], "exception classes belong in nrdf_manifolds/errors.py"


def test_no_module_raises_a_bare_builtin_exception():
    builtin_exceptions = {n for n, v in vars(builtins).items() if isinstance(v, type) and issubclass(v, BaseException)}
    found, used = [], set()
    for name, tree in _modules():
        for node in ast.walk(tree):
            if isinstance(node, ast.Raise) and node.exc is not None:
                raised = _raised_name(node)
                if raised in builtin_exceptions:
                    if (name, raised) in ALLOWED_BUILTIN_RAISES:
                        used.add((name, raised))
                    else:
                        found.append(f"{name}:{node.lineno} raise {raised}")
    assert found == [], "raise an exception of nrdf_manifolds/errors.py (InputError for bad input)"
    assert used == ALLOWED_BUILTIN_RAISES, f"allowed but no longer raised (drop them): {ALLOWED_BUILTIN_RAISES - used}"


#: Modules whose error messages still name command-line flags (to be rewritten as ``name=``;
#: remove an entry once its messages name Python arguments).
FLAG_MESSAGES_LEFT: set = set()


def test_library_messages_name_arguments_not_flags():
    """A message raised outside ``cli/`` names ``samples=`` or ``samples``, never ``--samples``
    (the command line maps names to its flags: ``nrdf_manifolds/cli/_errors.py``)."""
    flag = re.compile(r"(?<![\w-])--[a-z][a-z-]*")
    found = []
    for name, tree in _modules():
        if name.startswith("cli/") or name in FLAG_MESSAGES_LEFT:
            continue
        for node in ast.walk(tree):
            message = None
            if isinstance(node, ast.Raise) and node.exc is not None:
                message = node.exc
            elif isinstance(node, ast.Call) and getattr(node.func, "id", None) == "check_finite" and node.args:
                message = node.args[0]  # the setting's name, put in the message
            elif isinstance(node, ast.Return) and isinstance(node.value, ast.Call) and getattr(node.value.func, "id", "").endswith("Error"):
                message = node.value
            for part in ast.walk(message) if message is not None else ():
                if isinstance(part, ast.Constant) and isinstance(part.value, str) and flag.search(part.value):
                    found.append(f"{name}:{node.lineno} {part.value!r}")
    assert found == []


def test_the_scan_sees_a_bare_raise():
    tree = ast.parse("def f(x):\n    if x:\n        raise ValueError('bad x')\n    raise TypeError\n")
    assert sorted(_raised_name(n) for n in ast.walk(tree) if isinstance(n, ast.Raise)) == ["TypeError", "ValueError"]
