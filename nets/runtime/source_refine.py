"""A learned correction of SKR's source joints, frame by frame, from the joints themselves (numpy).

SKR reads every scan on its own, and part of what it gets wrong is the same from
one frame to the next (a regression pulls the ends of the limbs toward the body
and a pose toward the poses it saw most; the knees, ankles, feet and wrists are
its worst joints). :class:`SourceRefiner` moves each joint by what a small MLP
reads off the whole skeleton, in the skeleton's own frame:

- the joints measured from the pelvis, turned so that the body's left-right axis
  (hips and shoulders, :func:`nets.core.ik.heading`) is +X, and divided by their
  RMS distance from the pelvis;
- two hidden layers with ReLU, then the 21 non-pelvis joints' corrections in that
  frame, turned and scaled back.

A temporal refiner (``window`` in the file) also reads the joints of some earlier frames (say 1, 2, 4 and 8
before), each skeleton's 22 joints less the frame's own, in the frame's own turn and units: how the body moves,
which a frame alone does not show (the lag smoother rounds a swing's turning points off, and SKR's errors
depend on the motion too). The frames are already out of the lag smoother, so this adds no latency; the
refiner keeps the last frames it was given and is reset with the runtime.

So the correction turns with the body about the vertical, moves with it and grows
with its size (no heading, no unit in it); the pelvis itself is left where it is.
Each joint is moved at most :data:`LIMIT` of the pelvis's height above the lowest
joint. A linear map (one matrix for x and y, one for z) was the first refiner:
on fresh sequences of held-out clips the MLP took 14 % off the joints' error
where the map took 2 % (``docs/source_refiner.md``). The weights are fitted on
fresh sequences read by the runtime (``python -m nets.training.source_refiner``,
torch), stored beside the networks as ``source_refiner.npz`` (arrays only) and
tied to the SKR they were fitted for; a weights folder without one keeps SKR's
joints.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from ..core.ik import heading
from .rest_refine import skr_key

LIMIT = 0.15        # no joint is moved by more than this share of the frame's pelvis height above its lowest joint
                    # (a body lying on the floor is hardly corrected: the fit saw standing, walking bodies)
LAYERS = 3          # (63, H0), (H0, H1), (H1, 63): the MLP's linear layers, ReLU between them (H0 = H1 = 512 shipped)
IN = 63             # the 21 non-pelvis joints, x y z


def canonical(joints: np.ndarray, past: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Source joints (..., 22, 3) -> the MLP's input (..., 63 + 66 k), the turn R (..., 3, 3) that puts the body's
    left-right axis on +X, and the size (..., 1, 1) (RMS joint distance from the pelvis). With ``past`` (k, ..., 22,
    3), the same frames' joints some frames before (a temporal refiner's :data:`SourceRefiner.window`), each of
    those skeletons' 22 joints less the frame's own, in the frame's own turn and units, follow the 63."""
    J = np.asarray(joints, np.float64)
    rel = J - J[..., :1, :]
    h = heading(J)
    c, s = np.cos(h), np.sin(h)
    R = np.zeros(h.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, s, -s, c, 1.0   # a turn by -h
    size = np.maximum(np.sqrt((rel ** 2).sum(-1).mean(-1)), 1e-6)[..., None, None]
    Rt = np.swapaxes(R, -1, -2)                 # the turn of row vectors: v R^T (a matmul: einsum is slower here)
    x = (rel @ Rt) / size
    x = x[..., 1:, :].reshape(x.shape[:-2] + (IN,))
    if past is None or not len(past):
        return x, R, size
    d = ((np.asarray(past, np.float64) - J) @ Rt) / size           # (k, ..., 22, 3)
    d = np.moveaxis(d, 0, -3).reshape(x.shape[:-1] + (len(past) * 66,))
    return np.concatenate([x, d], -1), R, size


def past_frames(seq: np.ndarray, window, start: int = 0) -> np.ndarray:
    """The joints ``window`` frames before each of the frames seq[start:] (seq (T, 22, 3), in time order, its first
    frame the first of the sequence or far enough back): (k, T - start, 22, 3); before the sequence's first
    frame, the first frame (so a still body reads as still from the start)."""
    t = np.arange(start, len(seq))
    return np.stack([seq[np.maximum(t - int(w), 0)] for w in window]) if len(window) else np.empty((0,) + seq[start:].shape)


def mlp(layers: list, x: np.ndarray) -> np.ndarray:
    """x (..., 63) through the (weight (in, out), bias (out,)) layers, ReLU between them."""
    for i, (w, b) in enumerate(layers):
        x = x @ w + b
        if i < len(layers) - 1:
            x = np.maximum(x, 0)
    return x


def correct(layers: list, joints: np.ndarray, past: np.ndarray | None = None) -> np.ndarray:
    """Source joints (..., 22, 3) -> the corrections (..., 22, 3) of the MLP ``layers`` (the pelvis's zero),
    each at most LIMIT times the pelvis's height above the lowest joint; ``past`` as :func:`canonical` has it."""
    J = np.asarray(joints, np.float64)
    return _correction(layers, *canonical(J, past), _room(J))


def _room(J: np.ndarray) -> np.ndarray:
    """LIMIT times the pelvis's height above the lowest joint (..., 1, 1): how far a joint may be moved."""
    return LIMIT * np.maximum(J[..., :1, 2:] - J[..., :, 2:].min(-2, keepdims=True), 1e-3)


def _correction(layers: list, x, R, size, room) -> np.ndarray:
    """:func:`correct` from the MLP's input x, the turn R and the size (:func:`canonical`) and :func:`_room`."""
    d = mlp(layers, x.astype(layers[0][0].dtype, copy=False)).reshape(x.shape[:-1] + (21, 3)) * size
    d = d @ R                                                       # turned back: R^T d of each row d
    d = np.concatenate([np.zeros_like(d[..., :1, :]), d], -2)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    return d * np.minimum(1.0, room / np.maximum(n, 1e-12))


class SourceRefiner:
    """``source_refiner.npz``: w0, b0, w1, b1, w2, b2 (the MLP's layers, (63 + 66 k, H0), (H0, H1), (H1, 63)), skr
    (the :func:`skr_key` of the SKR whose joints it corrects) and, for a temporal refiner, ``window``: the k frame
    offsets (>= 1) of the earlier frames it reads beside each frame (:func:`canonical`); without it, k = 0 and
    each frame is corrected from itself alone. A file may hold more MLPs fitted for the same SKR, the n-th
    under the same names prefixed ``m{n}_`` (n = 1, 2, ...; ``python -m nets.training.source_refiner --join``):
    the correction is then the mean of theirs. A temporal refiner keeps the last frames it was given, so it is
    called on a sequence's frames in order, and :meth:`reset` starts a new sequence. With ``skr_file`` given, a
    refiner fitted for other SKR weights is refused."""

    KEYS = tuple(f"{k}{i}" for i in range(LAYERS) for k in "wb") + ("skr",)

    def __init__(self, path: Path, skr_file: Path | None = None):
        try:
            with np.load(path, allow_pickle=False) as d:
                arrays = {k: d[k] for k in d.files}
        except (OSError, EOFError, zipfile.BadZipFile, TypeError, ValueError) as e:    # not an .npz, cut short, pickles
            raise ValueError(f"{path}: not a readable source refiner ({type(e).__name__})") from None
        missing = [k for k in self.KEYS if k not in arrays]
        if missing:
            raise ValueError(f"{path}: missing {', '.join(missing)} (a source refiner of an older format: fit it "
                             "again, python -m nets.training.source_refiner --weights <this folder> --write)")
        self.members = [self._member(path, arrays, "")]
        while f"m{len(self.members)}_w0" in arrays:
            self.members.append(self._member(path, arrays, f"m{len(self.members)}_"))
        names = [f"{k}{i}" for i in range(LAYERS) for k in "wb"] + ["window"]
        known = {"skr"} | {(f"m{n}_" if n else "") + k for n in range(len(self.members)) for k in names}
        stray = sorted(set(arrays) - known)
        if stray:       # a member numbered out of turn, or a part of one whose layers are not all there
            raise ValueError(f"{path}: {', '.join(stray)} belong to no source refiner MLP of the file (its MLPs: "
                             f"the unprefixed one and m1_ to m{len(self.members) - 1}_, numbered without a gap)")
        self.layers, self.window = self.members[0]
        self.keep = max([max(w) for _, w in self.members if w], default=0)    # earlier frames kept
        # the earlier frames any member reads, and each member's columns of canonical()'s input over them (None:
        # all of it)
        self.frames = tuple(sorted({o for _, w in self.members for o in w}))
        self.columns = [(layers, self._columns(w)) for layers, w in self.members]
        self.skr = str(arrays["skr"])
        if skr_file is not None and self.skr != skr_key(skr_file):
            raise ValueError("source_refiner.npz was fitted for other SKR weights: fit it again "
                             "(python -m nets.training.source_refiner --weights <this folder> --write) or remove it")
        self.reset()

    def _columns(self, window: tuple):
        """A member's columns of :func:`canonical`'s input over :attr:`frames`: None (all), a slice or indices."""
        if window == self.frames:
            return None
        cols = np.concatenate([np.arange(IN)] + [IN + 66 * self.frames.index(o) + np.arange(66) for o in window])
        return slice(0, len(cols)) if (cols == np.arange(len(cols))).all() else cols

    @staticmethod
    def _member(path: Path, arrays: dict, prefix: str) -> tuple[list, tuple]:
        """One MLP's layers and window, the arrays named ``prefix`` + w0 ... b2 and window, checked."""
        missing = [f"{prefix}{k}{i}" for i in range(LAYERS) for k in "wb" if f"{prefix}{k}{i}" not in arrays]
        if missing:
            raise ValueError(f"{path}: missing {', '.join(missing)}")
        window = np.asarray(arrays.get(f"{prefix}window", np.zeros(0, np.int64)))
        if window.ndim != 1 or window.dtype.kind not in "iu" or (window < 1).any() or (window > 1000).any():
            raise ValueError(f"{path}: {prefix}window must be a list of frame offsets from 1 to 1000, got {window!r}")
        window = tuple(int(w) for w in window)
        try:
            # float32, as fitted (torch): the MLP's products read half the memory (a scratch timing, not
            # recorded: 0.2 ms a frame and member in float64)
            layers = [(np.asarray(arrays[f"{prefix}w{i}"], np.float32), np.asarray(arrays[f"{prefix}b{i}"], np.float32))
                      for i in range(LAYERS)]
        except (TypeError, ValueError):
            raise ValueError(f"{path}: the layers must be numeric arrays") from None
        width = IN + 66 * len(window)
        for i, (w, b) in enumerate(layers):
            out = IN if i == LAYERS - 1 else (w.shape[1] if w.ndim == 2 else -1)
            if w.shape != (width, out) or b.shape != (out,) or out < 1:
                raise ValueError(f"{path}: layer {prefix}{i} must be a ({width}, {out if i == LAYERS - 1 else 'H'}) "
                                 f"weight and its bias, got {w.shape} and {b.shape}")
            if not (np.isfinite(w).all() and np.isfinite(b).all()):
                raise ValueError(f"{path}: layer {prefix}{i} must be finite")
            width = out
        return layers, window

    def reset(self) -> None:
        """Start a new sequence (a temporal refiner forgets the frames it kept)."""
        self.history = np.empty((0, 22, 3), np.float64)

    def __call__(self, joints: np.ndarray) -> np.ndarray:
        """(T, 22, 3), the sequence's next T frames -> (T, 22, 3) float32, corrected. The members' inputs are one
        :func:`canonical` over all their windows' frames, each member reading its own columns of it."""
        J = np.asarray(joints, np.float64)
        seq = np.concatenate([self.history, J]) if self.keep else J
        x, R, size = canonical(J, past_frames(seq, self.frames, len(seq) - len(J)) if self.frames else None)
        room = _room(J)
        d = sum(_correction(layers, x if cols is None else x[..., cols], R, size, room) for layers, cols in self.columns)
        if self.keep:
            self.history = seq[-self.keep:]
        return (J + d / len(self.members)).astype(np.float32)
