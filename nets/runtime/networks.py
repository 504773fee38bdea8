"""The three networks' forward passes in numpy (inference only), from the torch models' weights.

Each class is rebuilt from the config stored with its weights and reads the
torch module's ``state_dict`` keys; every key must be used, so the two cannot
drift apart silently (``tests/test_runtime.py`` checks they agree).
Shapes: B frames/batch, N points, V vertices, H hidden.
"""
from __future__ import annotations

import numpy as np

from ..core import quat
from ..core.canonical import canonical_frame, canonical_maps
from ..core.ik import analytic_rotations, heading
from .weights import Params


def _relu(x):
    return np.maximum(x, 0, out=x)


def _lin(P, prefix, x):
    w = P[f"{prefix}.weight"]
    w = w.reshape(w.shape[0], -1)            # conv1d (out, in, 1) == linear
    return x @ w.T + P[f"{prefix}.bias"]


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def _wt(P, prefix):
    """A layer's weight as a contiguous (in, out) matrix and its bias."""
    w = P[f"{prefix}.weight"]
    return np.ascontiguousarray(w.reshape(w.shape[0], -1).T), P[f"{prefix}.bias"]


def _dense_relu(x, wt, b):
    """relu(x @ wt + b), with the sum and the relu done in place (one new array a layer)."""
    y = x @ wt
    y += b
    return np.maximum(y, 0, out=y)


def _max_relu(x, wt, b, axis: int = 1):
    """The last per-point layer and the max-pool over the points (``axis``) at once: max_n relu(x_n W + b)
    equals relu(max_n (x_n W) + b) (b is the same for every point and relu is monotone), so the bias and the
    relu are applied to the pooled feature only (SKR's (B, C); the point refiners' (T, 22, C))."""
    y = (x @ wt).max(axis=axis)
    y += b
    return np.maximum(y, 0, out=y)


# SKR reads a batch at most this many points at a time (whole clouds): a batch's per-point features (N x 256
# floats at the widest layer) then stay in the CPU's cache. On this 2-core machine (1 MiB of L2 a core) 64 clouds
# of 512 points took 1.78 ms a cloud in one pass and 0.98 ms four clouds at a time (a scratch timing, not recorded;
# docs/benchmark_interleaved.md compares whole sequences both ways).
SUB_POINTS = 2048


