"""The three networks' forward passes in numpy (inference only), from the torch models' weights.

Each class is rebuilt from the config stored with its weights and reads the
torch module's ``state_dict`` keys; every key must be used, so the two cannot
drift apart silently (``tests/test_runtime.py`` checks they agree).
Shapes: B frames/batch, N points, V vertices, H hidden.
"""
from __future__ import annotations

import numpy as np

from ..core import quat
from ..core.canonical import canonical_frame, from_canonical, to_canonical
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


class SKR:
    """PointNet skeleton regressor (``nets.models.skr.SKR``): (B, N, 3) -> (B, 22, 3)."""

    def __init__(self, P: Params, cfg: dict):
        self.P, self.head = P, cfg.get("head", "global")
        self.c1, self.c2 = cfg["conv1"], cfg["conv2"]
        if self.head == "votes":   # split the first vote layer by its three inputs once
            W = P["vote.0.weight"]
            self.wl, self.wm, self.wg = W[:, :self.c1].T.copy(), W[:, self.c1:self.c1 + self.c2].T.copy(), \
                W[:, self.c1 + self.c2:].T.copy()
        self(np.zeros((1, 8, 3), np.float32) + np.arange(8, dtype=np.float32)[None, :, None] * [1, 2, 3])
        P.check_all_used("SKR")

    def _tnet(self, prefix, x):                  # x (B, N, k) -> (B, k, k)
        P, k = self.P, x.shape[-1]
        for i in (0, 2, 4):
            x = _relu(_lin(P, f"{prefix}.conv.{i}", x))
        f = x.max(axis=1)
        f = _relu(_lin(P, f"{prefix}.fc.0", f))
        f = _relu(_lin(P, f"{prefix}.fc.2", f))
        return _lin(P, f"{prefix}.fc.4", f).reshape(-1, k, k) + np.eye(k, dtype=np.float32)

    def __call__(self, points: np.ndarray, flip: bool = False) -> np.ndarray:
        """(B, N, 3) -> (B, 22, 3). ``flip``: read the cloud turned half a turn in its canonical frame (the
        other front/back hypothesis; the output is mapped back to the same world)."""
        P = self.P
        frame = canonical_frame(points.astype(np.float32))
        if flip:
            frame = (frame[0], frame[1], -frame[2], -frame[3])
        x = to_canonical(points, *frame).astype(np.float32)
        x = x @ self._tnet("stn", x).transpose(0, 2, 1)
        local = _relu(_lin(P, "conv1.0", x))
        local = local @ self._tnet("fstn", local).transpose(0, 2, 1)
        mid = _relu(_lin(P, "conv2.0", local))
        g = _relu(_lin(P, "conv2.2", mid)).max(axis=1)
        if self.head == "global":
            f = _relu(_lin(P, "head.0", g))
            f = _relu(_lin(P, "head.2", f))
            return from_canonical(_lin(P, "head.5", f).reshape(-1, 22, 3), *frame).astype(np.float32)
        h = _relu(local @ self.wl + mid @ self.wm + (g @ self.wg + P["vote.0.bias"])[:, None])
        v = _lin(P, "vote.2", h).reshape(h.shape[0], h.shape[1], 22, 4)     # (B, N, 22, 4)
        s = v[..., 0]
        w = np.exp(s - s.max(1, keepdims=True))
        w /= w.sum(1, keepdims=True)                                         # softmax over the points
        joints = np.einsum("bnj,bnc->bjc", w, x) + np.einsum("bnj,bnjc->bjc", w, v[..., 1:])
        return from_canonical(joints, *frame).astype(np.float32)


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
                r = _sigmoid(gi[:, t, :H] + gh[:, :H])
                z = _sigmoid(gi[:, t, H:2 * H] + gh[:, H:2 * H])
                n = np.tanh(gi[:, t, 2 * H:] + r * gh[:, 2 * H:])
                hl = (1 - z) * n + z * hl
                outs[:, t] = hl
            h[l] = hl
            x = outs
        return x, h


def source_features(joints, prev_joints, height, rest_joints):
    """numpy twin of ``nets.models.smrm.source_features`` -> features (B, T, 159), analytic rotations."""
    allj = np.concatenate([prev_joints[:, None], joints], 1)
    psi = heading(allj)
    yq = quat.yaw(-psi[:, 1:]).astype(np.float32)
    root = allj[:, :, 0]
    h = np.asarray(height, np.float32)                 # (B,) or, online with a running estimate, (B, T)
    h = (h[:, None] if h.ndim == 1 else h)[..., None]  # (B, T, 1)
    rel = quat.apply(yq[:, :, None], joints - root[:, 1:, None]) / h[..., None]
    vel = quat.apply(yq, root[:, 1:] - root[:, :-1]) / h
    dpsi = np.remainder(psi[:, 1:] - psi[:, :-1] + np.pi, 2 * np.pi) - np.pi
    qa = analytic_rotations(joints, rest_joints[:, None])
    qa0 = quat.canonical(quat.multiply(yq, qa[:, :, 0]))
    qin = np.concatenate([qa0[:, :, None], qa[:, :, 1:]], 2)
    B, T = joints.shape[:2]
    feats = np.concatenate([rel.reshape(B, T, 66), vel, 10 * dpsi[..., None], root[:, 1:, 2:] / h,
                            qin.reshape(B, T, 88)], -1)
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
