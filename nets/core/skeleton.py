"""The 22-joint skeleton of SPEC section 3 (SMPL order) as data.

``JOINT_NAMES[j]`` has parent ``PARENTS[j]`` (-1 for the pelvis); parents
always come before children. ``ANNY_BONE[j]`` is the ``cmu_mb`` bone (and CMU
BVH joint) whose head is joint ``j``. ``BONE_TO_JOINT`` collapses every
``cmu_mb`` / BVH bone onto the joint whose rotation moves it.
"""
from __future__ import annotations

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee",
    "spine2", "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot",
    "neck", "left_collar", "right_collar", "head", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)
PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
)
ANNY_BONE: tuple[str, ...] = (
    "Hips", "LeftUpLeg", "RightUpLeg", "LowerBack", "LeftLeg", "RightLeg",
    "Spine", "LeftFoot", "RightFoot", "Spine1", "LeftToeBase", "RightToeBase",
    "Neck", "LeftShoulder", "RightShoulder", "Head", "LeftArm", "RightArm",
    "LeftForeArm", "RightForeArm", "LeftHand", "RightHand",
)
NUM_JOINTS = 22
# the joint each joint becomes in the mirror image (x -> -x): left <-> right
MIRROR: tuple[int, ...] = tuple(
    JOINT_NAMES.index(n.replace("left_", "#").replace("right_", "left_").replace("#", "right_")) for n in JOINT_NAMES)

# the 21 bones (child, parent), and the same bones with each left/right pair as one group (13 groups)
BONES: tuple[tuple[int, int], ...] = tuple((c, p) for c, p in enumerate(PARENTS) if p >= 0)
BONE_GROUPS: tuple[tuple[int, ...], ...] = tuple(dict.fromkeys(
    tuple(sorted({i, BONES.index((MIRROR[c], MIRROR[p]))})) for i, (c, p) in enumerate(BONES)))


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    """(..., 22, 3) -> (..., 21) the lengths of the bones (:data:`BONES`)."""
    return np.stack([np.linalg.norm(joints[..., c, :] - joints[..., p, :], axis=-1) for c, p in BONES], -1)


def bone_group_lengths(joints: np.ndarray) -> np.ndarray:
    """(..., 22, 3) -> (..., 13) the bone lengths, each left/right pair averaged (:data:`BONE_GROUPS`)."""
    L = bone_lengths(joints)
    return np.stack([L[..., list(g)].mean(-1) for g in BONE_GROUPS], -1)


_EXTRA = {
    "LHipJoint": "pelvis", "RHipJoint": "pelvis", "Neck1": "neck",
    # finger and thumb bones (Anny names them LeftHandFinger1, the BVH LeftHandIndex1)
    "LeftFingerBase": "left_wrist", "LeftHandFinger1": "left_wrist",
    "LeftHandIndex1": "left_wrist", "LThumb": "left_wrist",
    "RightFingerBase": "right_wrist", "RightHandFinger1": "right_wrist",
    "RightHandIndex1": "right_wrist", "RThumb": "right_wrist",
}
BONE_TO_JOINT: dict[str, int] = {b: j for j, b in enumerate(ANNY_BONE)}
BONE_TO_JOINT.update({b: JOINT_NAMES.index(n) for b, n in _EXTRA.items()})

# SPEC section 4: the direction each limb segment points in the T-pose.
# Segment of joint j = from joint j to the child listed here.
LIMB_DIRECTIONS: dict[str, tuple[str, tuple[float, float, float]]] = {
    "left_hip": ("left_knee", (0.0, 0.0, -1.0)),
    "left_knee": ("left_ankle", (0.0, 0.0, -1.0)),
    "right_hip": ("right_knee", (0.0, 0.0, -1.0)),
    "right_knee": ("right_ankle", (0.0, 0.0, -1.0)),
    "left_shoulder": ("left_elbow", (1.0, 0.0, 0.0)),
    "left_elbow": ("left_wrist", (1.0, 0.0, 0.0)),
    "right_shoulder": ("right_elbow", (-1.0, 0.0, 0.0)),
    "right_elbow": ("right_wrist", (-1.0, 0.0, 0.0)),
}


def check_topology(parents=PARENTS) -> None:
    """Raise ValueError unless every parent index precedes its child."""
    for j, p in enumerate(parents):
        if p >= j:
            raise ValueError(f"joint {j} ({JOINT_NAMES[j]}) has parent {p}: parents must come first")


def children(j: int) -> list[int]:
    return [c for c, p in enumerate(PARENTS) if p == j]


def descendants(j: int) -> list[int]:
    """All joints below ``j`` (not ``j`` itself), in index order."""
    out: set[int] = set()
    for c in range(NUM_JOINTS):
        p = PARENTS[c]
        while p >= 0:
            if p == j:
                out.add(c)
                break
            p = PARENTS[p]
    return sorted(out)


def collapse_weights(bone_weights: np.ndarray, bone_names) -> np.ndarray:
    """Sum per-bone skinning weights onto the 22 joints.

    Args:
        bone_weights: (V, B) weights over ``bone_names`` (B names).
    Returns:
        (V, 22) float32 weights, rows renormalised to sum to 1.
    """
    bone_weights = np.asarray(bone_weights, dtype=np.float64)
    out = np.zeros((bone_weights.shape[0], NUM_JOINTS))
    for b, name in enumerate(bone_names):
        if name not in BONE_TO_JOINT:
            raise KeyError(f"bone {name!r} has no joint in the 22-joint skeleton")
        out[:, BONE_TO_JOINT[name]] += bone_weights[:, b]
    s = out.sum(1, keepdims=True)
    if np.any(s <= 0):
        raise ValueError("some vertices have no skinning weight")
    return (out / s).astype(np.float32)


check_topology()
