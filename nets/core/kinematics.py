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
    columns of A_j, row 4j + 3 is b_j, so that a vertex's position is its row of :class:`SkinningBasis` times them."""
    b = J - (G @ rest[None, :, :, None])[..., 0]
    T = np.concatenate([np.swapaxes(G, -1, -2), b[:, :, None]], 2)     # (F, 22, 4, 3)
    return T.reshape(len(T), 4 * G.shape[1], 3).astype(np.float32, copy=False)


class SkinningBasis:
    """A target's skinning weights ready for LBS: w_vj * (x, y, z, 1) of each vertex v and joint j, (V, 88).

    LBS, sum_j w_vj (A_j v + b_j), is then one product with :func:`skinning_transforms` per frame; built
    once per target. Measured against blending the 4 kept influences by gathering their transforms, and
    against the dense (V, 22) product of the weights followed by the per-vertex affine map, it is the
    fastest (``docs/benchmark.md``). For one frame it is a (V, 88) x (88, 3) product; for many, one
    (3F, 88) x (88, V) product with the transposed basis (a view, no second copy), which BLAS runs at full
    speed (with F = 1 its 3 rows make it slower)."""

    def __init__(self, V, weights):
        Vh = np.concatenate([V, np.ones((len(V), 1), V.dtype)], 1)
        self.rows = np.ascontiguousarray((weights[:, :, None] * Vh[:, None, :]).reshape(len(V), -1), np.float32)
        self.cols = self.rows.T          # a view: BLAS reads it transposed as fast as a copy, without the memory

    def blend(self, G, J, rest):
        """(F, 22, 3, 3) global rotations, (F, 22, 3) joints, (22, 3) rest joints -> vertices (F, V, 3)."""
        T = skinning_transforms(G, J, rest)                                     # (F, 88, 3)
        if len(T) < 4:
            return self.rows @ T
        out = np.swapaxes(T, 1, 2).reshape(-1, T.shape[1]) @ self.cols           # (3F, V)
        return np.ascontiguousarray(np.swapaxes(out.reshape(len(T), 3, -1), 1, 2))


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
