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
    """q (F, 22, 4) local rotations, root (F, 3), rest (22, 3) -> joints (F, 22, 3), global rotations as
    matrices (F, 22, 3, 3).

    Vectorised over the joints of each depth of the tree (parents come first, checked). The chain is
    composed as 3 x 3 matrices, which skinning needs anyway: one product per depth rather than the dozen
    array operations of a quaternion product (this runs every frame online)."""
    key = tuple(parents)
    if key not in _DEPTHS:
        check_topology(parents)
        _DEPTHS[key] = _depths(parents)
    par = np.array([max(p, 0) for p in parents])
    R = quat.to_matrix(q)
    G = np.empty_like(R)
    P = np.empty(q.shape[:-1] + (3,), q.dtype)
    G[:, 0], P[:, 0] = R[:, 0], root
    bones = (rest - rest[par]).astype(q.dtype)[:, :, None]       # (22, 3, 1)
    for js in _DEPTHS[key]:
        Gp = G[:, par[js]]
        G[:, js] = Gp @ R[:, js]
        P[:, js] = P[:, par[js]] + (Gp @ bones[js])[..., 0]
    return P, G


def skinning_transforms(G, J, rest):
    """(F, 22, 3, 3) global rotations, (F, 22, 3) joints, (22, 3) rest joints -> the per-joint affine maps
    v -> A_j v + b_j (A_j = G_j, b_j = p_j - A_j r_j) stacked as (F, 22 * 4, 3): rows 4j .. 4j+2 are the
    columns of A_j, row 4j + 3 is b_j, so that a vertex's position is sum_j w_vj (x, y, z, 1) times rows 4j .. 4j+3."""
    b = J - (G @ rest[None, :, :, None])[..., 0]
    T = np.concatenate([np.swapaxes(G, -1, -2), b[:, :, None]], 2)     # (F, 22, 4, 3)
    return T.reshape(len(T), 4 * G.shape[1], 3).astype(np.float32, copy=False)


class SkinningBasis:
    """A target's skinning weights ready for LBS, built once per target: the weights by joint (22, V) and
    the vertices' coordinates (3, V), both laid out vertex-last.

    LBS, v' = sum_j w_vj (A_j v + b_j), is then per frame one (12, 22) x (22, V) product, the 12 rows being
    the coefficients of x, y, z and 1 in each output coordinate (the joints' maps blended per vertex), and
    four multiply-adds over contiguous (V,) rows; for F frames the product is one (12 F, 22) x (22, V).
    Measured in ``docs/benchmark.md`` against the (V, 88) basis it replaced (w_vj (x, y, z, 1) times the
    stacked maps: a (V, 88) x (88, 3) product, whose 3 output columns leave BLAS memory-bound on a 4.8 MB
    matrix for a 13,718-vertex target), against gathering the 4 kept influences, and against the dense
    (V, 22) product followed by each vertex's map applied in (V, 3) layout."""

    def __init__(self, V, weights):
        self.by_joint = np.ascontiguousarray(np.asarray(weights, np.float32).T)          # (22, V)
        self.coords = np.ascontiguousarray(np.asarray(V, np.float32).T)                   # (3, V)

    def blend(self, G, J, rest):
        """(F, 22, 3, 3) global rotations, (F, 22, 3) joints, (22, 3) rest joints -> vertices (F, V, 3)."""
        F, nj = G.shape[:2]
        b = J - (G @ rest[None, :, :, None])[..., 0]                               # v -> A_j v + b_j, A_j = G_j
        # C[f, 4c + k, j]: joint j's coefficient of x, y, z, 1 (k) in output coordinate c: [A_j | b_j][c, k]
        C = np.concatenate([G, b[..., None]], -1).astype(np.float32).transpose(0, 2, 3, 1).reshape(F * 12, nj)
        M = (C @ self.by_joint).reshape(F, 3, 4, -1)                                # blended maps (F, 3, 4, V)
        out = M[:, :, 3]                                                           # the translation part
        for k in range(3):
            out += M[:, :, k] * self.coords[k]
        return np.ascontiguousarray(np.swapaxes(out, 1, 2))

    def lowest(self, G, J, rest):
        """The height of each frame's lowest vertex (F,): :meth:`blend`'s z row alone (a (4 F, 22) x (22, V)
        product, a third of blend's), then its minimum over the vertices."""
        F, nj = G.shape[:2]
        b = J - (G @ rest[None, :, :, None])[..., 0]
        # C[f, k, j]: joint j's coefficient of x, y, z, 1 (k) in the output z: [A_j | b_j][2, k]
        C = np.concatenate([G[:, :, 2], b[..., 2:3]], -1).astype(np.float32).transpose(0, 2, 1).reshape(F * 4, nj)
        M = (C @ self.by_joint).reshape(F, 4, -1)
        z = M[:, 3]
        for k in range(3):
            z += M[:, k] * self.coords[k]
        return z.min(1)


def sparse_weights(W, k: int = 4):
    """Dense (V, 22) weights with at most k non-zeros per row -> joint indices (V, k) and weights (V, k)."""
    idx = np.argsort(-W, axis=1)[:, :k]
    return idx.astype(np.intp), np.take_along_axis(W, idx, 1).astype(np.float32)


def linear_blend_skinning(V, weights, G, J, rest):
    """V (V, 3), weights: dense (V, 22) or sparse (idx, w) from :func:`sparse_weights`, G (F, 22, 3, 3),
    J (F, 22, 3), rest (22, 3) -> (F, V, 3). The sparse form gathers and blends only the kept influences
    (kept to measure it against; the runtime uses :class:`SkinningBasis`)."""
    if not isinstance(weights, tuple):
        return SkinningBasis(V, weights).blend(G, J, rest)
    idx, w = weights
    T = skinning_transforms(G, J, rest).reshape(len(G), -1, 4, 3)          # (F, 22, 4, 3)
    Vh = np.concatenate([V, np.ones((len(V), 1), V.dtype)], 1)
    out = 0
    for k in range(idx.shape[1]):
        out = out + np.einsum("vc,fvcd->fvd", w[:, k, None] * Vh, T[:, idx[:, k]])
    return out.astype(np.float32, copy=False)
