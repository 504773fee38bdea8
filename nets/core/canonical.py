"""SKR's canonical frame of a point cloud, numpy (the torch twin is in ``nets.models.skr``).

The cloud is centred on its centroid, divided by its RMS radius and turned
about Z: ``x = Rz(-a) (p - c) / s`` and back ``p = c + s Rz(a) x``. Two
headings ``a`` (``kind``, an SKR config field):

- ``"whole"``: the principal horizontal axis of the whole cloud on X, the sign by
  the third moment across it. On posed scans this axis is a poor heading: a
  stride or a swung arm is longer than the shoulders are wide, and on the
  twenty validation cases it lay 49 degrees from the true left-right axis on
  average (median 53; ``docs/heading.md``, ``python -m nets.evaluation.heading``).
- ``"band"``: the principal horizontal axis of the shoulder band (the points
  between :data:`BAND` of the cloud's height: shoulders and upper arms, which
  a stride or a swinging forearm leaves alone) on X: 8 degrees from the true
  axis on average there (median 5). The sign: the lowest :data:`FEET` of the
  cloud (shins and feet, toes ahead of the centroid) when they lean clearly
  to one side (:data:`SIGN_MIN` of the RMS radius), else the third moment across
  the axis (T-poses, standing): the front ends up on the T-pose's side in 91 %
  of those posed scans (43 % for ``"whole"``) and in all T-pose samples of the validation targets.
"""
from __future__ import annotations

import numpy as np


BAND = (0.70, 0.85)    # the shoulder band, as fractions of the cloud's vertical extent from its lowest point
FEET = 0.25            # the lowest quarter of the cloud: shins and feet
SIGN_MIN = 0.01        # their mean lean across the axis (RMS radii, averaged over all points) that decides


def canonical_frame(points, kind: str = "whole"):
    """(B, N, 3) -> centre (B, 1, 3), scale (B, 1, 1), cos and sin (B, 1) of the heading angle.

    The sums over the points are matrix products (the runtime calls this on every scan, and numpy's
    reductions over a long axis of 3-vectors are several times slower)."""
    B, n = points.shape[:2]
    ones = np.full((1, n), 1.0 / n, points.dtype)
    c = ones @ points                                                  # (B, 1, 3) centroid
    x = points - c
    C = np.swapaxes(x, 1, 2) @ x / n                                   # (B, 3, 3) second moments
    s = np.sqrt(np.maximum(C[:, 0, 0] + C[:, 1, 1] + C[:, 2, 2], 1e-12))[:, None, None]
    if kind == "whole":
        a = 0.5 * np.arctan2(2 * C[:, 0, 1], C[:, 0, 0] - C[:, 1, 1])
        y = x[..., :2] @ np.stack([-np.sin(a), np.cos(a)], -1)[..., None].astype(x.dtype)   # (B, N, 1)
        a = np.where((ones @ (y * y * y)).reshape(B) < 0, a + np.pi, a)
        return c, s, np.cos(a)[:, None], np.sin(a)[:, None]
    if kind != "band":
        raise ValueError(f"canonical frame must be 'whole' or 'band', got {kind!r}")
    z = x[..., 2]
    lo, hi = z.min(1, keepdims=True), z.max(1, keepdims=True)
    u = (z - lo) / np.maximum(hi - lo, 1e-9)                           # (B, N) height fraction
    m = ((u > BAND[0]) & (u < BAND[1])).astype(points.dtype)
    m[m.sum(1) < 3] = 1                                                # too few points in the band: all of them
    k = m.sum(1, keepdims=True)                                        # (B, 1)
    xy = x[..., :2]
    cb = (m[:, None] @ xy)[:, 0] / k                                   # (B, 2) the band's centre
    d = xy - cb[:, None]
    md = d * m[..., None]
    Cb = np.swapaxes(md, 1, 2) @ d                                     # (B, 2, 2), scale irrelevant
    a = 0.5 * np.arctan2(2 * Cb[:, 0, 1], Cb[:, 0, 0] - Cb[:, 1, 1])
    y = (xy @ np.stack([-np.sin(a), np.cos(a)], -1)[..., None].astype(x.dtype))[..., 0] / s[:, :, 0]   # (B, N)
    feet = -((y * (u < FEET)).sum(1)) / n
    third = (y * y * y).sum(1) / n
    sign = np.where(np.abs(feet) > SIGN_MIN, feet, third)
    a = np.where(sign < 0, a + np.pi, a)
    return c, s, np.cos(a)[:, None], np.sin(a)[:, None]


def mirrored_frame(c, s, cos, sin):
    """The canonical frame of the clouds' mirror images x -> 2 c_x - x (about their centroids c), from their
    own frame, without the pass over the points: the centroid, the RMS radius and the heights are unchanged,
    the horizontal moments' cross term changes sign, so the axis angle a becomes -a; a point's coordinate
    across the axis, -x sin a + y cos a, is the same for the mirrored point under -a, so the sign rule
    (feet or third moment) decides the same, and the heading a (+ pi) becomes -a (- pi): cos kept, sin negated.
    Equal to :func:`canonical_frame` of the mirror images up to float rounding (``tests/test_runtime.py``)."""
    return c, s, cos, -sin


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
