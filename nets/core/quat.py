"""Unit quaternions in numpy, (w, x, y, z) as SPEC 5 and Blender use (shapes (..., 4)).

Hand-written rather than imported: a stock Blender's Python has numpy but
neither scipy's nor roma's rotations, and the runtime must run there.
The torch twins used in training are in ``nets.models.rotations`` (over roma).
"""
from __future__ import annotations

import numpy as np


def identity(*shape, dtype=np.float32) -> np.ndarray:
    q = np.zeros(shape + (4,), dtype)
    q[..., 0] = 1
    return q


def multiply(a, b):
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def conjugate(q):
    return q * np.array([1, -1, -1, -1], q.dtype)


def normalize(q, eps=1e-8):
    # the norm as a plain sum: np.linalg.norm's checks cost more than the sum on a frame's 22 rotations
    return q / np.maximum(np.sqrt((q * q).sum(-1, keepdims=True)), eps)


def canonical(q):
    """The representative of +-q with w >= 0."""
    return np.where(q[..., :1] < 0, -q, q)


def continuous(q, prev=None):
    """A copy of quaternions q (T, ..., 4) along a sequence, each turned to -q where it is more than half a turn
    (in 4D) from the one before it (``prev`` (..., 4) before the first, if given): q and -q are one rotation,
    and an average over frames needs them on one side."""
    q = np.array(q)
    for t in range(len(q)):
        before = prev if t == 0 else q[t - 1]
        if before is not None:
            q[t][(q[t] * before).sum(-1) < 0] *= -1
    return q


def cross(a, b):
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], -1)


def apply(q, v):
    """Rotate vectors v (..., 3) by q (..., 4)."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def _to_matrix_map():
    """(16, 9): the rotation matrix's entries as a linear map of the products q_a q_b (a, b in w, x, y, z)."""
    A = np.zeros((4, 4, 9))
    w, x, y, z = range(4)
    for e, terms in enumerate([[(0, 0, 1), (y, y, -2), (z, z, -2)], [(x, y, 2), (w, z, -2)], [(x, z, 2), (w, y, 2)],
                               [(x, y, 2), (w, z, 2)], [(0, 0, 1), (x, x, -2), (z, z, -2)], [(y, z, 2), (w, x, -2)],
                               [(x, z, 2), (w, y, -2)], [(y, z, 2), (w, x, 2)], [(0, 0, 1), (x, x, -2), (y, y, -2)]]):
        for a, b, c in terms:
            if (a, b, c) == (0, 0, 1):          # the constant 1 = |q|^2 for a unit q
                for k in range(4):
                    A[k, k, e] += 1
            else:
                A[a, b, e] += c
    return A.reshape(16, 9)


def _from_matrix_map():
    """(10, 20): Shepperd's four candidate quaternions (4 x 4) and the four diagonal measures that pick one,
    as a linear map of the 9 entries of a rotation matrix and a constant 1."""
    A = np.zeros((10, 4, 4))
    m = lambda i, j: 3 * i + j
    one = 9
    rows = [[[(one, 1), (m(0, 0), 1), (m(1, 1), 1), (m(2, 2), 1)], [(m(2, 1), 1), (m(1, 2), -1)],
             [(m(0, 2), 1), (m(2, 0), -1)], [(m(1, 0), 1), (m(0, 1), -1)]],
            [[(m(2, 1), 1), (m(1, 2), -1)], [(one, 1), (m(0, 0), 1), (m(1, 1), -1), (m(2, 2), -1)],
             [(m(0, 1), 1), (m(1, 0), 1)], [(m(0, 2), 1), (m(2, 0), 1)]],
            [[(m(0, 2), 1), (m(2, 0), -1)], [(m(0, 1), 1), (m(1, 0), 1)],
             [(one, 1), (m(0, 0), -1), (m(1, 1), 1), (m(2, 2), -1)], [(m(1, 2), 1), (m(2, 1), 1)]],
            [[(m(1, 0), 1), (m(0, 1), -1)], [(m(0, 2), 1), (m(2, 0), 1)], [(m(1, 2), 1), (m(2, 1), 1)],
             [(one, 1), (m(0, 0), -1), (m(1, 1), -1), (m(2, 2), 1)]]]
    for r, row in enumerate(rows):
        for c, terms in enumerate(row):
            for i, k in terms:
                A[i, r, c] += k
    D = np.zeros((10, 4))                                   # trace, m00, m11, m22
    D[[m(0, 0), m(1, 1), m(2, 2)], 0] = 1
    D[m(0, 0), 1] = D[m(1, 1), 2] = D[m(2, 2), 3] = 1
    return np.concatenate([A.reshape(10, 16), D], 1)


