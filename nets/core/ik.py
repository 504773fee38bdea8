"""Rotations computed directly from joint positions, numpy (the analytic baseline and SMRM's extra input).

Per joint, parents first, the rotation that takes the template's bone
directions (a rest skeleton) to the observed ones: a minimal swing from the
parent's orientation for one child, a Kabsch fit for several (pelvis: hips and
spine; spine3: neck and collars). Leaves (head, feet, wrists) keep their
parent's orientation. The torch twin is ``nets.models.ik``; a test keeps them equal.
"""
from __future__ import annotations

import numpy as np

from . import quat
from .skeleton import PARENTS

CHILDREN = [[c for c, p in enumerate(PARENTS) if p == j] for j in range(len(PARENTS))]


def kabsch(a, b):
    """Rotation matrices (..., 3, 3) M minimising sum_k |M a_k - b_k|^2 for directions a, b (..., K, 3)."""
    H = np.swapaxes(a, -1, -2) @ b
    U, _, Vh = np.linalg.svd(H)
    V, Ut = np.swapaxes(Vh, -1, -2), np.swapaxes(U, -1, -2)
    d = np.sign(np.linalg.det(V @ Ut))
    D = np.zeros(H.shape)
    D[..., 0, 0] = D[..., 1, 1] = 1
    D[..., 2, 2] = d
    return V @ D @ Ut


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def analytic_rotations(joints, rest_joints):
    """joints (..., 22, 3) observed, rest_joints (..., 22, 3) template -> local quaternions (..., 22, 4)."""
    joints = np.asarray(joints, np.float64)
    rest = np.broadcast_to(np.asarray(rest_joints, np.float64), joints.shape)
    G = [None] * len(PARENTS)
    for j, p in enumerate(PARENTS):
        Gp = G[p] if p >= 0 else quat.identity(*joints.shape[:-2], dtype=np.float64)
        kids = CHILDREN[j]
        if not kids:
            G[j] = Gp
        elif len(kids) == 1:
            c = kids[0]
            u = quat.apply(Gp, rest[..., c, :] - rest[..., j, :])
            G[j] = quat.multiply(quat.between(u, joints[..., c, :] - joints[..., j, :]), Gp)
        else:
            a = _unit(np.stack([rest[..., c, :] - rest[..., j, :] for c in kids], -2))
            b = _unit(np.stack([joints[..., c, :] - joints[..., j, :] for c in kids], -2))
            G[j] = quat.from_matrix(kabsch(a, b)).astype(np.float64)
    q = [G[0]] + [quat.multiply(quat.conjugate(G[p]), G[j]) for j, p in enumerate(PARENTS) if p >= 0]
    return quat.canonical(np.stack(q, -2)).astype(np.float32)


def heading(joints):
    """Yaw (...) of skeletons (..., 22, 3): the angle of the left-right axis (hips and shoulders) from +X."""
    across = joints[..., 1, :] - joints[..., 2, :] + joints[..., 16, :] - joints[..., 17, :]
    return np.arctan2(across[..., 1], across[..., 0])
