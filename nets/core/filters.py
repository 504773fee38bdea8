"""Online smoothing of the root trajectory (numpy, shared by both runtimes).

SKR reads each scan on its own, so the pelvis it finds jitters from frame to
frame; the root of SPEC 5's rule inherits that jitter. A causal alpha-beta
(constant-velocity) filter removes most of it without the lag of a plain
moving average. ALPHA and BETA were chosen on validation clips 03_01, 08_01
and 08_05 (training-range bodies): joint Acc 0.048 -> 0.014 m/frame^2 for
MPJPE 0.189 -> 0.192 m.
"""
from __future__ import annotations

import numpy as np

ALPHA, BETA = 0.3, 0.1


class RootFilter:
    """Feed positions (3,) (or any fixed shape, e.g. (22, 3) joints) one frame at a time; returns the
    filtered position."""

    def __init__(self, alpha: float = ALPHA, beta: float = BETA, clip: float = 0.0):
        """``clip`` > 0: each point's innovation (observation minus prediction) is shortened to at most this
        length (metres) first, so that a single wrong reading (a swapped limb) moves the estimate little."""
        self.alpha, self.beta, self.clip = alpha, beta, clip
        self.x = self.v = None

    def __call__(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, np.float64)
        if self.x is None:
            self.x, self.v = p.copy(), np.zeros_like(p)
        else:
            pred = self.x + self.v
            r = p - pred
            if self.clip > 0:
                n = np.linalg.norm(r, axis=-1, keepdims=True)
                r = r * np.minimum(1.0, self.clip / np.maximum(n, 1e-12))
            self.x = pred + self.alpha * r
            self.v = self.v + self.beta * r
        return self.x.copy()

    def run(self, ps: np.ndarray) -> np.ndarray:
        """(T, ...) -> (T, ...), continuing the filter's state."""
        return np.stack([self(p) for p in ps]).astype(np.float32)
