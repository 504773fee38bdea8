"""A learned correction of the source joints from the scan points around each joint (numpy).

SKR reads a scan through one pooled feature and the source refiner
(:mod:`nets.runtime.source_refine`) from the joints alone, so neither looks
closely at the surface where a joint is: the limbs' ends (knees, ankles, feet,
wrists) are their worst joints, a few centimetres off from frame to frame.
:class:`PointRefiner` moves each joint by what a small PointNet reads off the
scan's points nearest to it:

- the scan subsampled to :attr:`PointRefiner.points` points (a fixed density, whatever the scanner gave),
  the :attr:`PointRefiner.k` nearest to each joint, measured from the joint in
  the skeleton's own frame (:func:`nets.runtime.source_refine.canonical`: the body's
  left-right axis on +X, divided by the joints' RMS distance from the pelvis);
- a shared point MLP (3 -> H1 -> H2, ReLU, the joint's own bias in the first
  layer), max-pooled over the k points;
- a head over the pooled feature, the joint's own bias and the whole skeleton
  (the 63 numbers the source refiner reads), ReLU, then the joint's move in that
  frame, turned and scaled back, at most :data:`LIMIT` of the skeleton's size.

The weights are fitted on fresh sequences read by the runtime (``python -m
nets.training.point_refiner``, torch), stored beside the networks as
``point_refiner.npz`` (arrays only) and tied to the SKR they were fitted for; a
weights folder without one keeps the joints as the source refiner gives them. It reads the source
refiner's joints, so it is tied to that refiner's file too (or to its absence): fitting the source refiner
again calls for fitting this one again.

A second refiner (``point_refiner_2.npz``, :data:`SECOND`, the same network) may follow the first: fitted on the
first one's joints (``python -m nets.training.point_refiner --stage 2``), it reads the same subsample around
the joints the first has moved, and is tied to the first one's file (its ``after``) as the first is to the
source refiner's.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from .networks import _max_relu
from .rest_refine import skr_key
from .source_refine import IN, canonical

LIMIT = 0.15        # no joint is moved by more than this share of the skeleton's size (RMS joint distance from the pelvis)
CHUNK = 8           # frames through the network at once (its activations, ~180 kB a frame, stay in the CPU cache: 8
                    # frames took 0.15 ms a frame against 0.30 in chunks of 64 on this 2-core machine)
POINT_SEED = 7919   # the refiner's subsample of scan t is drawn with seed t + POINT_SEED (SKR's with seed t)
FIRST, SECOND = "point_refiner.npz", "point_refiner_2.npz"      # the refiners' files in a weights folder


def source_key(source_file: Path | None) -> str:
    """The source refiner a point refiner was fitted after: the SHA-256 of its file, or "none"."""
    return "none" if source_file is None else skr_key(source_file)


def neighbourhoods(points: np.ndarray, joints: np.ndarray, k: int, nearest_first: bool = True) -> np.ndarray:
    """The k points (k, 3) of points (M, 3) nearest to each joint (22, 3), less the joint: (22, k, 3), nearest
    first (``nearest_first``; else in no order, which the network's max over them does not see); fewer than k
    points: all of them, then the nearest one repeated to k. Distances in float32, as one (22, 3) x (3, M)
    product, measured from the joints' mean (so that the precision does not depend on where the body is)."""
    c = np.asarray(joints, np.float64).mean(0)
    P = (np.asarray(points, np.float64) - c).astype(np.float32)
    J = (np.asarray(joints, np.float64) - c).astype(np.float32)
    d = (J * J).sum(1)[:, None] - 2 * (J @ P.T) + (P * P).sum(1)[None]       # (22, M)
    m = min(k, len(P))
    idx = np.argpartition(d, m - 1, axis=1)[:, :m] if m < len(P) else np.broadcast_to(np.arange(len(P)), d.shape)
    if nearest_first or m < k:
        idx = np.take_along_axis(idx, np.argsort(np.take_along_axis(d, idx, 1), 1), 1)
    if m < k:
        idx = np.concatenate([idx, np.repeat(idx[:, :1], k - m, 1)], 1)
    return P[idx] - J[:, None, :]


def inputs(points: list, joints: np.ndarray, k: int, nearest_first: bool = True
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frames' subsampled scans (T of (M_t, 3)) and joints (T, 22, 3) -> the refiner's inputs: the neighbourhoods
    in the skeleton's frame (T, 22, k, 3; :func:`neighbourhoods`), the skeletons (T, 63), and the turn R
    (T, 3, 3) and size (T, 1, 1) of :func:`nets.runtime.source_refine.canonical`."""
    x, R, size = canonical(joints)
    N = np.stack([neighbourhoods(p, j, k, nearest_first) for p, j in zip(points, joints)]) if len(points) else \
        np.empty((0, 22, k, 3))
    N = (N @ np.swapaxes(R, -1, -2)[:, None]) / size[:, None]        # each point turned (v R^T) and scaled
    return N, x, R, size


def network(w: dict, N: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The network of the arrays ``w`` (:class:`PointRefiner`'s) on :func:`inputs`' neighbourhoods N (T, 22, k, 3)
    and skeletons x (T, 63) -> each joint's move (T, 22, 3) in the skeleton's frame (float64), before
    :func:`limited`."""
    h = np.maximum(N.astype(np.float32) @ w["p0"] + w["e0"][:, None], 0)       # (T, 22, k, H1)
    h = _max_relu(h, w["p1"], w["c1"], axis=-2)                              # (T, 22, H2), pooled over the k points
    g = h @ w["h0"] + w["f0"] + (x.astype(np.float32) @ w["s0"])[:, None]       # (T, 22, H3)
    return (np.maximum(g, 0) @ w["h1"] + w["c2"]).astype(np.float64)


def limited(d: np.ndarray) -> np.ndarray:
    """Moves (..., 3) in the skeleton's frame, each shortened to at most :data:`LIMIT`."""
    return d * np.minimum(1.0, LIMIT / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12))


class PointRefiner:
    """``point_refiner.npz``: the point MLP's p0 (3, H1), e0 (22, H1) (each joint's bias), p1 (H1, H2), c1 (H2,);
    the head's h0 (H2, H3), f0 (22, H3) (each joint's bias), s0 (63, H3) (the skeleton), h1 (H3, 3), c2 (3,);
    ``k`` and ``points`` (neighbours and subsample size), ``skr`` (the :func:`skr_key` of the SKR whose joints
    it corrects) and ``source`` (:func:`source_key`: the source refiner it was fitted after); a second refiner
    also ``after`` (:func:`source_key` of the first one's file; a first one has none, or "none"). With
    ``skr_file`` given, a refiner fitted for other SKR weights is refused; with ``source_file`` (a path, or None
    for no source refiner), one fitted after another source refiner; with ``after_file`` (the first refiner's
    path, or None), one fitted after another first refiner."""

    SHAPES = {"p0": (3, "H1"), "e0": (22, "H1"), "p1": ("H1", "H2"), "c1": ("H2",), "h0": ("H2", "H3"),
              "f0": (22, "H3"), "s0": (IN, "H3"), "h1": ("H3", 3), "c2": (3,)}

    def __init__(self, path: Path, skr_file: Path | None = None, source_file=False, after_file=False):
        try:
            with np.load(path, allow_pickle=False) as d:
                arrays = {k: d[k] for k in d.files}
        except (OSError, EOFError, zipfile.BadZipFile, TypeError, ValueError) as e:    # not an .npz, cut short, pickles
            raise ValueError(f"{path}: not a readable point refiner ({type(e).__name__})") from None
        missing = [k for k in (*self.SHAPES, "k", "points", "skr", "source") if k not in arrays]
        if missing:
            raise ValueError(f"{path}: missing {', '.join(missing)}")
        sizes = {}
        for name, shape in self.SHAPES.items():
            a = arrays[name]
            if a.dtype.kind not in "fiu" or a.ndim != len(shape) or not np.isfinite(a).all():
                raise ValueError(f"{path}: {name} must be a finite numeric array of shape {shape}, got {a.shape}")
            for dim, want in zip(a.shape, shape):
                if isinstance(want, str):
                    want = sizes.setdefault(want, dim)
                if dim != want or dim < 1:
                    raise ValueError(f"{path}: {name} must have shape {shape} ({sizes}), got {a.shape}")
        self.w = {n: np.asarray(arrays[n], np.float32) for n in self.SHAPES}
        if any(arrays[n].ndim or arrays[n].dtype.kind not in "iu" for n in ("k", "points")):
            raise ValueError(f"{path}: k and points must be whole numbers")
        self.k, self.points = int(arrays["k"]), int(arrays["points"])
        if not (1 <= self.k <= 256 and 64 <= self.points <= 100_000 and self.k <= self.points):
            raise ValueError(f"{path}: k must be 1 to 256 and points 64 to 100000 (at least k), got {self.k}, {self.points}")
        self.skr = str(arrays["skr"])
        stage = " --stage 2" if Path(path).name == SECOND else ""
        if skr_file is not None and self.skr != skr_key(skr_file):
            raise ValueError(f"{Path(path).name} was fitted for other SKR weights: fit it again "
                             f"(python -m nets.training.point_refiner --weights <this folder>{stage} --write) or remove it")
        self.source = str(arrays["source"])
        if source_file is not False and self.source != source_key(source_file):
            raise ValueError(f"{Path(path).name} was fitted after another source refiner (or none): fit it again "
                             f"(python -m nets.training.point_refiner --weights <this folder>{stage} --write) or remove it")
        self.after = str(arrays["after"]) if "after" in arrays else "none"
        if after_file is not False and self.after != source_key(after_file):
            raise ValueError(f"{Path(path).name} was fitted after another first point refiner (or none): fit it "
                             "again (python -m nets.training.point_refiner --weights <this folder> --stage 2 --write) "
                             "or remove it")

    def __call__(self, points: list, joints: np.ndarray) -> np.ndarray:
        """The frames' subsampled scans (T of (M_t, 3)) and joints (T, 22, 3) -> the joints moved (T, 22, 3)
        float32."""
        J = np.asarray(joints, np.float64)
        out = np.empty(J.shape, np.float32)
        for a in range(0, len(J), CHUNK):       # a chunk at a time: the point MLP's activations are ~180 kB a frame
            b = min(a + CHUNK, len(J))
            N, x, R, size = inputs(points[a:b], J[a:b], self.k, nearest_first=False)
            d = limited(network(self.w, N, x))
            out[a:b] = J[a:b] + (d @ R) * size          # turned back: R^T d of each row d
        return out
