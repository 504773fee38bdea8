"""Inference in numpy alone: SKR, SMRM, SKIN, FK and LBS for a Blender without torch.

It reads the same ``.safetensors`` files as the torch runtime (a small reader:
8-byte header length, JSON header, raw little-endian arrays; no pickle, no
package) and rebuilds each network from the config stored in the file. The
parameter names are the torch modules' ``state_dict`` keys; every key of a
file must be used (``strict``), so the two runtimes cannot drift apart
silently. Shapes: B frames/batch, N points, V vertices, H hidden.
"""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from .filters import RootFilter
from .scanfiles import InputError, check_points, subsample
from .skeleton import PARENTS

_DTYPES = {"F32": np.float32, "F64": np.float64, "F16": np.float16, "I64": np.int64, "I32": np.int32}


def read_safetensors(path) -> tuple[dict[str, np.ndarray], dict]:
    """Tensors and metadata of a ``.safetensors`` file."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"weights {path} not found")
    raw = path.read_bytes()
    if len(raw) < 8:
        raise ValueError(f"{path} is not a safetensors file")
    n = struct.unpack("<Q", raw[:8])[0]
    if n > len(raw) - 8:
        raise ValueError(f"{path} is not a safetensors file")
    header = json.loads(raw[8:8 + n])
    meta = header.pop("__metadata__", {}) or {}
    body = memoryview(raw)[8 + n:]
    out = {}
    for k, info in header.items():
        a, b = info["data_offsets"]
        out[k] = np.frombuffer(body[a:b], dtype=_DTYPES[info["dtype"]]).reshape(info["shape"]).copy()
    return out, meta


class _Params:
    """Strict access to a state dict: reports keys the network never read."""

    def __init__(self, tensors: dict[str, np.ndarray]):
        self.t, self.used = tensors, set()

    def __getitem__(self, k):
        self.used.add(k)
        return self.t[k]

    def check_all_used(self, name):
        unused = set(self.t) - self.used
        if unused:
            raise ValueError(f"{name}: weights not used by the numpy runtime: {sorted(unused)[:5]}")


def _relu(x):
    return np.maximum(x, 0, out=x)


def _lin(P, prefix, x):
    w = P[f"{prefix}.weight"]
    w = w.reshape(w.shape[0], -1)            # conv1d (out, in, 1) == linear
    return x @ w.T + P[f"{prefix}.bias"]


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


class SKRNumpy:
    def __init__(self, P: _Params):
        self.P = P
        for prefix in ("stn", "fstn"):
            self._tnet(prefix, np.zeros((1, 4, 3 if prefix == "stn" else P["conv1.0.weight"].shape[0]), np.float32))
        self(np.zeros((1, 4, 3), np.float32))
        P.check_all_used("SKR")

    def _tnet(self, prefix, x):                  # x (B, N, k) -> (B, k, k)
        P, k = self.P, x.shape[-1]
        for i in (0, 2, 4):
            x = _relu(_lin(P, f"{prefix}.conv.{i}", x))
        f = x.max(axis=1)
        f = _relu(_lin(P, f"{prefix}.fc.0", f))
        f = _relu(_lin(P, f"{prefix}.fc.2", f))
        return _lin(P, f"{prefix}.fc.4", f).reshape(-1, k, k) + np.eye(k, dtype=np.float32)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(B, N, 3) -> (B, 22, 3)."""
        P = self.P
        centre = points.mean(axis=1, keepdims=True)
        x = points - centre
        x = x @ self._tnet("stn", x).transpose(0, 2, 1)
        x = _relu(_lin(P, "conv1.0", x))
        x = x @ self._tnet("fstn", x).transpose(0, 2, 1)
        x = _relu(_lin(P, "conv2.0", x))
        x = _relu(_lin(P, "conv2.2", x))
        f = x.max(axis=1)
        f = _relu(_lin(P, "head.0", f))
        f = _relu(_lin(P, "head.2", f))
        return _lin(P, "head.5", f).reshape(-1, 22, 3) + centre


