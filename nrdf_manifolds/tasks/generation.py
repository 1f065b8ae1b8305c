r"""Diverse pose generation: draw poses away from the manifold, project them onto the zero set.

Paper Sec. 4.2, "Sampling diverse poses": initial samples come from Alg. 1 and are then
projected onto the zero level set with RDFGrad. Alg. 1 perturbs a pose
:math:`\theta` by :math:`\hat\theta = \operatorname{Exp}_\theta(h v)`, :math:`h \sim \mathcal P`
(half-normal, :math:`\sigma = \pi/4`), ``v`` uniform on the unit sphere of the tangent space.
Which poses are perturbed the text does not say; the initial poses (``init=``):

``"data"`` (default)
    Alg. 1 around data poses drawn uniformly with replacement (``data=``, e.g. the training
    poses), :math:`\sigma = \pi/4`: the literal reading of the text, with the same noise the
    field was trained on, so the starts lie where the field is accurate.
``"reference"``
    Alg. 1 around the model's re-centring reference (the per-joint Karcher mean of its training
    poses), default :math:`\sigma = 2`: the analogue of the official code (docs/design.md, "The paper's official code")
    (``lib/exp/sample_poses.py`` perturbs the SMPL rest pose, with a total rotation of about
    2 rad L2 on average). Needs no data; measured on the body prior it stays near the mean pose
    (APD 10 cm at :math:`\sigma = 2` against 15 cm for the data itself; ``benchmarks/generate.py``).
``"uniform"``
    Every joint uniform (Haar) on :math:`S^3`: as far from the manifold as poses get; the field
    is least accurate there (the training noise rarely reaches it) and the results are the most
    diverse and the least realistic.

Projection: :func:`~nrdf_manifolds.optim.projection.project` with the library's default settings
(:func:`~nrdf_manifolds.optim.settings.default_settings`), or any of its methods and settings
(e.g. ``method="sgd-renorm"`` for Pose-NDF's projection, ``settings="paper-generation"`` for the
paper's Table 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional, Union, cast

import torch
from tqdm import tqdm

from ..checks import check_poses
from ..errors import InputError
from ..labels.sampling import sample
from ..math.quaternion import canonicalize, random_quaternion
from ..optim.projection import project, projection_settings
from ..optim.settings import ProjectionSettings
from .choices import INITS

__all__ = ["INITS", "Generated", "generate", "initial_poses"]

_DEFAULT_SIGMA = {"data": math.pi / 4, "reference": 2.0}


@dataclass(frozen=True, eq=False)
class Generated:
    """Result of :func:`generate` (frozen: built once).

    Attributes:
        poses: ``(n, K, 4)`` generated poses, unit quaternions ``(w, x, y, z)`` with ``w >= 0``,
            local rotations in the model's BVH rest-frame convention and joint order
            (``model.joint_names``), float32.
        distances: ``(n,)`` the field's value at ``poses`` (after the last step).
        steps: ``(n,)`` projection steps each pose took.
        initial: ``(n, K, 4)`` the poses before projection.
        settings: the projection settings used (defaults filled in).
    """

    poses: torch.Tensor
    distances: torch.Tensor
    steps: torch.Tensor
    initial: torch.Tensor
    settings: ProjectionSettings

    def __len__(self) -> int:
        return int(self.poses.shape[0])


def initial_poses(
    model: torch.nn.Module,
    n: int,
    *,
    init: str = "data",
    data: Optional[torch.Tensor] = None,
    sigma: Optional[float] = None,
    generator: Optional[torch.Generator] = None,
) -> torch.Tensor:
    """The ``(n, K, 4)`` starting poses of :func:`generate` (float32, BVH convention)."""
    if init not in INITS:
        raise InputError(f"unknown init {init!r}; expected one of {INITS}")
    # cast: the model is a prior-protocol module (NRDF, OfficialNRDF); nn.Module types its attributes Tensor | Module
    K = cast(int, model.num_joints)
    if sigma is not None and init == "uniform":
        raise InputError("init='uniform' takes no sigma")
    if data is not None and init != "data":
        raise InputError(f"init={init!r} takes no data (only init='data' perturbs data poses)")
    if init == "uniform":
        return random_quaternion(n, K, generator=generator)
    sigma = _DEFAULT_SIGMA[init] if sigma is None else sigma
    if init == "reference":
        around = cast(torch.Tensor, model.reference).detach().to(torch.float32)[None]  # cast: as for K
    else:
        if data is None:
            raise InputError(
                "init='data' perturbs data poses: pass data=(M, K, 4) local rotations, e.g. "
                "model.select(PoseSet.from_asset('body-train')), or use init='reference' or 'uniform'"
            )
        check_poses(data, K, name="data", ndim=3, min_count=1, atol=1e-3)
        around = data.detach().to(torch.float32)
    return sample(around, n, generator=generator, sigma=sigma).poses


def generate(
    model: torch.nn.Module,
    n: int,
    *,
    generator: Optional[torch.Generator] = None,
    init: str = "data",
    data: Optional[torch.Tensor] = None,
    sigma: Optional[float] = None,
    method: str = "rdfgrad",
    settings: Union[None, str, ProjectionSettings] = None,
    batch_size: int = 1024,
    progress: bool = False,
    **overrides: Any,
) -> Generated:
    r"""Generate ``n`` poses on the zero set of a distance field ``model`` (paper Sec. 4.2).

    Args:
        model: an NRDF (``forward (..., K, 4) -> (...)``, ``num_joints``, ``reference``).
        n: number of poses, ``>= 1``.
        generator: source of all randomness (initial poses); a seeded one makes the result
            reproducible.
        init: ``"data"`` (default: Alg. 1 around ``data``), ``"reference"`` or ``"uniform"``
            (module docstring).
        data: ``(M, K, 4)`` data poses in the model's convention and joint order, for
            ``init="data"``.
        sigma: scale of Alg. 1's half-normal distance (default :math:`\pi/4` for ``"data"``,
            2 for ``"reference"``).
        method, settings, **overrides: the projection, as for
            :func:`~nrdf_manifolds.optim.projection.project` (``settings``: a
            :class:`~nrdf_manifolds.optim.settings.ProjectionSettings` or a preset name, ``None``:
            the library's defaults; ``overrides``: single settings by name, ``lr``,
            ``step_rule``, ``max_steps``...), resolved once by
            :func:`~nrdf_manifolds.optim.projection.projection_settings`.
        batch_size: poses projected at a time (bounds memory).
        progress: show a tqdm bar over the poses.

    Returns:
        :class:`Generated` (poses canonical, ``w >= 0``).
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InputError(f"n should be a positive int, got {n!r}")
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise InputError(f"batch_size should be a positive int, got {batch_size!r}")
    # Checked before any work: a bad option must not surface after the initial poses are drawn.
    used = projection_settings(method, settings, **overrides)
    start = initial_poses(model, n, init=init, data=data, sigma=sigma, generator=generator)
    poses, dists, steps = [], [], []
    with tqdm(total=n, desc="generating", unit="pose", disable=not progress, leave=False) as bar:
        for s in range(0, n, batch_size):
            result = project(model, start[s : s + batch_size], method=method, settings=settings, **overrides)
            poses.append(canonicalize(result.poses.to(torch.float32)))
            dists.append(result.distances.to(torch.float32))
            steps.append(result.steps)
            bar.update(result.poses.shape[0])
    return Generated(torch.cat(poses), torch.cat(dists), torch.cat(steps), start, used)
