"""Motion-capture data: BVH and AMASS reading and writing, skeletons and forward kinematics.

``load_bvh`` turns a BVH file into a :class:`Motion` (local rotations as ``(w, x, y, z)``
quaternions, root translation, the raw channels); ``write_bvh`` puts modified rotations back into
a copy of a file; ``load_amass`` and ``write_amass`` do the same for AMASS ``.npz`` clips
(SMPL, SMPL-H, SMPL-X axis-angle poses; :class:`AmassMotion`, joint positions with a
``load_body_model`` body model); :class:`Skeleton` holds the kinematic tree and runs differentiable forward
kinematics in torch; :class:`PoseSet` stacks clips into the pose sets priors are trained on;
:func:`mirror_pose_set` gives a body's poses mirrored left to right.
"""

from typing import TYPE_CHECKING

from .._lazy import lazy

if TYPE_CHECKING:  # imported on first use (nrdf_manifolds/_lazy.py)
    from .amass import AmassMotion, BodyModel, load_amass, load_body_model, write_amass
    from .bvh import Motion, load_bvh, write_bvh
    from .mirror import Mirror, mirror_partner, mirror_pose_set, with_mirrored
    from .poseset import ASSETS, PoseSet, select_joints
    from .skeleton import BODY_GROUPS, HAND_FINGERS, SMPL_BODY_JOINTS, SMPL_GROUPS, JointRef, Skeleton


__all__ = [
    "ASSETS",
    "PoseSet",
    "select_joints",
    "Mirror",
    "mirror_partner",
    "mirror_pose_set",
    "with_mirrored",
    "BODY_GROUPS",
    "HAND_FINGERS",
    "SMPL_BODY_JOINTS",
    "SMPL_GROUPS",
    "AmassMotion",
    "BodyModel",
    "JointRef",
    "Motion",
    "Skeleton",
    "load_amass",
    "load_body_model",
    "load_bvh",
    "write_amass",
    "write_bvh",
]

__getattr__, __dir__ = lazy(__name__, __file__)