class GRUNumpy:
    """torch.nn.GRU (batch_first, gates r, z, n), inference only."""

    def __init__(self, P: _Params, prefix: str, layers: int):
        self.w = [(P[f"{prefix}.weight_ih_l{i}"], P[f"{prefix}.weight_hh_l{i}"], P[f"{prefix}.bias_ih_l{i}"],
                   P[f"{prefix}.bias_hh_l{i}"]) for i in range(layers)]
        self.hidden = self.w[0][1].shape[1]

    def __call__(self, x: np.ndarray, h: np.ndarray | None):
        """x (B, T, I), h (L, B, H) or None -> output (B, T, H), h (L, B, H)."""
        B, T = x.shape[:2]
        H = self.hidden
        h = np.zeros((len(self.w), B, H), np.float32) if h is None else h.copy()
        for l, (wi, wh, bi, bh) in enumerate(self.w):
            gi = x @ wi.T + bi                    # all input gates of the layer at once (B, T, 3H)
            outs = np.empty((B, T, H), np.float32)
            hl = h[l]
            for t in range(T):
                gh = hl @ wh.T + bh
                r = _sigmoid(gi[:, t, :H] + gh[:, :H])
                z = _sigmoid(gi[:, t, H:2 * H] + gh[:, H:2 * H])
                n = np.tanh(gi[:, t, 2 * H:] + r * gh[:, 2 * H:])
                hl = (1 - z) * n + z * hl
                outs[:, t] = hl
            h[l] = hl
            x = outs
        return x, h


class SMRMNumpy:
    def __init__(self, P: _Params, cfg: dict):
        self.enc = GRUNumpy(P, "encoder", cfg["layers"])
        self.dec = GRUNumpy(P, "decoder", cfg["layers"])
        self.qw, self.qb = P["quat_head.weight"], P["quat_head.bias"]
        self.rw, self.rb = P["root_head.weight"], P["root_head.bias"]
        P.check_all_used("SMRM")

    def __call__(self, joints, prev_root, source_height, rest_joints, state=None):
        """Same arguments and results as ``nets.smrm.SMRM.forward``, as numpy arrays."""
        B, T = joints.shape[:2]
        root = joints[:, :, 0]
        vel = root - np.concatenate([prev_root[:, None], root[:, :-1]], 1)
        h = source_height[:, None, None]
        feats = np.concatenate([((joints - root[:, :, None]) / h[..., None]).reshape(B, T, 66), vel / h], -1)
        tgt = (rest_joints - rest_joints[:, :1]) / np.maximum(rest_joints[:, :1, 2:3], 1e-3)
        h_enc, h_dec = state if state is not None else (None, None)
        enc, h_enc = self.enc(feats.astype(np.float32), h_enc)
        dec_in = np.concatenate([enc, np.broadcast_to(tgt.reshape(B, 1, 66), (B, T, 66))], -1)
        dec, h_dec = self.dec(dec_in.astype(np.float32), h_dec)
        q = (dec @ self.qw.T + self.qb).reshape(B, T, 22, 4)
        q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-8)
        return q, dec @ self.rw.T + self.rb, (h_enc, h_dec)


class SKINNumpy:
    def __init__(self, P: _Params):
        self.P = P
        self(np.zeros((1, 2, 3), np.float32), np.zeros((1, 22, 3), np.float32))
        P.check_all_used("SKIN")

    def __call__(self, points, rest_joints):
        """(B, V, 3), (B, 22, 3) -> (B, V, 22) softmax weights."""
        d = np.sqrt(np.maximum(((points[:, :, None] - rest_joints[:, None]) ** 2).sum(-1), 0)).astype(np.float32)
        x = _relu(_lin(self.P, "mlp.0", d))
        x = _relu(_lin(self.P, "mlp.3", x))
        x = _lin(self.P, "mlp.6", x)
        x = np.exp(x - x.max(-1, keepdims=True))
        return x / x.sum(-1, keepdims=True)


def prune_weights(w: np.ndarray, k: int = 4, threshold: float = 0.01) -> np.ndarray:
    """numpy twin of ``nets.skin.prune_weights``."""
    idx = np.argpartition(-w, k - 1, axis=-1)[:, :k]
    keep = np.zeros_like(w)
    np.put_along_axis(keep, idx, np.take_along_axis(w, idx, -1), -1)
    keep[keep < threshold] = 0
    empty = keep.sum(-1) == 0
    if empty.any():
        a = w[empty].argmax(-1)
        keep[np.nonzero(empty)[0], a] = w[empty, a]
    return keep / keep.sum(-1, keepdims=True)


# quaternions (w, x, y, z), numpy
def qmul(a, b):
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def _cross(a, b):
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], -1)


def qapply(q, v):
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def qmatrix(q):
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).reshape(q.shape[:-1] + (3, 3))


