"""A linear correction of SKR's reading of the T-pose target, from the T-pose's own shape (numpy).

SKR reads a target's T-pose well on average bodies and less well on bodies
unlike them: on the short, thin test body it read the legs 8 % long, and the
root rule's scale (SPEC 5) takes the target's leg length as it is read. A T-pose
shows more than SKR's one pooled feature keeps: how wide the body is at every
height (the crotch, the knees, the waist, the shoulders and the arms' span all
show in it). :class:`RestRefiner` adds to SKR's joints a ridge regression of
their error on

- SKR's own joints, and
- the body's width and depth profile: in 32 slices of its height, the 90th
  percentile of the points' distance from the pelvis across (x) and front to
  back (y), and the smallest distance across (the gap between the legs),

everything in units of the body's height, measured from the floor below the
pelvis in the frame that the SKR skeleton faces (so that a target turned about
the vertical is read the same). The regression is fitted on fresh Anny bodies
read by SKR as the runtime reads a target (``python -m nets.training.rest_refiner``);
it is stored beside the networks as ``rest_refiner.npz`` (arrays only), and a
weights folder without one keeps SKR's reading.
"""
from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path

import numpy as np

from ..core.skeleton import JOINT_NAMES

BINS = 32
FEATURES = 66 + 3 * BINS + 1
_LEFT_RIGHT = [(JOINT_NAMES.index(f"left_{p}"), JOINT_NAMES.index(f"right_{p}")) for p in ("hip", "shoulder")]


def facing_frame(joints: np.ndarray) -> np.ndarray:
    """The 2 x 2 rotation (horizontal coordinates) that turns a skeleton's right-to-left axis (hips and
    shoulders together) onto +x: the identity for a SPEC T-pose (its left is +x)."""
    d = sum(joints[a] - joints[b] for a, b in _LEFT_RIGHT)
    a = np.arctan2(d[1], d[0])
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, s], [-s, c]])


def tpose_features(cloud: np.ndarray, joints: np.ndarray):
    """cloud (N, 3) of a T-pose body and SKR's joints (22, 3) of it -> (features (FEATURES,), origin (3,),
    height, turn (2, 2)): joints and points measured from the origin (the pelvis's x, y; the cloud's lowest
    z), turned by ``turn`` (:func:`facing_frame`) and divided by the height (the cloud's vertical extent)."""
    cloud = np.asarray(cloud, np.float64)
    joints = np.asarray(joints, np.float64)
    z0 = cloud[:, 2].min()
    h = max(float(cloud[:, 2].max() - z0), 1e-6)
    o = np.array([joints[0, 0], joints[0, 1], z0])
    R = facing_frame(joints)

    def frame(p):
        p = p - o
        return np.concatenate([p[:, :2] @ R.T, p[:, 2:]], 1) / h
    c, j = frame(cloud), frame(joints)
    b = np.clip((c[:, 2] * BINS).astype(int), 0, BINS - 1)
    order = np.argsort(b, kind="stable")
    starts = np.searchsorted(b[order], np.arange(BINS + 1))
    prof = np.zeros((BINS, 3))
    for i in range(BINS):           # 32 slices: a loop over the slices, each a vectorised percentile
        s = c[order[starts[i]:starts[i + 1]]]
        if len(s):
            ax = np.abs(s[:, 0])
            prof[i] = np.percentile(ax, 90), np.percentile(np.abs(s[:, 1]), 90), ax.min()
    return np.concatenate([j.ravel(), prof.ravel(), [np.log(h)]]), o, h, R


def skr_key(skr_file: Path) -> str:
    """The SKR weights a refiner was fitted for: the SHA-256 of their file."""
    return hashlib.sha256(Path(skr_file).read_bytes()).hexdigest()


LIMIT = 0.1             # no joint is moved by more than this share of the body's height


def corrections(model: dict, x: np.ndarray, h: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The corrections (B, 22, 3) in metres, world frame, of bodies with features x (B, FEATURES), heights h
    (B,) and turns R (B, 2, 2) (:func:`tpose_features`), by the arrays of a refiner (mean, scale, weights,
    bias): in units of the height and in the facing frame, each joint's at most LIMIT."""
    d = (((x - model["mean"]) / model["scale"]) @ model["weights"] + model["bias"]).reshape(-1, 22, 3)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    d = d * np.minimum(1.0, LIMIT / np.maximum(n, 1e-12)) * np.asarray(h)[:, None, None]   # unlike any fitted on
    return np.concatenate([np.einsum("bji,bkj->bki", R, d[..., :2]), d[..., 2:]], -1)       # turned back (R^T)


class RestRefiner:
    """``rest_refiner.npz``: mean (FEATURES,), scale (FEATURES,), weights (FEATURES, 66), bias (66,) and skr
    (the :func:`skr_key` of the SKR it corrects); the correction of the joints, in units of the height and in
    the facing frame, is ((features - mean) / scale) @ weights + bias. With ``skr_file`` given, a refiner
    fitted for other SKR weights is refused (it would correct errors that SKR does not make)."""

    KEYS = ("mean", "scale", "weights", "bias", "skr", "points", "samples")
    LIMIT = LIMIT

    def __init__(self, path: Path, skr_file: Path | None = None, reading: tuple[int, int] | None = None):
        """``skr_file``: the SKR it must have been fitted for; ``reading``: (points, samples), the target
        reading it must have been fitted on (its features depend on the point count)."""
        try:
            with np.load(path, allow_pickle=False) as d:
                missing = [k for k in self.KEYS if k not in d.files]
                if missing:
                    raise ValueError(f"{path}: missing {', '.join(missing)}")
                self.mean, self.scale, self.weights, self.bias = (np.asarray(d[k], np.float64) for k in self.KEYS[:4])
                self.skr, self.reading = str(d["skr"]), (int(d["points"]), int(d["samples"]))
        except (OSError, EOFError, zipfile.BadZipFile, TypeError) as e:     # not an .npz, or cut short
            raise ValueError(f"{path}: not a readable refiner ({type(e).__name__})") from None
        refit = "fit it again (python -m nets.training.rest_refiner --write) or remove it"
        if skr_file is not None and self.skr != skr_key(skr_file):
            raise ValueError(f"rest_refiner.npz was fitted for other SKR weights: {refit}")
        if reading is not None and tuple(reading) != self.reading:
            raise ValueError(f"rest_refiner.npz was fitted on {self.reading[0]} x {self.reading[1]} target points, "
                             f"not {reading[0]} x {reading[1]}: {refit}")
        shapes = (self.mean.shape, self.scale.shape, self.weights.shape, self.bias.shape)
        if shapes != ((FEATURES,), (FEATURES,), (FEATURES, 66), (66,)) or not all(
                np.isfinite(a).all() for a in (self.mean, self.scale, self.weights, self.bias)) or (self.scale <= 0).any():
            raise ValueError(f"{path}: expected finite arrays of shapes ({FEATURES},), ({FEATURES},) with scale > 0, "
                             f"({FEATURES}, 66) and (66,), got {shapes}")

    def correction(self, cloud: np.ndarray, joints: np.ndarray) -> np.ndarray:
        """The correction (22, 3) in metres, world frame."""
        x, _, h, R = tpose_features(cloud, joints)
        return corrections(vars(self), x[None], np.array([h]), R[None])[0]

    def __call__(self, cloud: np.ndarray, joints: np.ndarray) -> np.ndarray:
        return (np.asarray(joints, np.float64) + self.correction(cloud, joints)).astype(np.float32)
