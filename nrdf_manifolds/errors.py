"""Exceptions raised by nrdf-manifolds.

Every error the library raises for bad input derives from :class:`NRDFError` and from the
built-in exception a Python user would expect (``ValueError`` for bad values and shapes), so
``except ValueError`` keeps working in user code.
"""

from __future__ import annotations

__all__ = ["NRDFError", "PoseError", "PoseSetError", "HessianUnavailableError", "BvhError", "AmassError", "SettingError"]


class NRDFError(Exception):
    """Base class of every exception raised on purpose by nrdf-manifolds."""


class PoseError(NRDFError, ValueError):
    """A pose tensor has the wrong shape, the wrong number of joints, NaN/inf or non-unit joints."""


class HessianUnavailableError(NRDFError, TypeError):
    """The Riemannian Hessian is requested from a gradient variant that does not define one.

    The paper's Prop. 2 direction is not the Riemannian gradient of any metric we expose, so no
    Hessian is consistent with it; second-order solvers (pymanopt ``TrustRegions``) need
    ``rgrad="exact"``.
    """


class BvhError(NRDFError, ValueError):
    """A BVH file is malformed: bad hierarchy, unknown channel, wrong value count, missing frames.

    The message names the file and the 1-based line number where the problem was found.
    """


class AmassError(NRDFError, ValueError):
    """An AMASS clip or an SMPL-family body model file is malformed (not an ``.npz``, a missing
    array, a wrong width, NaN), or a body model is needed and none was given. The message names
    the file and the array."""


class PoseSetError(NRDFError, ValueError):
    """A pose set file or its contents are invalid: missing, truncated, edited, or inconsistent
    (shapes, non-unit quaternions, unknown joints). The message names the file when there is one."""


class SettingError(NRDFError, ValueError):
    """A numeric setting (an option of the API or of the command line) is NaN, infinite, of the
    wrong type or out of its range; the message names the setting (see
    :func:`nrdf_manifolds.checks.check_finite`)."""


#: What a missing-joints message advises: a prior models one skeleton, so another needs its own.
TRAIN_YOUR_OWN = ("a prior models one skeleton; for this one train your own: nrdf prepare CLIPS --recenter --out set.npz, "
                  "nrdf make-training-set set.npz --samples 100000 --out train.npz, nrdf train train.npz --out prior "
                  "(docs/training.md)")


def missing_joints(missing, of: int, whose: str = "the prior's") -> str:
    """``"lacks N of <whose> M joints: a, b, c; <advice>"``: every missing joint, their count and
    :data:`TRAIN_YOUR_OWN` (the one wording of the missing-joints errors)."""
    return f"lacks {len(missing)} of {whose} {of} joints: {', '.join(missing)}; {TRAIN_YOUR_OWN}"
