"""Named observation settings of the IK benchmark: which joints are seen (paper Tables 3 and 5)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Dict, Mapping, Optional, Sequence, Tuple, Union

from ...errors import InputError

if TYPE_CHECKING:  # imported by visibility_mask, not here: ``nrdf ik --help`` reads the names alone
    import numpy as np

    from ...data.skeleton import Skeleton

__all__ = ["SETTINGS", "SETTING_DESCRIPTIONS", "JointMap", "mapped_groups", "visibility_mask"]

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


#: A user's joint map: a reference joint name (the Bandai body's, as in the settings' descriptions)
#: mapped to one of the skeleton's joints, or a group name mapped to a list of its joints.
JointMap = Mapping[str, Union[str, Sequence[str]]]


def mapped_groups(skeleton: Skeleton, joint_map: JointMap) -> Dict[str, Tuple[str, ...]]:
    """:attr:`Skeleton.groups` completed by ``joint_map``: each body group's reference joints
    renamed through it, and groups it lists outright. ``ValueError`` names mapped joints the
    skeleton lacks."""
    wrong = sorted({n for v in joint_map.values() for n in ([v] if isinstance(v, str) else v) if n not in skeleton.names})
    if wrong:
        raise InputError(f"the joint map names {len(wrong)} joints this skeleton lacks: {', '.join(wrong)}")
    from ...data.skeleton import BODY_GROUPS

    groups = dict(skeleton.groups)
    for group, names in BODY_GROUPS.items():
        renamed = tuple(m for m in (joint_map.get(n) for n in names) if isinstance(m, str))
        if renamed:
            groups[group] = renamed
    groups.update({k: tuple(v) for k, v in joint_map.items() if not isinstance(v, str)})
    return groups


def visibility_mask(skeleton: Skeleton, setting: str, joint_map: Optional[JointMap] = None) -> np.ndarray:
    """``(J,)`` bool mask of the joints visible in a named setting of :data:`SETTINGS`.

    Body (Bandai names, :attr:`Skeleton.groups`): ``"occluded-arm"`` hides the ``left_arm`` group,
    ``"end-effectors"`` shows only ``end_effectors`` (wrists and ankles, as in the paper),
    ``"occluded-legs"`` hides ``left_leg`` and ``right_leg``. Hand: ``"fingertips"`` shows only
    the ``fingertips`` group. ``"all"``: every joint.

    Any skeleton takes the body's settings with a ``joint_map`` (:func:`mapped_groups`), e.g.
    ``{"Hand_L": "LeftHand", ...}`` or ``{"end_effectors": ["LeftHand", ...]}``.

    Raises:
        ValueError: unknown setting for this skeleton's kind, or its joints are missing.
    """
    import numpy as np

    kind = skeleton.kind
    known = SETTINGS.get(kind, ("all",)) if joint_map is None else tuple(dict.fromkeys(SETTINGS.get(kind, ("all",)) + SETTINGS["body"]))
    if setting not in known:
        raise InputError(f"unknown IK setting {setting!r} for a {kind} skeleton; expected one of {known}")
    J = len(skeleton)
    if setting == "all":
        return np.ones(J, dtype=bool)
    groups = skeleton.groups if joint_map is None else mapped_groups(skeleton, joint_map)
    needed = _GROUPS[setting]
    names = [n for g in needed for n in groups.get(g, ())]
    if not names:
        raise InputError(f"setting {setting!r} needs the joint groups {needed}, which this skeleton lacks")
    idx = skeleton.indices(names)
    if setting in ("occluded-arm", "occluded-legs"):
        mask = np.ones(J, dtype=bool)
        mask[idx] = False
    else:
        mask = np.zeros(J, dtype=bool)
        mask[idx] = True
    return mask
