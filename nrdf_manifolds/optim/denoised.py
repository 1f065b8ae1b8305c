"""What a denoising returns, whoever denoised: :class:`Denoised`.

One result type for :func:`~nrdf_manifolds.tasks.denoise` (a projection onto an NRDF's zero set,
or the temporal fit of a clip) and for a baseline prior's own
:meth:`~nrdf_manifolds.baselines.PosePrior.denoise` (a learned projection, a reverse diffusion).
It lives here, below both, so that each builds the same object; the fields a baseline has no
value for (the field's distances, the input it came from) stay ``None``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Tuple, Union

import torch

from ..data.amass import AmassMotion, write_amass
from ..data.bvh import Motion, write_bvh
from ..data.poseset import PoseSet
from ..errors import InputError
from ..math.distance import pose_distance
from .settings import ProjectionSettings

__all__ = ["Denoised", "check_output"]


@dataclass(frozen=True, eq=False)
class Denoised:
    """A denoising's result (frozen: built once).

    Attributes:
        poses: ``(N, K, 4)`` denoised poses ``(w, x, y, z)``, the prior's joints in its order, in
            the BVH rest-frame convention the prior takes.
        steps: ``(N,)`` int64 steps (network evaluations, iterations) each pose took.
        history: ``(T, N)`` the per-step scalar the method monitors (an NRDF's value before each
            step and after the last, row 0 the inputs; a baseline's own stopping quantity), NaN
            once a pose has stopped; ``None`` when the method has none.
        method: what ran (a projection method of :func:`~nrdf_manifolds.optim.project`,
            ``"probability-flow"``, a baseline's name).
        max_steps: the step cap it ran under (``steps == max_steps``: stopped by the cap).
        settings: the projection settings it ran with (``None`` for a baseline's own denoising).
        distances_before: ``(N,)`` the field's value at the input poses (``None``: no field).
        distances: ``(N,)`` its value at :attr:`poses` (``None``: no field).
        output: the input with its poses replaced, of the input's kind: a :class:`Motion` (write
            it with :meth:`save`), a :class:`PoseSet`, or, for a tensor input, the ``(N, K, 4)``
            denoised poses; ``None`` where only poses went in and out (a baseline's).
        joint_names: the prior's ``K`` joints, the order of :attr:`poses` (empty: not recorded).
        inputs: ``(N, K, 4)`` the poses that were denoised (with the noise of ``add_noise`` when
            it was given), in :attr:`poses`' convention.
        clean: ``(N, K, 4)`` the input's poses before that noise (``None`` without ``add_noise``).
        temporal: the temporal term's weight (0: every pose projected on its own; a clip denoised
            with the temporal term: :func:`~nrdf_manifolds.tasks.fit.denoise_motion`, ``steps`` its
            iterations, ``history`` the prior's value before and after).
    """

    poses: torch.Tensor
    steps: torch.Tensor
    history: Optional[torch.Tensor]
    method: str
    max_steps: int
    settings: Optional[ProjectionSettings] = None
    distances_before: Optional[torch.Tensor] = None
    distances: Optional[torch.Tensor] = None
    output: Union[Motion, PoseSet, torch.Tensor, None] = None
    joint_names: Tuple[str, ...] = ()
    inputs: Optional[torch.Tensor] = None
    clean: Optional[torch.Tensor] = None
    temporal: float = 0.0

    def moved(self) -> torch.Tensor:
        """``(N,)`` how far each pose moved: the L2 pose distance (rad, over the prior's joints)
        from :attr:`inputs` to :attr:`poses`."""
        if self.inputs is None:
            raise InputError("this result does not record its inputs; compare the poses you passed in with `poses` yourself")
        return pose_distance(self.inputs.to(self.poses.dtype), self.poses, "l2")

    def save(self, path: Union[str, os.PathLike]) -> Path:
        """Write :attr:`output` atomically: a clip as ``.bvh`` (a copy of the input file with the
        prior's joints replaced), an AMASS clip as ``.npz`` (:func:`~nrdf_manifolds.data.write_amass`:
        a copy with those joints' axis-angle rewritten), a pose set as ``.npz``. Returns the path."""
        path = Path(path)
        output = self.output
        check_output(output, path)  # refuses a tensor or no output: they have no file format
        if isinstance(output, AmassMotion):
            return write_amass(output, path)
        if isinstance(output, Motion):
            return write_bvh(output, path)
        assert isinstance(output, PoseSet)
        return output.save(path)


def check_output(source: Union[Motion, PoseSet, torch.Tensor, str, os.PathLike, None], path: Union[str, os.PathLike]) -> None:
    """Raise :class:`~nrdf_manifolds.errors.InputError` unless :meth:`Denoised.save` can write the
    denoised ``source`` (a clip, a pose set, or a ``.bvh`` / ``.npz`` path) to ``path``: the format
    follows the input, ``.bvh`` for a BVH clip, ``.npz`` for an AMASS clip or a pose set. Cheap: a
    caller checks its output path before denoising. A path of another kind passes (:func:`denoise`
    refuses it); a tensor (or ``None``, a result without an output) has no file format."""
    path = Path(path)
    if source is None or isinstance(source, torch.Tensor):
        raise InputError("denoised poses of a tensor input (or a baseline's result) have no file format; save `poses` yourself")
    if isinstance(source, (str, os.PathLike)):
        suffix = Path(source).suffix.lower()
        if suffix not in (".bvh", ".npz"):
            return
        kind = "a BVH clip" if suffix == ".bvh" else "a pose set"
    else:
        kind = "an AMASS clip" if isinstance(source, AmassMotion) else "a BVH clip" if isinstance(source, Motion) else "a pose set"
    suffix = ".bvh" if kind == "a BVH clip" else ".npz"
    if path.suffix.lower() != suffix:
        raise InputError(f"{path}: {kind} is written, use a {suffix} name")
