"""SKR's canonical frame of a point cloud, numpy (the torch twin is in ``nets.models.skr``).

The cloud is centred on its centroid, divided by its RMS radius and turned
about Z so that its principal horizontal axis lies on X, the sign chosen by
the third moment across it: ``x = Rz(-a) (p - c) / s`` and back
``p = c + s Rz(a) x``.
"""
from __future__ import annotations

import numpy as np


def canonical_frame(points):
    """(B, N, 3) -> centre (B, 1, 3), scale (B, 1, 1), cos and sin (B, 1) of the heading angle.

    The sums over the points are matrix products (the runtime calls this on every scan, and numpy's
    reductions over a long axis of 3-vectors are several times slower)."""
    B, n = points.shape[:2]
    ones = np.full((1, n), 1.0 / n, points.dtype)
    c = ones @ points                                                  # (B, 1, 3) centroid
    x = points - c
    C = np.swapaxes(x, 1, 2) @ x / n                                   # (B, 3, 3) second moments
    s = np.sqrt(np.maximum(C[:, 0, 0] + C[:, 1, 1] + C[:, 2, 2], 1e-12))[:, None, None]
    a = 0.5 * np.arctan2(2 * C[:, 0, 1], C[:, 0, 0] - C[:, 1, 1])
    y = x[..., :2] @ np.stack([-np.sin(a), np.cos(a)], -1)[..., None].astype(x.dtype)   # (B, N, 1)
    a = np.where((ones @ (y * y * y)).reshape(B) < 0, a + np.pi, a)
    return c, s, np.cos(a)[:, None], np.sin(a)[:, None]


def canonical_maps(c, s, cos, sin):
    """The frame as two affine maps of row vectors: x = (p - c) @ to and p = x @ back + c."""
    z, o = np.zeros_like(cos), np.ones_like(cos)
    to = np.stack([np.concatenate([cos, -sin, z], -1), np.concatenate([sin, cos, z], -1),
                   np.concatenate([z, z, o], -1)], 1)                 # (B, 3, 3): Rz(-angle) as a right factor
    return to / s, np.swapaxes(to, 1, 2) * s


def to_canonical(points, c, s, cos, sin):
    return (points - c) @ canonical_maps(c, s, cos, sin)[0].astype(points.dtype)


def from_canonical(x, c, s, cos, sin):
    return x @ canonical_maps(c, s, cos, sin)[1].astype(x.dtype) + c
