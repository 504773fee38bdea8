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


_EYE = np.eye(3)


def kabsch(a, b):
    """Rotation matrices (..., 3, 3) M minimising sum_k |M a_k - b_k|^2 for directions a, b (..., K, 3)."""
    H = np.swapaxes(a, -1, -2) @ b
    U, _, Vh = np.linalg.svd(H)
    V, Ut = np.swapaxes(Vh, -1, -2), np.swapaxes(U, -1, -2)
    # V diag(1, 1, d) U^T, d = sign det(V U^T): V's last column times d (V is svd's own array, not used after)
    V[..., :, 2] *= np.sign(np.linalg.det(V @ Ut))[..., None]
    return V @ Ut


def _unit(v):
    return quat.normalize(v, 1e-9)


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
KIDS = np.array([CHILDREN[j] for j in MULTI])      # (joints fitted by Kabsch, their 3 children)


def swing(u, v):
    """Rotation matrices (..., 3, 3) of the smallest rotation taking direction u to direction v (..., 3):
    for unit u, v with c = u . v, R = I + 2 v u^T - (u + v)(u + v)^T / (1 + c) (R u = v, and R fixes u x v);
    half a turn about an axis normal to u when they are opposite. The matrix twin of ``quat.between``."""
    return _swing_unit(_unit(u), _unit(v))


def _swing_unit(u, v):
    c1 = 1 + (u * v).sum(-1)
    w = u + v
    R = 2 * v[..., :, None] * u[..., None, :]
    R -= w[..., :, None] * (w / np.maximum(c1, 1e-12)[..., None])[..., None, :]
    R += _EYE
    anti = c1 < 1e-7
    if anti.any():
        alt = np.where(np.abs(u[anti][..., :1]) < 0.9, [1.0, 0, 0], [0, 1.0, 0])
        n = _unit(np.cross(u[anti], alt))
        R[anti] = 2 * n[..., :, None] * n[..., None, :] - _EYE
    return R


def analytic_rotations(joints, rest_joints):
    """joints (..., 22, 3) observed, rest_joints (..., 22, 3) template -> local quaternions (..., 22, 4).

    Vectorised over the joints of each depth of the tree (8 depths rather than 22 joints: this runs
    once per frame online); the Kabsch fits do not depend on the parents and are done first, together.
    The chain is composed as 3 x 3 matrices, the bones' directions normalised once for all joints (a
    few array operations a depth; converted to quaternions once at the end).
    """
    joints = np.asarray(joints, np.float64)
    rest = np.asarray(rest_joints, np.float64)
    # every joint's bone from its parent, as a unit direction: observed and in the template (its own shape,
    # (22, 3) or batched as joints: the products below broadcast)
    obs = _unit(joints - joints[..., PARENT_INDEX, :])
    tpl = _unit(rest - rest[..., PARENT_INDEX, :])
    G = np.broadcast_to(_EYE, joints.shape[:-1] + (3, 3)).copy()          # (..., 22, 3, 3)
    G[..., MULTI, :, :] = kabsch(tpl[..., KIDS, :], obs[..., KIDS, :])
    for one, par, child, leaf, lpar in LEVELS:
        if len(one):
            Gp = G[..., par, :, :]
            u = (Gp @ tpl[..., child, :, None])[..., 0]
            G[..., one, :, :] = _swing_unit(u, obs[..., child, :]) @ Gp
        if len(leaf):
            G[..., leaf, :, :] = G[..., lpar, :, :]
    L = np.swapaxes(G[..., PARENT_INDEX, :, :], -1, -2) @ G
    L[..., 0, :, :] = G[..., 0, :, :]
    return quat.from_matrix(L)


def _depths():
    """Per depth of the tree (root first), as index arrays (built once: a list index is converted on every
    use): all its joints and their parents, its one-child joints and their children, and its joints of
    several children, each with its children."""
    depth = [0] * len(PARENTS)
    for j, p in enumerate(PARENTS):
        depth[j] = depth[p] + 1 if p >= 0 else 0
    out = []
    for d in range(max(depth) + 1):
        js = [j for j in range(len(PARENTS)) if depth[j] == d]
        one = [j for j in js if len(CHILDREN[j]) == 1]
        out.append((np.array(js, int), PARENT_INDEX[js], np.array(one, int), np.array([CHILDREN[j][0] for j in one], int),
                    [(j, np.array(CHILDREN[j], int)) for j in js if len(CHILDREN[j]) > 1]))
    return out


DEPTHS = _depths()


def correct_swing(q, joints, rest_joints, weight: float):
    """Local rotations q (..., 22, 4) (SMRM's), turned part of the way to the observed bone directions.

    Parents first, each joint's bone directions as q puts them on the template (rest_joints) are compared
    with the observed ones (joints): one child, the smallest swing between the two directions; several
    (pelvis, spine3), the Kabsch fit. The joint's global rotation is then turned by the fraction ``weight``
    of that correction (:func:`quat.power`), and its children follow. With weight 1 the joints' positions
    are the analytic rule's (:func:`analytic_rotations`) while q's twist about each bone and its leaves
    (head, feet, wrists) are kept; with 0, q itself.
    """
    if weight == 0:
        return q
    L = quat.to_matrix(np.asarray(q, np.float64))
    joints = np.asarray(joints, np.float64)
    rest = np.asarray(rest_joints, np.float64)
    obs = _unit(joints - joints[..., PARENT_INDEX, :])
    tpl = _unit(rest - rest[..., PARENT_INDEX, :])      # (22, 3) or batched as joints: matmul broadcasts
    G = L.copy()
    for d, (js, par, one, child, multi) in enumerate(DEPTHS):
        if d:
            G[..., js, :, :] = G[..., par, :, :] @ L[..., js, :, :]
        fits = []
        if len(one):     # u normalised again: float32 q makes L (and the chain G) rotations only to ~1e-7, and
            # the swing divides by 1 + u.v, which amplifies that near an opposite bone
            u = (G[..., one, :, :] @ tpl[..., child, :, None])[..., 0]
            fits.append((one, _swing_unit(_unit(u), obs[..., child, :])))
        for j, kids in multi:
            pred = (G[..., j, None, :, :] @ tpl[..., kids, :, None])[..., 0]
            fits.append((j, kabsch(pred, obs[..., kids, :])))
        for sel, M in fits:
            if weight != 1:
                M = quat.to_matrix(quat.power(quat.from_matrix(M), weight))
            G[..., sel, :, :] = M @ G[..., sel, :, :]
    out = np.swapaxes(G[..., PARENT_INDEX, :, :], -1, -2) @ G
    out[..., 0, :, :] = G[..., 0, :, :]
    return quat.from_matrix(out)


def heading(joints):
    """Yaw (...) of skeletons (..., 22, 3): the angle of the left-right axis (hips and shoulders) from +X."""
    across = joints[..., 1, :] - joints[..., 2, :] + joints[..., 16, :] - joints[..., 17, :]
    return np.arctan2(across[..., 1], across[..., 0])
