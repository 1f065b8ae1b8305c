"""The command line's one error line names its flags where the library names its arguments
(``nrdf_manifolds/cli/_errors.py``)."""

from __future__ import annotations

import pytest

from nrdf_manifolds.cli import build_parser, main
from nrdf_manifolds.cli._errors import cli_message, command_parser, flag_names
from nrdf_manifolds.errors import TrainingSetError
from nrdf_manifolds.labels.training_set import BuildSettings


def _error_line(capsys, command: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"nrdf {command}: error: "), err
    return err[0]


def test_a_library_message_naming_samples_is_printed_with_the_flag(tmp_path, capsys):
    # The library's own message names the Python arguments ...
    with pytest.raises(TrainingSetError) as info:
        BuildSettings(samples=10**8, chunk=1)
    assert "samples=100000000 in chunks of chunk=1" in str(info.value) and "--" not in str(info.value)
    # ... and the command prints them as the flags the user typed.
    code = main(["make-training-set", "body-train", "--samples", str(10**8), "--chunk", "1", "--out", str(tmp_path / "t.npz")])
    line = _error_line(capsys, "make-training-set")
    assert code == 2
    assert "--samples 100000000 in chunks of --chunk 1 are 100000000 chunks" in line and line.endswith("use a larger --chunk"), line
    assert "samples=" not in line and not (tmp_path / "t.npz").exists()


def test_a_check_finite_subject_becomes_the_flag(tmp_path, capsys):
    with pytest.raises(TrainingSetError, match=r"^samples must be an integer in \[1, 100000000\], got 0$"):
        BuildSettings(samples=0)
    assert main(["make-training-set", "body-train", "--samples", "0", "--out", str(tmp_path / "t.npz")]) == 2
    assert _error_line(capsys, "make-training-set").endswith("error: --samples must be an integer in [1, 100000000], got 0")


def test_a_library_name_differing_from_the_flag_maps_through_the_dest(tmp_path, capsys):
    # fit's temporal_weight= is --temporal on the command line (its dest is temporal_weight)
    fit = command_parser(build_parser(), "fit")
    assert flag_names(fit)["temporal_weight"] == "--temporal"
    assert cli_message(fit, "temporal_weight must be a finite number >= 0, got -1.0") == "--temporal must be a finite number >= 0, got -1.0"
    # and end to end: denoise's batch_size= is its --batch-size
    assert main(["denoise", "body-train", "--batch-size", "0", "--out", str(tmp_path / "d.npz")]) == 2
    assert _error_line(capsys, "denoise").endswith("error: --batch-size must be an integer in [1, 1000000], got 0")


def test_only_argument_names_are_rewritten():
    parser = command_parser(build_parser(), "make-training-set")
    assert cli_message(parser, "x.npz exists; pass overwrite=True to rebuild it") == "x.npz exists; pass --overwrite to rebuild it"
    assert cli_message(parser, "mirror=True: the pose set: no _L/_R joints") == "--mirror: the pose set: no _L/_R joints"
    assert cli_message(parser, "set.npz: seed must be >= 0, got -1") == "set.npz: --seed must be >= 0, got -1"
    assert cli_message(parser, "too large (sigma=, or chunk=)") == "too large (--sigma, or --chunk)"
    # words of the sentence, names inside other names and names that are no option stay
    for text in ("the samples must be unit quaternions", "max_samples=3 is too many", "poseset=x", "`samples` has NaN"):
        assert cli_message(parser, text) == text
    assert cli_message(None, "samples=3") == "samples=3"
