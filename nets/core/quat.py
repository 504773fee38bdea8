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
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), eps)


def canonical(q):
    """The representative of +-q with w >= 0."""
    return np.where(q[..., :1] < 0, -q, q)


def cross(a, b):
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], -1)


def apply(q, v):
    """Rotate vectors v (..., 3) by q (..., 4)."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def to_matrix(q):
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).reshape(q.shape[:-1] + (3, 3))


def from_matrix(m):
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) with w >= 0 (Shepperd's method)."""
    m = np.asarray(m, np.float64)
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = np.stack([
        np.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
        np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                  m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                  1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], m[..., 1, 2] + m[..., 2, 1]], -1),
        np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                  1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1)], -2)       # (..., 4, 4)
    diag = np.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = np.take_along_axis(cands, diag.argmax(-1)[..., None, None].repeat(4, -1), -2)[..., 0, :]
    return canonical(normalize(best)).astype(np.float32)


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


def yaw(angle):
    """Rotation about +Z by ``angle`` (...) -> (..., 4)."""
    h = 0.5 * np.asarray(angle)
    z = np.zeros_like(h)
    return np.stack([np.cos(h), z, z, np.sin(h)], -1)


def angle_between(a, b):
    """Geodesic angle (radians) between unit quaternions (..., 4)."""
    return 2.0 * np.arccos(np.minimum(np.abs((normalize(a) * normalize(b)).sum(-1)), 1.0))
