"""Forward kinematics and linear blend skinning in numpy (SPEC 5), as the runtime and Blender use them.

The torch twins used for training and data synthesis are in ``nets.models.kinematics``.
"""
from __future__ import annotations

import numpy as np

from . import quat
from .skeleton import PARENTS, check_topology


def _depths(parents):
    depth = [0] * len(parents)
    for j, p in enumerate(parents):
        depth[j] = depth[p] + 1 if p >= 0 else 0
    return [np.array([j for j in range(len(parents)) if depth[j] == d]) for d in range(1, max(depth) + 1)]


_DEPTHS = {tuple(PARENTS): _depths(PARENTS)}


def forward_kinematics(q, root, rest, parents=PARENTS):
    """q (F, 22, 4) local rotations, root (F, 3), rest (22, 3) -> joints (F, 22, 3), global rotations (F, 22, 4).

    Vectorised over the joints of each depth of the tree (parents come first, checked)."""
    key = tuple(parents)
    if key not in _DEPTHS:
        check_topology(parents)
        _DEPTHS[key] = _depths(parents)
    par = np.array([max(p, 0) for p in parents])
    G = np.empty_like(q)
    P = np.empty(q.shape[:-1] + (3,), q.dtype)
    G[:, 0], P[:, 0] = q[:, 0], root
    bones = (rest - rest[par]).astype(q.dtype)
    for js in _DEPTHS[key]:
        ps = par[js]
        G[:, js] = quat.multiply(G[:, ps], q[:, js])
        P[:, js] = P[:, ps] + quat.apply(G[:, ps], np.broadcast_to(bones[js], P[:, js].shape))
    return P, G


def skinning_transforms(G, J, rest):
    """(F, 22, 4), (F, 22, 3), (22, 3) -> per-joint affine maps (F, 22, 12): 9 of A_j, 3 of b_j = p_j - A_j R_j."""
    A = quat.to_matrix(G)                                   # (F, 22, 3, 3)
    b = J - (A * rest[None, :, None, :]).sum(-1)
    return np.concatenate([A.reshape(*A.shape[:2], 9), b], -1).astype(np.float32)


def sparse_weights(W, k: int = 4):
    """Dense (V, 22) weights with at most k non-zeros per row -> joint indices (V, k) and weights (V, k)."""
    idx = np.argsort(-W, axis=1)[:, :k]
    return idx.astype(np.intp), np.take_along_axis(W, idx, 1).astype(np.float32)


def linear_blend_skinning(V, weights, G, J, rest):
    """V (V, 3), weights: dense (V, 22) or sparse (idx, w) from :func:`sparse_weights`, G (F, 22, 4),
    J (F, 22, 3), rest (22, 3) -> (F, V, 3). The sparse form blends only the kept influences."""
    T = skinning_transforms(G, J, rest)                     # (F, 22, 12)
    if isinstance(weights, tuple):
        idx, w = weights
        M = w[None, :, 0, None] * T[:, idx[:, 0]]
        for k in range(1, idx.shape[1]):
            M += w[None, :, k, None] * T[:, idx[:, k]]      # (F, V, 12)
    else:
        M = weights @ T
    out = M[..., 9:]
    for c in range(3):
        out = out + M[..., c:9:3] * V[None, :, c:c + 1]     # column c of each A times coordinate c
    return out.astype(np.float32, copy=False)
