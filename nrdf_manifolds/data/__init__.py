"""Motion-capture data: BVH reading and writing, skeletons and forward kinematics.

``load_bvh`` turns a BVH file into a :class:`Motion` (local rotations as ``(w, x, y, z)``
quaternions, root translation, the raw channels); ``write_bvh`` puts modified rotations back into
a copy of a file; :class:`Skeleton` holds the kinematic tree and runs differentiable forward
kinematics in torch; :class:`PoseSet` stacks clips into the pose sets priors are trained on.
"""

from ..errors import BvhError
from .bvh import Motion, load_bvh, write_bvh
from .poseset import ASSETS, PoseSet, select_joints
from .skeleton import BODY_GROUPS, HAND_FINGERS, JointRef, Skeleton

__all__ = [
    "ASSETS",
    "PoseSet",
    "select_joints",
    "BODY_GROUPS",
    "HAND_FINGERS",
    "BvhError",
    "JointRef",
    "Motion",
    "Skeleton",
    "load_bvh",
    "write_bvh",
]
