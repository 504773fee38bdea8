"""A linear correction of SKR's source joints, frame by frame, from the joints themselves (numpy).

SKR reads every scan on its own, and part of what it gets wrong is the same from
one frame to the next (a regression pulls the ends of the limbs toward the body,
and the knees, ankles, feet and wrists are its worst joints). :class:`SourceRefiner`
adds to each joint i, measured from the pelvis (rel_k = J_k - J_pelvis),

    d_i = sum_k H_ik rel_k   horizontally (x and y alike),   d_i,z = sum_k Z_ik rel_k,z

so that the correction turns with the body about the vertical, moves with it and
grows with its size (no heading, no unit, no bias: a bone pulled short is a
multiple of the bone); the pelvis itself is left where it is. Each joint is
moved at most :data:`LIMIT` of the pelvis's height above the lowest joint. The
two (22, 22) matrices are a ridge regression fitted on fresh sequences read by
the runtime (``python -m nets.training.source_refiner``), stored beside the
networks as ``source_refiner.npz`` (arrays only) and tied to the SKR they were
fitted for; a weights folder without one keeps SKR's joints.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from .rest_refine import skr_key

LIMIT = 0.15        # no joint is moved by more than this share of the frame's pelvis height above its lowest joint
                    # (a body lying on the floor is hardly corrected: the fit saw standing, walking bodies)


def correct(H: np.ndarray, Z: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Source joints (..., 22, 3) -> the corrections (..., 22, 3) of the matrices H, Z (22, 22)."""
    J = np.asarray(joints, np.float64)
    rel = J - J[..., :1, :]
    d = np.concatenate([np.einsum("ik,...kc->...ic", H, rel[..., :2]), np.einsum("ik,...kc->...ic", Z, rel[..., 2:])], -1)
    size = np.maximum(-rel[..., 2:].min(-2, keepdims=True), 1e-3)     # the pelvis's height above the lowest joint
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    return d * np.minimum(1.0, LIMIT * size / np.maximum(n, 1e-12))


class SourceRefiner:
    """``source_refiner.npz``: horizontal (22, 22), vertical (22, 22) and skr (the :func:`skr_key` of the SKR
    whose joints it corrects). With ``skr_file`` given, a refiner fitted for other SKR weights is refused."""

    KEYS = ("horizontal", "vertical", "skr")

    def __init__(self, path: Path, skr_file: Path | None = None):
        try:
            with np.load(path, allow_pickle=False) as d:
                arrays = {k: d[k] for k in self.KEYS if k in d.files}
        except (OSError, EOFError, zipfile.BadZipFile, TypeError, ValueError) as e:    # not an .npz, cut short, pickles
            raise ValueError(f"{path}: not a readable source refiner ({type(e).__name__})") from None
        missing = [k for k in self.KEYS if k not in arrays]
        if missing:
            raise ValueError(f"{path}: missing {', '.join(missing)}")
        try:
            self.H, self.Z = (np.asarray(arrays[k], np.float64) for k in self.KEYS[:2])
        except (TypeError, ValueError):
            raise ValueError(f"{path}: horizontal and vertical must be numeric arrays") from None
        self.skr = str(arrays["skr"])
        if skr_file is not None and self.skr != skr_key(skr_file):
            raise ValueError("source_refiner.npz was fitted for other SKR weights: fit it again "
                             "(python -m nets.training.source_refiner --weights <this folder> --write) or remove it")
        for name, m in (("horizontal", self.H), ("vertical", self.Z)):
            if m.shape != (22, 22):
                raise ValueError(f"{path}: {name} must be a (22, 22) array, got shape {m.shape}")
            if not np.isfinite(m).all():
                raise ValueError(f"{path}: {name} must be finite")
        if np.abs(self.H[0]).max() > 0 or np.abs(self.Z[0]).max() > 0:
            raise ValueError(f"{path}: the pelvis's rows must be zero (the pelvis is not moved)")

    def __call__(self, joints: np.ndarray) -> np.ndarray:
        """(T, 22, 3) -> (T, 22, 3) float32, corrected."""
        J = np.asarray(joints, np.float64)
        return (J + correct(self.H, self.Z, J)).astype(np.float32)
