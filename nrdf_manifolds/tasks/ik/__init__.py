r"""Inverse kinematics from partial joint observations with a pose prior (paper Sec. 5.3,
supplementary C, Tables 3 and 5).

Given observed 3-D positions ``o_j`` of a subset ``V`` of a skeleton's ``J`` joints, find
``H`` hypotheses of a full pose :math:`\theta = (q_1..q_K)` (the prior's joints, local BVH
rest-frame rotations ``(w, x, y, z)``), a root rotation ``R`` (unit quaternion) and a root
position ``t`` such that forward kinematics meets the visible joints, while the prior keeps the
pose plausible. The objective is the paper's Eq. 16 with the data term of Eq. 17:

.. math::
    \mathcal L = \mathcal L_\mathrm{data} + \lambda\,\mathcal L_\theta, \qquad
    \mathcal L_\mathrm{data} = \frac{1}{|V|\,s} \sum_{j \in V}
    \sqrt{\lVert x_j(\theta, R, t) - o_j\rVert^2 + \epsilon^2},

``x_j`` by :meth:`~nrdf_manifolds.data.Skeleton.forward_kinematics`. Eq. 17 sums the
(unsquared) Euclidean norms; here they are averaged over the visible joints and divided by the
skeleton's size ``s`` (mean rest distance of the joints from the root), so that one prior weight
serves the body (cm) and the hand (about 10 cm per unit) and any number of visible joints;
``epsilon = 1e-3 s`` keeps the norm differentiable at zero.

Two stages, as in the supplementary (C, "IK solver"):

1. **Prior only.** ``H`` varied starting poses (``init``, by
   :func:`~nrdf_manifolds.tasks.generation.initial_poses`: by default Alg. 1 noise of scale
   ``init_sigma = 1`` around the prior's per-joint reference rotations, i.e. the Karcher mean
   of its training data; or around data poses; or uniform joints) are moved by the prior alone:
   an NRDF is projected onto its zero set by :class:`~nrdf_manifolds.optim.RDFGrad` (Eq. 8)
   through :func:`~nrdf_manifolds.project`, giving diverse plausible starts; a cost prior takes
   ``stage1_steps`` optimiser steps on its cost (or a projection, ``CostPrior.stage1_method``);
   a VAE starts from decoded ``z ~ N(0, I)``. The root of each start is then aligned rigidly to
   the visible joints (:func:`~nrdf_manifolds.tasks.ik.alignment.align_root`): Kabsch on the
   visible joints that move rigidly with the root (the root and its children) when at least 3
   of them are visible, else Kabsch on all visible joints when there are at least 3, else
   ``root_rotation`` (default identity) and matched centroids.
2. **Joint optimisation** of data term and prior. The pose lives on
   :class:`~nrdf_manifolds.ProductQuaternionExact` and the root rotation on the unit sphere
   (a one-joint ProductQuaternionExact), both stepped along geodesics with the exact Riemannian
   gradient by :class:`geoopt.optim.RiemannianAdam`; the root position is Euclidean (Adam, its
   learning rate scaled by ``s``). Each hypothesis stops once its visible-joint MPJPE is below
   ``stop_mpjpe_cm`` (the paper: 3 cm); its state at that iteration is the result.

How the prior enters stage 2 depends on its kind (:class:`RDFGradPrior`, :class:`CostPrior`,
:class:`LatentPrior`, :class:`NoPrior`):

* NRDF with RDFGrad (default): RDFGrad's step length is tied to the field value,
  :math:`\alpha f g / \lVert g \rVert`, so it cannot step ``L_data + lambda f`` as one objective:
  on the zero set (``f = 0``) it would not move at all, however far the data term is from zero.
  Each iteration is therefore split (forward-backward splitting): one RiemannianAdam step on
  ``L_data`` for pose and root, then one RDFGrad step of the pose on the prior alone with
  ``alpha = lambda``, which removes the fraction ``lambda`` of the predicted distance to the
  plausible set (exactly so for a unit-gradient, L2-labelled field such as the shipped priors).
* A cost ``c(theta)`` (a GMM's negative log-likelihood, or a distance field used as Pose-NDF
  does): one RiemannianAdam step on ``L_data + lambda c`` per iteration; with
  ``euclidean=True`` the quaternions are plain tensors stepped by Euclidean Adam and
  renormalised after every step (Pose-NDF's optimisation).
* A VAE (VPoser-style): the pose is ``decode(z)`` and the prior term is
  :math:`\lambda \lVert z\rVert^2`; ``z`` starts from :math:`\mathcal N(0, I)` (the paper's
  VPoser-Random) and is stepped by Adam.

Positions are in the skeleton's units; MPJPE values and the stop threshold are in cm, converted
with ``unit_cm`` (default :func:`nrdf_manifolds.tasks.metrics.unit_cm`: 1 for the body, 10 for the
hand).

API: :func:`solve_ik` (one observation), :func:`solve_ik_batch` (several observations with one
visibility mask, solved as one batch), :func:`visibility_mask` (the named settings of
:data:`SETTINGS`), :class:`IKResult`; measured against the baselines in ``benchmarks/ik.py``.

Layout (each module's docstring says more):

* :mod:`.visibility`: the named settings and :func:`visibility_mask`;
* :mod:`.problem`: :class:`~.problem.IKProblem`, the fixed inputs of a solve (validated
  observation, skeleton, options) and the data term;
* :mod:`.strategies`: one class per kind of prior (:class:`NoPrior`, :class:`RDFGradPrior`,
  :class:`CostPrior`, :class:`LatentPrior`, all :class:`~.strategies.PriorStrategy`), the
  hooks by which it enters stage 1 and stage 2, and the duck typing of ``strategy=``;
* :mod:`.state`: :class:`~.state.IKState`, the hypotheses' variables, optimisers and
  per-hypothesis records (stop reached, steps, errors);
* :mod:`.alignment`: :func:`kabsch` and the root alignment between the stages;
* :mod:`.solve`: :func:`solve_ik`, :func:`solve_ik_batch`, the stage-2 loop;
  :mod:`.result`: :class:`IKResult`.
"""

from typing import TYPE_CHECKING

from ..._lazy import lazy

if TYPE_CHECKING:  # imported on first use (nrdf_manifolds/_lazy.py)
    from .alignment import kabsch
    from .result import IKResult
    from .solve import solve_ik, solve_ik_batch
    from .strategies import CostPrior, LatentPrior, NoPrior, PriorStrategy, RDFGradPrior
    from .visibility import SETTING_DESCRIPTIONS, SETTINGS, visibility_mask


__all__ = [
    "SETTINGS",
    "SETTING_DESCRIPTIONS",
    "CostPrior",
    "IKResult",
    "LatentPrior",
    "NoPrior",
    "PriorStrategy",
    "RDFGradPrior",
    "kabsch",
    "solve_ik",
    "solve_ik_batch",
    "visibility_mask",
]

__getattr__, __dir__ = lazy(__name__, __file__)
