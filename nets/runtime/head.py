"""The head's turn about the neck, read from the scan's points (numpy).

The head is a leaf of SPEC 3's skeleton: no joint shows how it is turned about the neck-to-head bone, so
SMRM's rotation of it is a guess from the rest of the body. The scan shows it. Around the source's head joint,
the head's cross-section at right angles to the neck-to-head bone is longer front to back (with the nose) than
from ear to ear, so the longest axis of the points' spread in that plane gives the face's direction up to its
sign, which is taken as the one nearer the direction SMRM's head faces. :class:`HeadTwist` turns the head's
rotation about that bone by a running average (``runtime.json``'s ``head_twist``, the weight of each frame's
reading) of the angle from SMRM's facing to the scan's, frame by frame as the frames come out (causal: it adds
no frame of latency, and its average follows a change of the head's turn over about ten frames). The turn is
about the source's neck-to-head bone as read: turning about the target's bone as SMRM poses it, with the axis's
sign taken nearer the facing already turned, did worse on the validation cases (README, *How it works*, step 3). The target's head then faces as the source's does (SPEC 5: the same local rotations, so
the same global ones); only the head's own vertices move.

Written by hand (a 3 x 3 eigen-decomposition a frame): a stock Blender's numpy is all it needs.
"""
from __future__ import annotations

import numpy as np

from ..core import quat

HEAD, NECK = 15, 12
SHOULDERS = (16, 17)
ACROSS = 0.55       # the head's points: within this many shoulder widths of the neck-to-head line,
ABOVE = 0.8         # not more than this many shoulder widths above the head joint along it,
BELOW = 0.3         # and not more than this many neck-to-head bone lengths below it (the shoulders left out)
MIN_POINTS = 15     # fewer: no reading that frame (the running average stands)
FACING = np.array([0.0, -1.0, 0.0])     # where a head at rest faces (SPEC 4's T-pose faces -Y)


def head_axis(points: np.ndarray, joints: np.ndarray):
    """A scan's points (N, 3) and the source's joints (22, 3) of that frame -> (the head's front-back axis (3,),
    a unit vector at right angles to the neck-to-head bone, its sign arbitrary; that bone's direction (3,)), or
    (None, bone) when fewer than :data:`MIN_POINTS` points lie around the head. The head's points are measured
    in shoulder widths, not in neck-to-head lengths: a child's head is large for its neck (on the validation
    cases a sphere of 1.6 neck-to-head lengths held only part of a child's head, and the turn read from it
    was wrong more often than SMRM's; README, *How it works*, step 3)."""
    head, neck = np.asarray(joints[HEAD], np.float64), np.asarray(joints[NECK], np.float64)
    up = head - neck
    length = float(np.linalg.norm(up))
    if length < 1e-6:
        return None, np.array([0.0, 0.0, 1.0])
    up /= length
    width = float(np.linalg.norm(np.asarray(joints[SHOULDERS[0]], np.float64) - joints[SHOULDERS[1]]))
    d = np.asarray(points, np.float64) - head
    along = d @ up
    across = d - np.outer(along, up)
    sel = ((across * across).sum(1) < (ACROSS * width) ** 2) & (along > -BELOW * length) & (along < ABOVE * width)
    if sel.sum() < MIN_POINTS:
        return None, up
    q = across[sel] - across[sel].mean(0)          # the spread across the bone
    return _across(np.linalg.eigh(q.T @ q)[1][:, 2], up), up      # its longest axis


def _turn(axis: np.ndarray, angle: float) -> np.ndarray:
    """The rotation matrix of ``angle`` radians about the unit ``axis`` (Rodrigues)."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


class HeadTwist:
    """The running turn of the head about the neck-to-head bone (``alpha``: each reading's weight in the
    average, 0 < alpha <= 1); :meth:`reset` starts a new sequence."""

    def __init__(self, alpha: float):
        if not 0 < alpha <= 1:
            raise ValueError(f"head_twist must be a weight from 0 (exclusive) to 1, got {alpha}")
        self.alpha = float(alpha)
        self.reset()

    def reset(self) -> None:
        self.angle = None        # the running angle from SMRM's facing to the scan's (radians)

    def apply(self, q: np.ndarray, G: np.ndarray, readings: list) -> tuple[np.ndarray, np.ndarray]:
        """The frames' local rotations q (T, 22, 4) and global rotation matrices G (T, 22, 3, 3) (forward
        kinematics of q), with each frame's :func:`head_axis` reading (axis or None, the source's bone) -> q and G
        with the head turned about that bone by the running angle (new arrays; the other joints unchanged)."""
        if len(readings) != len(q):
            raise ValueError(f"head twist: {len(readings)} readings for {len(q)} frames")
        q, G = q.copy(), G.copy()
        for t, (axis, up) in enumerate(readings):
            face = _across(G[t, HEAD].astype(np.float64) @ FACING, up)
            if face is None:         # SMRM's head faces along the bone: no facing to turn from
                continue
            if axis is not None:
                axis = axis if axis @ face >= 0 else -axis
                seen = float(np.arctan2(np.cross(face, axis) @ up, face @ axis))
                if self.angle is None:
                    self.angle = seen
                else:                # the average of angles, along the shorter way round
                    self.angle += self.alpha * float(np.angle(np.exp(1j * (seen - self.angle))))
            if self.angle is None:
                continue
            turned = _turn(up, self.angle) @ G[t, HEAD].astype(np.float64)
            G[t, HEAD] = turned
            local = quat.from_matrix(G[t, NECK].astype(np.float64).T @ turned)
            q[t, HEAD] = local if local @ q[t, HEAD] >= 0 else -local      # the sign continuous, as given
        return q, G


def _across(v, up: np.ndarray):
    """The unit vector of v's part at right angles to the unit vector ``up``, or None if it has next to none."""
    v = np.asarray(v, np.float64) - (np.asarray(v, np.float64) @ up) * up
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else None
