"""SKR's canonical frame of a point cloud, numpy (the torch twin is in ``nets.models.skr``).

The cloud is centred on its centroid, divided by its RMS radius and turned
about Z so that its principal horizontal axis lies on X, the sign chosen by
the third moment across it: ``x = Rz(-a) (p - c) / s`` and back
``p = c + s Rz(a) x``.
"""
from __future__ import annotations

import numpy as np


def canonical_frame(points):
    """(B, N, 3) -> centre (B, 1, 3), scale (B, 1, 1), cos and sin (B, 1) of the heading angle."""
    c = points.mean(axis=1, keepdims=True)
    x = points - c
    s = np.sqrt(np.maximum((x ** 2).sum(-1).mean(1), 1e-12))[:, None, None]
    cxx, cyy, cxy = (x[..., 0] ** 2).mean(1), (x[..., 1] ** 2).mean(1), (x[..., 0] * x[..., 1]).mean(1)
    a = 0.5 * np.arctan2(2 * cxy, cxx - cyy)
    y = -np.sin(a)[:, None] * x[..., 0] + np.cos(a)[:, None] * x[..., 1]
    a = np.where((y ** 3).mean(1) < 0, a + np.pi, a)
    return c, s, np.cos(a)[:, None], np.sin(a)[:, None]


def to_canonical(points, c, s, cos, sin):
    x = (points - c) / s
    return np.stack([cos * x[..., 0] + sin * x[..., 1], -sin * x[..., 0] + cos * x[..., 1], x[..., 2]], -1)


def from_canonical(x, c, s, cos, sin):
    p = np.stack([cos * x[..., 0] - sin * x[..., 1], sin * x[..., 0] + cos * x[..., 1], x[..., 2]], -1)
    return p * s + c
