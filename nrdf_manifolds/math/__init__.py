"""The math layer: quaternion algebra, per-joint sphere geometry, distances and input checks.

Nothing here knows about geoopt or pymanopt; both manifold adapters are thin wrappers over it.
"""

from typing import TYPE_CHECKING

from .._lazy import lazy

if TYPE_CHECKING:  # imported on first use (nrdf_manifolds/_lazy.py)
    from .distance import (
        POSE_NORMS,
        PoseNorm,
        joint_distance,
        joint_distance_squared,
        pose_distance,
        pose_distance_gradient,
        pose_distance_squared,
        reduce_joint_distances,
    )
    from .mean import chordal_mean, karcher_mean
    from .quaternion import (
        canonicalize,
        from_axis_angle,
        from_matrix,
        hemisphere_sign,
        identity,
        outer_features,
        qconj,
        qexp,
        qlog,
        qmul,
        qnormalize,
        qrotate,
        random_quaternion,
        recenter,
        to_axis_angle,
        to_matrix,
        uncenter,
    )
    from .sphere import (
        align,
        geodesic,
        midpoint,
        project_tangent,
        prop2_direction,
        riemannian_hessian,
        sphere_exp,
        sphere_log,
        sphere_retr,
        transport_to_identity,
    )


__all__ = [
    "POSE_NORMS",
    "PoseNorm",
    "align",
    "canonicalize",
    "chordal_mean",
    "from_axis_angle",
    "from_matrix",
    "geodesic",
    "hemisphere_sign",
    "identity",
    "joint_distance",
    "joint_distance_squared",
    "karcher_mean",
    "midpoint",
    "outer_features",
    "pose_distance",
    "pose_distance_gradient",
    "pose_distance_squared",
    "project_tangent",
    "prop2_direction",
    "qconj",
    "qexp",
    "qlog",
    "qmul",
    "qnormalize",
    "qrotate",
    "random_quaternion",
    "recenter",
    "reduce_joint_distances",
    "riemannian_hessian",
    "sphere_exp",
    "sphere_log",
    "uncenter",
    "sphere_retr",
    "to_axis_angle",
    "to_matrix",
    "transport_to_identity",
]

__getattr__, __dir__ = lazy(__name__, __file__)
