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


def _levels():
    """Joints by depth in the tree, as index arrays: (joints, parents, first child) of one-child joints and
    (joints, parents) of leaves, per depth; and the joints fitted by Kabsch (several children)."""
    depth = [0] * len(PARENTS)
    for j, p in enumerate(PARENTS):
        depth[j] = depth[p] + 1 if p >= 0 else 0
    levels = []
    for d in range(max(depth) + 1):
        js = [j for j in range(len(PARENTS)) if depth[j] == d and PARENTS[j] >= 0]
        one = [j for j in js if len(CHILDREN[j]) == 1]
        leaf = [j for j in js if not CHILDREN[j]]
        levels.append((np.array(one, int), np.array([PARENTS[j] for j in one], int),
                       np.array([CHILDREN[j][0] for j in one], int),
                       np.array(leaf, int), np.array([PARENTS[j] for j in leaf], int)))
    multi = [j for j in range(len(PARENTS)) if len(CHILDREN[j]) > 1]
    return levels, multi


LEVELS, MULTI = _levels()
PARENT_INDEX = np.array([max(p, 0) for p in PARENTS])


def analytic_rotations(joints, rest_joints):
    """joints (..., 22, 3) observed, rest_joints (..., 22, 3) template -> local quaternions (..., 22, 4).

    Vectorised over the joints of each depth of the tree (8 depths rather than 22 joints: this runs
    once per frame online); the Kabsch fits do not depend on the parents and are done first, together.
    """
    joints = np.asarray(joints, np.float64)
    rest = np.broadcast_to(np.asarray(rest_joints, np.float64), joints.shape)
    G = quat.identity(*joints.shape[:-1], dtype=np.float64)                  # (..., 22, 4)
    kids = [CHILDREN[j] for j in MULTI]                                       # 3 children each
    a = _unit(np.stack([rest[..., k, :] - rest[..., j:j + 1, :] for j, k in zip(MULTI, kids)], -3))
    b = _unit(np.stack([joints[..., k, :] - joints[..., j:j + 1, :] for j, k in zip(MULTI, kids)], -3))
    G[..., MULTI, :] = quat.from_matrix(kabsch(a, b))
    for one, par, child, leaf, lpar in LEVELS:
        if len(one):
            Gp = G[..., par, :]
            u = quat.apply(Gp, rest[..., child, :] - rest[..., one, :])
            G[..., one, :] = quat.multiply(quat.between(u, joints[..., child, :] - joints[..., one, :]), Gp)
        if len(leaf):
            G[..., leaf, :] = G[..., lpar, :]
    q = quat.multiply(quat.conjugate(G[..., PARENT_INDEX, :]), G)
    q[..., 0, :] = G[..., 0, :]
    return quat.canonical(q).astype(np.float32)


def heading(joints):
    """Yaw (...) of skeletons (..., 22, 3): the angle of the left-right axis (hips and shoulders) from +X."""
    across = joints[..., 1, :] - joints[..., 2, :] + joints[..., 16, :] - joints[..., 17, :]
    return np.arctan2(across[..., 1], across[..., 0])
