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
MIN_WIDTH = 0.5     # frames: narrower Gaussians underflow in the one-sided windows at a stream's ends (a singular fit)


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


class LagSmoother:
    """Fixed-lag smoothing of a stream of frames (T, ...): frame t is given out once frame t + ``lag`` is in
    (or at :meth:`flush`), as a local quadratic fit over frames t - lag .. t + lag, Gaussian-weighted (standard
    deviation ``width`` frames, by default lag / 2 + 1 / 2), taken at t. Unlike a causal filter it has no lag
    in its estimate (a quadratic trajectory passes unchanged), at
    the price of ``lag`` frames of latency; ``lag`` 0 passes frames through.

    Written here rather than taken from scipy (``savgol_filter``) because the extension runs on the numpy of
    a stock Blender, and because the stream needs the one-sided windows of its first and last frames."""

    def __init__(self, lag: int = 0, degree: int = 2, width: float | None = None):
        if lag < 0:
            raise ValueError(f"lag must be >= 0, got {lag}")
        if width is not None and not MIN_WIDTH <= width <= 100:
            raise ValueError(f"width must be from {MIN_WIDTH} to 100 frames, got {width}")
        self.lag, self.degree = int(lag), degree
        self.width = 0.5 * self.lag + 0.5 if width is None else float(width)
        self._coef: dict = {}
        self.shape: tuple | None = None     # of one frame, from the first push
        self.reset()

    def reset(self) -> None:
        self.buf: list = []      # the frames from index self.base on
        self.base = self.next = self.n = 0

    def coefficients(self, past: int, future: int) -> np.ndarray:
        """Weights (past + 1 + future,) of frames t - past .. t + future giving frame t."""
        key = (past, future)
        if key not in self._coef:
            tt = np.arange(-past, future + 1, dtype=np.float64)
            w = np.exp(-0.5 * (tt / self.width) ** 2)
            A = np.vander(tt, min(self.degree, past + future) + 1, increasing=True)
            # the intercept of the weighted least-squares fit: row 0 of (A^T W A)^-1 A^T W
            self._coef[key] = np.linalg.solve(A.T @ (w[:, None] * A), A.T * w)[0]
        return self._coef[key]

    def _emit(self, last: int) -> np.ndarray:
        """Frames self.next .. last - 1, each from the frames within lag of it that are in (frames with the
        same window shape, e.g. all of a long sequence's inner frames, in one product)."""
        ts = np.arange(self.next, last)
        out = np.empty((len(ts),) + self.shape, np.float32)
        if 0 < len(ts) <= 2:                                   # online: a frame at a time
            for i, t in enumerate(ts.tolist()):
                a, b = min(t, self.lag), min(self.lag, self.n - 1 - t)
                win = np.stack(self.buf[t - a - self.base:t + b + 1 - self.base])
                out[i] = np.tensordot(self.coefficients(a, b), win, axes=1)
        elif len(ts):
            held = np.stack(self.buf)                          # frames self.base .. self.base + len - 1
            past, future = np.minimum(ts, self.lag), np.minimum(self.lag, self.n - 1 - ts)
            for a, b in set(zip(past.tolist(), future.tolist())):
                sel = (past == a) & (future == b)
                idx = ts[sel, None] + np.arange(-a, b + 1)[None] - self.base
                out[sel] = np.tensordot(held[idx], self.coefficients(a, b), axes=([1], [0]))
        self.next = last
        drop = max(0, self.next - self.lag - self.base)   # frames no window will need again
        del self.buf[:drop]
        self.base += drop
        return out

    def push(self, frames: np.ndarray) -> np.ndarray:
        """Add frames (T, ...); returns the frames that are now final (T', ...), in order."""
        frames = np.asarray(frames, np.float32)
        self.shape = frames.shape[1:]
        if self.lag == 0:
            self.next = self.n = self.n + len(frames)
            return frames
        self.buf.extend(frames)
        self.n += len(frames)
        return self._emit(max(self.next, self.n - self.lag))

    def flush(self) -> np.ndarray:
        """The frames still held (their windows cut at the last frame in); the stream ends."""
        if self.shape is None:
            return np.empty((0,), np.float32)
        return self._emit(self.n)

    def run(self, frames: np.ndarray) -> np.ndarray:
        """A whole sequence (T, ...) -> (T, ...), from a fresh start."""
        self.reset()
        return np.concatenate([self.push(frames), self.flush()])
