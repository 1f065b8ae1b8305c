"""Exceptions raised by nrdf-manifolds: one hierarchy, one policy.

Every exception the library raises on purpose derives from :class:`NRDFError`::

    NRDFError
    ├── InputError (ValueError)          bad input: a value, a shape, an option, a path
    │   ├── InputTypeError (TypeError)   an argument of the wrong kind
    │   ├── PoseError                    a pose tensor (shape, joints, NaN, not unit)
    │   ├── SettingError                 a numeric setting out of range
    │   ├── TrainingError                training cannot start or resume with these settings/files
    │   ├── OutputPathError              an output path cannot be written
    │   └── FileFormatError              a file's contents are malformed; the message names the file
    │       ├── BvhError, AmassError, PoseSetError, KeypointsError
    │       ├── TrainingSetError, IndexFileError
    │       └── CheckpointError, BaselineFileError
    ├── RunError (RuntimeError)          the environment cannot do what was asked
    │   └── FaissGpuError
    └── HessianUnavailableError (TypeError)

Bad input always raises an :class:`InputError`, which is a ``ValueError``, so ``except
ValueError`` keeps working in user code. Library messages name Python arguments
(``samples=``); the command line catches :class:`NRDFError` once and maps argument names to its
flags (:func:`nrdf_manifolds.cli._errors.cli_message`).
"""

from __future__ import annotations

__all__ = [
    "NRDFError",
    "InputError",
    "InputTypeError",
    "PoseError",
    "SettingError",
    "TrainingError",
    "OutputPathError",
    "FileFormatError",
    "BvhError",
    "AmassError",
    "PoseSetError",
    "KeypointsError",
    "TrainingSetError",
    "IndexFileError",
    "CheckpointError",
    "BaselineFileError",
    "RunError",
    "FaissGpuError",
    "HessianUnavailableError",
    "missing_joints",
]


class NRDFError(Exception):
    """Base class of every exception raised on purpose by nrdf-manifolds."""


class InputError(NRDFError, ValueError):
    """Bad input: a value, shape, option or path the called function cannot accept. The message
    names the argument (or file) and what was expected."""


class InputTypeError(InputError, TypeError):
    """An argument of the wrong kind (a preset name where a settings object or name is expected,
    a prior without a cost where a cost is needed); also a ``TypeError``."""


class PoseError(InputError):
    """A pose tensor has the wrong shape, the wrong number of joints, NaN/inf or non-unit joints."""


class SettingError(InputError):
    """A numeric setting (an option of the API or of the command line) is NaN, infinite, of the
    wrong type or out of its range; the message names the setting (see
    :func:`nrdf_manifolds.checks.check_finite`)."""


class TrainingError(InputError):
    """Training cannot start or resume: bad settings, mismatched files or checkpoint."""


class OutputPathError(InputError):
    """An output path cannot be written: its folder is missing, not a folder, or read-only."""


class FileFormatError(InputError):
    """A file's contents are malformed, truncated, edited or inconsistent; the message names the
    file (and the array or line)."""


class BvhError(FileFormatError):
    """A BVH file is malformed: bad hierarchy, unknown channel, wrong value count, missing frames.

    The message names the file and the 1-based line number where the problem was found.
    """


class AmassError(FileFormatError):
    """An AMASS clip or an SMPL-family body model file is malformed (not an ``.npz``, a missing
    array, a wrong width, NaN), or a body model is needed and none was given. The message names
    the file and the array."""


class PoseSetError(FileFormatError):
    """A pose set file or its contents are invalid: missing, truncated, edited, or inconsistent
    (shapes, non-unit quaternions, unknown joints). The message names the file when there is one."""


class KeypointsError(FileFormatError):
    """A keypoints file is missing, unreadable or inconsistent; the message names the file and
    the array."""


class TrainingSetError(FileFormatError):
    """A training set, its parts folder or its settings are invalid or inconsistent."""


class IndexFileError(FileFormatError):
    """A saved :class:`~nrdf_manifolds.labels.PoseIndex` file is missing pieces, corrupted, or
    inconsistent."""


class CheckpointError(FileFormatError):
    """A checkpoint is missing, truncated, edited, or for another skeleton or K."""


class BaselineFileError(FileFormatError):
    """A saved baseline prior is missing, truncated, edited, or of another kind or shape."""


class RunError(NRDFError, RuntimeError):
    """The environment cannot do what was asked (a device, a library feature); the input is fine."""


class FaissGpuError(RunError):
    """A CUDA device was requested for the FAISS search, but the installed FAISS has no GPU
    support (the ``faiss-cpu`` wheel) or sees no GPU."""


class HessianUnavailableError(NRDFError, TypeError):
    """The Riemannian Hessian is requested from a gradient variant that does not define one.

    The paper's Prop. 2 direction is not the Riemannian gradient of any metric we expose, so no
    Hessian is consistent with it; second-order solvers (pymanopt ``TrustRegions``) need
    ``rgrad="exact"``.
    """


#: What a missing-joints message advises: a prior models one skeleton, so another needs its own.
TRAIN_YOUR_OWN = (
    "a prior models one skeleton; for this one train your own: nrdf prepare CLIPS --recenter --out set.npz, "
    "nrdf make-training-set set.npz --samples 100000 --out train.npz, nrdf train train.npz --out prior "
    "(docs/training.md)"
)


def missing_joints(missing, of: int, whose: str = "the prior's") -> str:
    """``"lacks N of <whose> M joints: a, b, c; <advice>"``: every missing joint, their count and
    :data:`TRAIN_YOUR_OWN` (the one wording of the missing-joints errors)."""
    return f"lacks {len(missing)} of {whose} {of} joints: {', '.join(missing)}; {TRAIN_YOUR_OWN}"
