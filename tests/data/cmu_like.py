"""A synthetic BVH clip shaped like the CMU motion capture conversions (31 joints, ``Zrotation
Yrotation Xrotation`` channels, 120 fps, lengths in CMU's unit of about 5.64 cm), for the tests of
a skeleton the project has never seen. Written from seeded random angles; no CMU data."""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: (joint, parent, offset in cm): a person about 175 cm tall, standing, Y up.
JOINTS = [
    ("Hips", None, (0, 0, 0)),
    ("LHipJoint", "Hips", (0, 0, 0)),
    ("LeftUpLeg", "LHipJoint", (9, -6, 2)),
    ("LeftLeg", "LeftUpLeg", (0, -42, 0)),
    ("LeftFoot", "LeftLeg", (0, -41, 0)),
    ("LeftToeBase", "LeftFoot", (0, -5, 12)),
    ("RHipJoint", "Hips", (0, 0, 0)),
    ("RightUpLeg", "RHipJoint", (-9, -6, 2)),
    ("RightLeg", "RightUpLeg", (0, -42, 0)),
    ("RightFoot", "RightLeg", (0, -41, 0)),
    ("RightToeBase", "RightFoot", (0, -5, 12)),
    ("LowerBack", "Hips", (0, 0, 0)),
    ("Spine", "LowerBack", (0, 12, 0)),
    ("Spine1", "Spine", (0, 12, 0)),
    ("Neck", "Spine1", (0, 14, 0)),
    ("Neck1", "Neck", (0, 5, 0)),
    ("Head", "Neck1", (0, 7, 0)),
    ("LeftShoulder", "Spine1", (4, 12, 0)),
    ("LeftArm", "LeftShoulder", (14, 0, 0)),
    ("LeftForeArm", "LeftArm", (28, 0, 0)),
    ("LeftHand", "LeftForeArm", (25, 0, 0)),
    ("LeftFingerBase", "LeftHand", (4, 0, 0)),
    ("LeftHandIndex1", "LeftFingerBase", (4, 0, 0)),
    ("LThumb", "LeftHand", (3, 0, 3)),
    ("RightShoulder", "Spine1", (-4, 12, 0)),
    ("RightArm", "RightShoulder", (-14, 0, 0)),
    ("RightForeArm", "RightArm", (-28, 0, 0)),
    ("RightHand", "RightForeArm", (-25, 0, 0)),
    ("RightFingerBase", "RightHand", (-4, 0, 0)),
    ("RightHandIndex1", "RightFingerBase", (-4, 0, 0)),
    ("RThumb", "RightHand", (-3, 0, 3)),
]
#: Centimetres per unit of the CMU conversions (inches scaled by 1 / 0.45).
CMU_UNIT_CM = 2.54 / 0.45
#: The joint map a user gives for the body settings (Bandai names -> CMU names).
JOINT_MAP = {
    "Hand_L": "LeftHand",
    "Hand_R": "RightHand",
    "Foot_L": "LeftFoot",
    "Foot_R": "RightFoot",
    "Shoulder_L": "LeftShoulder",
    "UpperArm_L": "LeftArm",
    "LowerArm_L": "LeftForeArm",
    "UpperLeg_L": "LeftUpLeg",
    "LowerLeg_L": "LeftLeg",
    "Toes_L": "LeftToeBase",
    "UpperLeg_R": "RightUpLeg",
    "LowerLeg_R": "RightLeg",
    "Toes_R": "RightToeBase",
}


def write_cmu_like_bvh(path: Path, frames: int = 60, seed: int = 0, degrees: float = 25.0) -> Path:
    """Write the clip: every joint rotated by seeded smooth angles of up to ``degrees``."""
    rng = np.random.default_rng(seed)
    children = {}
    for name, parent, _ in JOINTS:
        children.setdefault(parent, []).append(name)
    offsets = {name: np.asarray(off, dtype=float) / CMU_UNIT_CM for name, _, off in JOINTS}
    lines = ["HIERARCHY"]

    def emit(name, depth):
        pad = "  " * depth
        head = "ROOT" if depth == 0 else "JOINT"
        lines.append(f"{pad}{head} {name}")
        lines.append(f"{pad}{{")
        o = offsets[name]
        lines.append(f"{pad}  OFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}")
        chans = "6 Xposition Yposition Zposition Zrotation Yrotation Xrotation" if depth == 0 else "3 Zrotation Yrotation Xrotation"
        lines.append(f"{pad}  CHANNELS {chans}")
        kids = children.get(name, [])
        for kid in kids:
            emit(kid, depth + 1)
        if not kids:
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET 0.0 {-1.0 / CMU_UNIT_CM:.6f} 0.0", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    emit("Hips", 0)
    t = np.linspace(0, 2 * np.pi, frames)[:, None]
    phase, freq = rng.uniform(0, 2 * np.pi, (1, 3 * len(JOINTS))), rng.uniform(0.5, 2, (1, 3 * len(JOINTS)))
    angles = degrees * np.sin(freq * t + phase)
    root = np.concatenate([np.zeros((frames, 1)), np.full((frames, 1), 17.0), np.linspace(0, 20, frames)[:, None]], axis=1)
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {1 / 120:.8f}"]
    for f in range(frames):
        lines.append(" ".join(f"{v:.4f}" for v in [*root[f], *angles[f]]))
    path.write_text("\n".join(lines) + "\n")
    return path