_TO_MATRIX, _FROM_MATRIX = _to_matrix_map(), _from_matrix_map()


def to_matrix(q):
    """(..., 4) unit quaternions -> (..., 3, 3) rotation matrices: one product of the outer product q q^T
    with a constant map (a few array operations, whatever the batch: it runs every frame online)."""
    q = np.asarray(q)
    qq = (q[..., :, None] * q[..., None, :]).reshape(q.shape[:-1] + (16,))
    return (qq @ _TO_MATRIX.astype(q.dtype)).reshape(q.shape[:-1] + (3, 3))


def from_matrix(m):
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) with w >= 0 (Shepperd's method: of the four
    formulas, the one whose pivot is largest; all four and the pivots come from one linear map)."""
    m = np.asarray(m, np.float64)
    lead = m.shape[:-2]
    out = m.reshape(-1, 9) @ _FROM_MATRIX[:9] + _FROM_MATRIX[9]      # (n, 20): the map of (m, 1)
    cands = out[:, :16].reshape(-1, 4, 4)
    best = cands[np.arange(len(cands)), out[:, 16:].argmax(-1)]       # each row's candidate of largest pivot
    return canonical(normalize(best)).astype(np.float32).reshape(lead + (4,))


def between(u, v, eps=1e-9):
    """Smallest rotation taking direction u to direction v, (..., 3) -> (..., 4)."""
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), eps)
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), eps)
    u, v = np.broadcast_arrays(u, v)
    d = (u * v).sum(-1, keepdims=True)
    q = np.concatenate([1.0 + d, cross(u, v)], -1)
    anti = (1.0 + d)[..., 0] < 1e-7
    if anti.any():
        alt = np.where(np.abs(u[..., :1]) < 0.9, [1.0, 0, 0], [0, 1.0, 0])
        q = np.where(anti[..., None], np.concatenate([np.zeros_like(d), cross(u, alt)], -1), q)
    return normalize(q)


def power(q, t):
    """q^t: the rotation of unit quaternions q (..., 4) scaled to the fraction t (..., or a scalar) of its
    angle about the same axis (the slerp from the identity to q; t = 0 the identity, t = 1 q itself)."""
    q = canonical(np.asarray(q, np.float64))
    s = np.sqrt((q[..., 1:] * q[..., 1:]).sum(-1, keepdims=True))
    half = np.arctan2(s, q[..., :1]) * np.asarray(t, np.float64)[..., None]
    axis = q[..., 1:] / np.maximum(s, 1e-12)
    return np.concatenate([np.cos(half), axis * np.sin(half)], -1)


def slerp(a, b, t):
    """The rotations the fraction t (scalar or (...)) of the way from unit quaternions a to b (..., 4), along the
    shorter arc: a (a^-1 b)^t (t = 0 a, t = 1 b or -b)."""
    a = np.asarray(a, np.float64)
    return normalize(multiply(a, power(multiply(conjugate(a), np.asarray(b, np.float64)), t)))


def yaw(angle):
    """Rotation about +Z by ``angle`` (...) -> (..., 4)."""
    h = 0.5 * np.asarray(angle)
    z = np.zeros_like(h)
    return np.stack([np.cos(h), z, z, np.sin(h)], -1)


def angle_between(a, b):
    """Geodesic angle (radians) between unit quaternions (..., 4)."""
    return 2.0 * np.arccos(np.minimum(np.abs((normalize(a) * normalize(b)).sum(-1)), 1.0))