def forward_kinematics(q, root, rest):
    """(F, 22, 4), (F, 3), (22, 3) -> joints (F, 22, 3), global rotations (F, 22, 4) (SPEC 5)."""
    G = np.empty_like(q)
    P = np.empty(q.shape[:-1] + (3,), q.dtype)
    for j, p in enumerate(PARENTS):
        if p < 0:
            G[:, j], P[:, j] = q[:, j], root
        else:
            G[:, j] = qmul(G[:, p], q[:, j])
            P[:, j] = P[:, p] + qapply(G[:, p], np.broadcast_to(rest[j] - rest[p], P[:, p].shape))
    return P, G


def linear_blend_skinning(V, W, G, J, rest):
    """(V, 3), (V, 22), (F, 22, 4), (F, 22, 3), (22, 3) -> (F, V, 3)."""
    A = qmatrix(G)                                          # (F, 22, 3, 3)
    b = J - (A * rest[None, :, None, :]).sum(-1)            # (F, 22, 3)
    # blend the 12 affine coefficients per vertex with one matrix product per frame
    T = np.concatenate([A.reshape(A.shape[0], 22, 9), b], -1)  # (F, 22, 12)
    M = W @ T                                               # (F, V, 12)
    R = M[..., :9].reshape(M.shape[0], -1, 3, 3)
    out = (R * V[None, :, None, :]).sum(-1) + M[..., 9:]
    return out.astype(np.float32, copy=False)


def _load(folder: Path, name: str):
    tensors, meta = read_safetensors(folder / f"{name}.safetensors")
    return _Params(tensors), json.loads(meta["config"])


def leg_length(j):
    n = lambda a, b: np.linalg.norm(j[..., a, :] - j[..., b, :], axis=-1)
    return 0.5 * (n(1, 4) + n(4, 7) + n(2, 5) + n(5, 8))


class NumpyRetargeter:
    """The ``nets.retarget.Retargeter`` of a Blender without torch: same inputs, same outputs."""
    runtime = "numpy"

    def __init__(self, target_points, faces=None, weights_dir: Path | None = None, preset: str = "compact",
                 n_points: int | None = None):
        from .scanfiles import check_target, target_sample
        folder = Path(weights_dir) if weights_dir else Path(__file__).resolve().parent / "weights" / preset
        P, cfg = _load(folder, "skr")
        self.skr, self.n_points = SKRNumpy(P), n_points or cfg["points"]
        P, cfg = _load(folder, "smrm")
        self.smrm = SMRMNumpy(P, cfg)
        P, _ = _load(folder, "skin")
        self.skin = SKINNumpy(P)
        V = check_target(target_points)
        self.vertices = V
        sample = target_sample(V, faces, self.n_points)
        self.rest_joints = self.skr(sample[None])[0]
        self.weights = prune_weights(self.skin(V[None], self.rest_joints[None])[0])
        self.reset()

    def reset(self) -> None:
        self.state, self.prev_root, self.source_height, self.frame = None, None, None, 0
        self.root_filter = RootFilter()

    def _source_joints(self, scans) -> np.ndarray:
        f0 = self.frame
        pts = [subsample(check_points(s, f"scan {f0 + i}"), self.n_points, f0 + i) for i, s in enumerate(scans)]
        self.frame += len(pts)
        if len({len(p) for p in pts}) == 1:
            return self.skr(np.stack(pts))
        return np.concatenate([self.skr(p[None]) for p in pts])

    def _retarget(self, src):
        if self.source_height is None:
            self.source_height = self.rest_joints[0, 2] * leg_length(src[0]) / leg_length(self.rest_joints)
            self.prev_root = src[0, 0]
        q, _, self.state = self.smrm(src[None], self.prev_root[None], np.array([self.source_height], np.float32),
                                     self.rest_joints[None], self.state)
        self.prev_root = src[-1, 0]
        # SPEC 5 rule on the online-filtered source pelvis (nets.filters)
        root = self.root_filter.run(src[:, 0]) * (self.rest_joints[0, 2] / self.source_height)
        joints, G = forward_kinematics(q[0], root, self.rest_joints)
        verts = linear_blend_skinning(self.vertices, self.weights, G, joints, self.rest_joints)
        return {"vertices": verts, "joints": joints.astype(np.float32), "rotations": q[0].astype(np.float32),
                "root": root.astype(np.float32), "source_joints": src.astype(np.float32)}

    def step(self, scan_points) -> dict:
        return self._retarget(self._source_joints([scan_points]))

    def run(self, scans) -> dict:
        self.reset()
        return self._retarget(self._source_joints(scans))

    def static_outputs(self) -> dict:
        return {"rest_joints": self.rest_joints.astype(np.float32), "weights": self.weights.astype(np.float32)}