class SKR:
    """PointNet skeleton regressor (``nets.models.skr.SKR``): (B, N, 3) -> (B, 22, 3).

    The same function as the torch model, computed in fewer passes over the points (measured in
    ``docs/benchmark.md``; equal to it within float32 rounding, ``tests/test_runtime.py``): the last layer
    before each max-pool takes its bias and relu after the pool; with the ``votes`` head, a joint's offset
    is linear in the per-point feature h, so sum_n w_nj (h_n Wo_j + bo_j) = (sum_n w_nj h_n) Wo_j + bo_j
    (the weights sum to 1) is taken on the 22 pooled features rather than on every point, and the
    scores' bias is dropped (a softmax over the points is unchanged by a constant per joint)."""

    def __init__(self, P: Params, cfg: dict):
        self.head = cfg.get("head", "global")
        self.frame = cfg.get("frame", "whole")
        self.tnets = {t: ([_wt(P, f"{t}.conv.{i}") for i in (0, 2, 4)], [_wt(P, f"{t}.fc.{i}") for i in (0, 2, 4)])
                      for t in ("stn", "fstn")}
        self.conv1, self.conv20, self.conv22 = _wt(P, "conv1.0"), _wt(P, "conv2.0"), _wt(P, "conv2.2")
        if self.head == "global":
            self.fc = [_wt(P, f"head.{i}") for i in (0, 2, 5)]
        else:   # split the first vote layer by its three inputs, and the second into scores and offsets
            W = P["vote.0.weight"]
            c1, c2 = cfg["conv1"], cfg["conv2"]
            self.wl, self.wm, self.wg = (np.ascontiguousarray(W[:, a:b].T) for a, b in
                                         ((0, c1), (c1, c1 + c2), (c1 + c2, W.shape[1])))
            self.bv = P["vote.0.bias"]
            W2, b2 = P["vote.2.weight"].reshape(22, 4, -1), P["vote.2.bias"].reshape(22, 4)
            self.ws = np.ascontiguousarray(W2[:, 0].T)          # (H, 22) per-point scores
            self.wo = np.ascontiguousarray(W2[:, 1:])           # (22, 3, H) offsets, applied after pooling
            self.bo = b2[:, 1:].copy()                          # (22, 3)
            P["vote.2.weight"], P["vote.2.bias"]                # both read (the scores' bias has no effect)
        self(np.zeros((1, 8, 3), np.float32) + np.arange(8, dtype=np.float32)[None, :, None] * [1, 2, 3])
        P.check_all_used("SKR")

    def _tnet(self, name, x):                    # x (B, N, k) -> (B, k, k)
        convs, fcs = self.tnets[name]
        k = x.shape[-1]
        for wt, b in convs[:-1]:
            x = _dense_relu(x, wt, b)
        f = _max_relu(x, *convs[-1])
        f = _dense_relu(f, *fcs[0])
        f = _dense_relu(f, *fcs[1])
        return (f @ fcs[2][0] + fcs[2][1]).reshape(-1, k, k) + np.eye(k, dtype=np.float32)

    def canonical_frame(self, points: np.ndarray):
        """The canonical frame SKR reads ``points`` (B, N, 3) in (``nets.core.canonical``)."""
        return canonical_frame(np.asarray(points, np.float32), self.frame)

    def __call__(self, points: np.ndarray, flip: bool = False, frame=None) -> np.ndarray:
        """(B, N, 3) -> (B, 22, 3). ``flip``: read the cloud turned half a turn in its canonical frame (the
        other front/back hypothesis; the output is mapped back to the same world). ``frame``: that frame,
        if the caller has it already (:meth:`canonical_frame`; a cloud read both ways round needs it once).
        A batch of more than :data:`SUB_POINTS` points is read a few whole clouds at a time (:meth:`_read`)."""
        points = np.asarray(points, np.float32)
        frame = self.canonical_frame(points) if frame is None else frame
        step = max(1, SUB_POINTS // max(points.shape[1], 1))
        if len(points) <= step:
            return self._read(points, flip, frame)
        return np.concatenate([self._read(points[a:a + step], flip, tuple(f[a:a + step] for f in frame))
                               for a in range(0, len(points), step)])

    def _read(self, points: np.ndarray, flip: bool, frame: tuple) -> np.ndarray:
        """:meth:`__call__` on a batch small enough for its per-point features to stay in the CPU's cache."""
        c, s, cos, sin = frame
        to, back = canonical_maps(c, s, -cos, -sin) if flip else canonical_maps(c, s, cos, sin)
        x = (points - c) @ to.astype(np.float32)
        x = x @ self._tnet("stn", x).transpose(0, 2, 1)
        local = _dense_relu(x, *self.conv1)
        T2t = self._tnet("fstn", local).transpose(0, 2, 1)      # local @ T2t is the transformed feature
        # the feature transform folded into the layers that read the transformed feature
        mid = _dense_relu(local, T2t @ self.conv20[0], self.conv20[1])
        g = _max_relu(mid, *self.conv22)
        if self.head == "global":
            f = _dense_relu(g, *self.fc[0])
            f = _dense_relu(f, *self.fc[1])
            joints = (f @ self.fc[2][0] + self.fc[2][1]).reshape(-1, 22, 3)
            return (joints @ back + c).astype(np.float32)
        h = local @ (T2t @ self.wl)
        h += mid @ self.wm
        h += (g @ self.wg + self.bv)[:, None]
        np.maximum(h, 0, out=h)
        scores = h @ self.ws                                                   # (B, N, 22)
        scores -= scores.max(1, keepdims=True)
        w = np.exp(scores, out=scores)
        w /= w.sum(1, keepdims=True)                                           # softmax over the points
        wt = w.transpose(0, 2, 1)                                              # (B, 22, N)
        joints = wt @ x + np.einsum("bjh,jch->bjc", wt @ h, self.wo) + self.bo
        return (joints @ back + c).astype(np.float32)


class GRU:
    """torch.nn.GRU (batch_first, gates r, z, n), inference only."""

    def __init__(self, P: Params, prefix: str, layers: int):
        self.w = [(P[f"{prefix}.weight_ih_l{i}"], P[f"{prefix}.weight_hh_l{i}"].T.copy(), P[f"{prefix}.bias_ih_l{i}"],
                   P[f"{prefix}.bias_hh_l{i}"]) for i in range(layers)]
        self.hidden = self.w[0][1].shape[0]

    def __call__(self, x: np.ndarray, h: np.ndarray | None):
        """x (B, T, I), h (L, B, H) or None -> output (B, T, H), h (L, B, H)."""
        B, T = x.shape[:2]
        H = self.hidden
        h = np.zeros((len(self.w), B, H), np.float32) if h is None else h.copy()
        for l, (wi, whT, bi, bh) in enumerate(self.w):
            gi = x @ wi.T + bi                    # all input gates of the layer at once (B, T, 3H)
            outs = np.empty((B, T, H), np.float32)
            hl = h[l]
            for t in range(T):
                gh = hl @ whT + bh
                rz = _sigmoid(gi[:, t, :2 * H] + gh[:, :2 * H])      # both gates in one pass (this runs per frame)
                r, z = rz[:, :H], rz[:, H:]
                n = np.tanh(gi[:, t, 2 * H:] + r * gh[:, 2 * H:])
                hl = (1 - z) * n + z * hl
                outs[:, t] = hl
            h[l] = hl
            x = outs
        return x, h


def source_features(joints, prev_joints, height, rest_joints):
    """numpy twin of ``nets.models.smrm.source_features`` -> features (B, T, 159), analytic rotations.

    The heading is removed with a 2 x 2 rotation of the horizontal coordinates and the pelvis quaternion
    turned by the closed form of a product with a yaw quaternion (this runs every frame online)."""
    allj = np.concatenate([prev_joints[:, None], joints], 1)
    psi = heading(allj)
    c, s = np.cos(-psi[:, 1:]), np.sin(-psi[:, 1:])                   # yaw(-psi) of each frame (B, T)
    root = allj[:, :, 0]
    h = np.asarray(height, np.float32)                 # (B,) or, online with a running estimate, (B, T)
    h = (h[:, None] if h.ndim == 1 else h)[..., None]  # (B, T, 1)

    def turn(v):                                       # v (B, T, ..., 3) turned by yaw(-psi)
        cc, ss = (c, s) if v.ndim == 3 else (c[..., None], s[..., None])
        return np.stack([cc * v[..., 0] - ss * v[..., 1], ss * v[..., 0] + cc * v[..., 1], v[..., 2]], -1)
    rel = turn(joints - root[:, 1:, None]) / h[..., None]
    vel = turn(root[:, 1:] - root[:, :-1]) / h
    dpsi = np.remainder(psi[:, 1:] - psi[:, :-1] + np.pi, 2 * np.pi) - np.pi
    qa = analytic_rotations(joints, rest_joints[:, None])
    w, x, y, z = (qa[:, :, 0, i] for i in range(4))
    ch, sh = np.cos(-0.5 * psi[:, 1:]), np.sin(-0.5 * psi[:, 1:])     # yaw quaternion (ch, 0, 0, sh) * qa0
    qa0 = quat.canonical(np.stack([ch * w - sh * z, ch * x - sh * y, ch * y + sh * x, ch * z + sh * w], -1))
    B, T = joints.shape[:2]
    feats = np.concatenate([rel.reshape(B, T, 66), vel, 10 * dpsi[..., None], root[:, 1:, 2:] / h,
                            qa0, qa[:, :, 1:].reshape(B, T, 84)], -1)
    return feats.astype(np.float32), qa


class SMRM:
    """GRU retargeter (``nets.models.smrm.SMRM``); same arguments and results, numpy arrays."""

    def __init__(self, P: Params, cfg: dict):
        self.enc = GRU(P, "encoder", cfg["layers"])
        self.dec = GRU(P, "decoder", cfg["layers"])
        self.qw, self.qb = P["quat_head.weight"].T.copy(), P["quat_head.bias"]
        self.rw, self.rb = P["root_head.weight"].T.copy(), P["root_head.bias"]
        P.check_all_used("SMRM")

    def __call__(self, joints, prev_joints, source_height, rest_joints, state=None):
        B, T = joints.shape[:2]
        feats, qa = source_features(joints, prev_joints, source_height, rest_joints)
        tgt = ((rest_joints - rest_joints[:, :1]) / np.maximum(rest_joints[:, :1, 2:3], 1e-3)).reshape(B, 66)
        h_enc, h_dec = state if state is not None else (None, None)
        enc, h_enc = self.enc(feats, h_enc)
        dec_in = np.concatenate([enc, np.broadcast_to(tgt[:, None], (B, T, 66))], -1).astype(np.float32)
        dec, h_dec = self.dec(dec_in, h_dec)
        dq = quat.normalize((dec @ self.qw + self.qb).reshape(B, T, 22, 4))
        q = quat.normalize(quat.multiply(qa, dq))
        return q.astype(np.float32), dec @ self.rw + self.rb, (h_enc, h_dec)


class SKIN:
    """Skinning predictor (``nets.models.skin.SKIN``): (B, V, 3), (B, 22, 3) -> (B, V, 22) softmax weights."""

    def __init__(self, P: Params, cfg: dict | None = None):
        self.P = P
        self(np.zeros((1, 2, 3), np.float32), np.ones((1, 22, 3), np.float32))
        P.check_all_used("SKIN")

    def __call__(self, points, rest_joints):
        size = np.maximum(rest_joints[:, :1, 2:3], 1e-3)
        d2 = (points ** 2).sum(-1)[..., None] - 2 * points @ rest_joints.transpose(0, 2, 1) + \
            (rest_joints ** 2).sum(-1)[:, None]
        d = (np.sqrt(np.maximum(d2, 0)) / size).astype(np.float32)
        x = _relu(_lin(self.P, "mlp.0", d))
        x = _relu(_lin(self.P, "mlp.3", x))
        x = _lin(self.P, "mlp.6", x)
        x = np.exp(x - x.max(-1, keepdims=True))
        return x / x.sum(-1, keepdims=True)


def prune_weights(w: np.ndarray, k: int = 4, threshold: float = 0.01) -> np.ndarray:
    """Keep each row's ``k`` largest weights that are >= ``threshold`` (at least the largest), renormalise.

    (V, 22) -> (V, 22). glTF readers take at most 4 influences per vertex, and
    Blender's vertex groups store what is kept, so every output uses the same pruned weights.
    """
    idx = np.argpartition(-w, k - 1, axis=-1)[:, :k]
    keep = np.zeros_like(w)
    np.put_along_axis(keep, idx, np.take_along_axis(w, idx, -1), -1)
    keep[keep < threshold] = 0
    empty = keep.sum(-1) == 0
    if empty.any():
        a = w[empty].argmax(-1)
        keep[np.nonzero(empty)[0], a] = w[empty, a]
    return keep / keep.sum(-1, keepdims=True)
