"""Named observation settings of the IK benchmark: which joints are seen (paper Tables 3 and 5)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Dict, Tuple

if TYPE_CHECKING:  # imported by visibility_mask, not here: ``nrdf ik --help`` reads the names alone
    import numpy as np

    from ...data.skeleton import Skeleton

__all__ = ["SETTINGS", "SETTING_DESCRIPTIONS", "visibility_mask"]

#: Named observation settings per skeleton kind (paper Tables 3 and 5; the hand's is ours).
SETTINGS: Dict[str, Tuple[str, ...]] = {
    "body": ("all", "occluded-arm", "end-effectors", "occluded-legs"),
    "hand": ("all", "fingertips"),
    # SMPL-family skeletons (AMASS clips; the paper's released prior): the body's settings, by
    # SMPL names (:data:`~nrdf_manifolds.data.skeleton.SMPL_GROUPS`)
    "smpl": ("all", "occluded-arm", "end-effectors", "occluded-legs"),
}
#: One line per setting, for help texts.
SETTING_DESCRIPTIONS: Dict[str, str] = {
    "all": "every joint visible",
    "occluded-arm": "the left arm (Shoulder_L to Hand_L) hidden",
    "end-effectors": "only the wrists and ankles (Hand_L, Hand_R, Foot_L, Foot_R) visible",
    "occluded-legs": "both legs (UpperLeg to Toes) hidden",
    "fingertips": "only the five fingertips visible",
}

#: The :attr:`Skeleton.groups` each setting hides (``occluded-*``) or shows (the others).
_GROUPS: Dict[str, Tuple[str, ...]] = {
    "occluded-arm": ("left_arm",),
    "end-effectors": ("end_effectors",),
    "occluded-legs": ("left_leg", "right_leg"),
    "fingertips": ("fingertips",),
}


def visibility_mask(skeleton: Skeleton, setting: str) -> np.ndarray:
    """``(J,)`` bool mask of the joints visible in a named setting of :data:`SETTINGS`.

    Body (Bandai names, :attr:`Skeleton.groups`): ``"occluded-arm"`` hides the ``left_arm`` group,
    ``"end-effectors"`` shows only ``end_effectors`` (wrists and ankles, as in the paper),
    ``"occluded-legs"`` hides ``left_leg`` and ``right_leg``. Hand: ``"fingertips"`` shows only
    the ``fingertips`` group. ``"all"``: every joint.

    Raises:
        ValueError: unknown setting for this skeleton's kind, or its joints are missing.
    """
    import numpy as np

    kind = skeleton.kind
    known = SETTINGS.get(kind, ("all",))
    if setting not in known:
        raise ValueError(f"unknown IK setting {setting!r} for a {kind} skeleton; expected one of {known}")
    J = len(skeleton)
    if setting == "all":
        return np.ones(J, dtype=bool)
    groups = skeleton.groups
    needed = _GROUPS[setting]
    names = [n for g in needed for n in groups.get(g, ())]
    if not names:
        raise ValueError(f"setting {setting!r} needs the joint groups {needed}, which this skeleton lacks")
    idx = skeleton.indices(names)
    if setting in ("occluded-arm", "occluded-legs"):
        mask = np.ones(J, dtype=bool)
        mask[idx] = False
    else:
        mask = np.zeros(J, dtype=bool)
        mask[idx] = True
    return mask
