"""SKR: PointNet skeleton regressor (input and feature transform nets) -> 22 joints.

What the network is asked (the skeleton issue):

1. **A canonical frame** (:func:`canonical_frame`). The cloud is centred on its
   centroid, divided by its RMS radius and turned about Z so that a horizontal
   axis lies on X: that of the whole cloud (``frame="whole"``) or of its shoulder
   band (``frame="band"``, far steadier on posed scans, ``nets.core.canonical``).
   A child, a 2.2 m adult and a short heavy body facing anywhere then look
   alike; the frame is a pure function of the points (the same in training and
   inference, batchable, no previous frame needed), and the network maps the
   joints back to the world after.
2. **Joints anchored in the points** (``head="votes"``): per joint a softmax
   over the points of a per-point score and a per-point offset; the joint is
   the weighted mean of point + offset, from per-point features joined with
   the global feature. ``head="global"`` is the paper's regression from the
   pooled feature (an ablation row).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ..core.canonical import BAND, FEET, SIGN_MIN
from ..core.config import SKRConfig


def canonical_frame(points: torch.Tensor, kind: str = "whole"):
    """(B, N, 3) -> centre (B, 1, 3), scale (B, 1, 1), cos and sin (B, 1) of the heading angle.

    ``x = Rz(-angle) (p - centre) / scale`` is the canonical cloud; ``p = centre + scale Rz(angle) x``.
    ``kind``: the heading of the whole cloud or of its shoulder band (``nets.core.canonical``, which
    explains both and is the numpy twin).
    """
    c = points.mean(dim=1, keepdim=True)
    x = points - c
    s = x.pow(2).sum(-1).mean(1).clamp_min(1e-12).sqrt()[:, None, None]
    if kind == "whole":
        cxx, cyy, cxy = (x[..., 0] ** 2).mean(1), (x[..., 1] ** 2).mean(1), (x[..., 0] * x[..., 1]).mean(1)
        a = 0.5 * torch.atan2(2 * cxy, cxx - cyy)                       # principal horizontal axis
        y = -torch.sin(a)[:, None] * x[..., 0] + torch.cos(a)[:, None] * x[..., 1]
        a = torch.where((y ** 3).mean(1) < 0, a + math.pi, a)           # sign: third moment across it
        return c, s, torch.cos(a)[:, None], torch.sin(a)[:, None]
    if kind != "band":
        raise ValueError(f"canonical frame must be 'whole' or 'band', got {kind!r}")
    z = x[..., 2]
    lo, hi = z.min(1, keepdim=True).values, z.max(1, keepdim=True).values
    u = (z - lo) / (hi - lo).clamp_min(1e-9)
    m = ((u > BAND[0]) & (u < BAND[1])).to(x.dtype)
    m = torch.where(m.sum(1, keepdim=True) < 3, torch.ones_like(m), m)
    k = m.sum(1)
    bx, by = (m * x[..., 0]).sum(1) / k, (m * x[..., 1]).sum(1) / k
    dx, dy = x[..., 0] - bx[:, None], x[..., 1] - by[:, None]
    a = 0.5 * torch.atan2(2 * (m * dx * dy).sum(1), (m * dx * dx).sum(1) - (m * dy * dy).sum(1))
    y = (-torch.sin(a)[:, None] * x[..., 0] + torch.cos(a)[:, None] * x[..., 1]) / s[:, :, 0]
    feet = -(y * (u < FEET).to(x.dtype)).mean(1)
    sign = torch.where(feet.abs() > SIGN_MIN, feet, (y ** 3).mean(1))
    a = torch.where(sign < 0, a + math.pi, a)
    return c, s, torch.cos(a)[:, None], torch.sin(a)[:, None]


def to_canonical(points, c, s, cos, sin):
    x = (points - c) / s
    return torch.stack([cos * x[..., 0] + sin * x[..., 1], -sin * x[..., 0] + cos * x[..., 1], x[..., 2]], -1)


def from_canonical(x, c, s, cos, sin):
    p = torch.stack([cos * x[..., 0] - sin * x[..., 1], sin * x[..., 0] + cos * x[..., 1], x[..., 2]], -1)
    return p * s + c


class TNet(nn.Module):
    """Predicts a k x k transform from a (B, k, N) point feature map."""

    def __init__(self, k: int, widths):
        super().__init__()
        c1, c2, c3, f1, f2 = widths
        self.k = k
        self.conv = nn.Sequential(nn.Conv1d(k, c1, 1), nn.ReLU(), nn.Conv1d(c1, c2, 1), nn.ReLU(),
                                  nn.Conv1d(c2, c3, 1), nn.ReLU())
        self.fc = nn.Sequential(nn.Linear(c3, f1), nn.ReLU(), nn.Linear(f1, f2), nn.ReLU(), nn.Linear(f2, k * k))
        nn.init.zeros_(self.fc[-1].weight)
        nn.init.zeros_(self.fc[-1].bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, N, k) channel-last features -> (B, k, k) transforms."""
        f = _pointwise(self.conv, x).max(dim=1).values
        return self.fc(f).view(-1, self.k, self.k) + torch.eye(self.k, device=x.device, dtype=x.dtype)


def _pointwise(seq, x: torch.Tensor) -> torch.Tensor:
    """Run kernel-1 Conv1d + ReLU layers on channel-last (B, N, C) points as matrix
    products (the same parameters; about twice as fast as conv1d on a CPU)."""
    for layer in seq:
        x = F.linear(x, layer.weight[..., 0], layer.bias) if isinstance(layer, nn.Conv1d) else layer(x)
    return x


class SKR(nn.Module):
    def __init__(self, cfg: SKRConfig = SKRConfig()):
        super().__init__()
        self.cfg = cfg
        self.stn = TNet(3, cfg.stn_widths)
        self.conv1 = nn.Sequential(nn.Conv1d(3, cfg.conv1, 1), nn.ReLU())
        self.fstn = TNet(cfg.conv1, cfg.stn_widths)
        self.conv2 = nn.Sequential(nn.Conv1d(cfg.conv1, cfg.conv2, 1), nn.ReLU(),
                                   nn.Conv1d(cfg.conv2, cfg.conv3, 1), nn.ReLU())
        if cfg.head == "votes":
            self.vote = nn.Sequential(nn.Linear(cfg.conv1 + cfg.conv2 + cfg.conv3, cfg.vote_hidden), nn.ReLU(),
                                      nn.Linear(cfg.vote_hidden, 22 * 4))
            with torch.no_grad():
                self.vote[-1].weight.mul_(0.1)
                self.vote[-1].bias.zero_()
        elif cfg.head == "global":
            self.head = nn.Sequential(nn.Linear(cfg.conv3, cfg.fc1), nn.ReLU(), nn.Linear(cfg.fc1, cfg.fc2),
                                      nn.ReLU(), nn.Dropout(cfg.dropout), nn.Linear(cfg.fc2, 22 * 3))
        else:
            raise ValueError(f"SKR head must be 'votes' or 'global', got {cfg.head!r}")

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """points (B, N, 3), any N and order -> joints (B, 22, 3) in the same frame."""
        if self.cfg.head == "global":
            frame, x, g = self._features(points)[:3]
            return from_canonical(self.head(g).view(-1, 22, 3), *frame)
        return self.votes(points)[0]

    def _features(self, points: torch.Tensor):
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
        frame = canonical_frame(points, self.cfg.frame)
        x = to_canonical(points, *frame)                       # (B, N, 3), channel-last
        x = x @ self.stn(x).transpose(1, 2)                    # apply the input transform
        local = _pointwise(self.conv1, x)                      # (B, N, c1)
        local = local @ self.fstn(local).transpose(1, 2)       # apply the feature transform
        mid = _pointwise(self.conv2[:2], local)                # (B, N, c2)
        g = _pointwise(self.conv2[2:], mid).max(dim=1).values  # (B, c3)
        return frame, x, g, local, mid

    def votes(self, points: torch.Tensor):
        """The vote head in full: joints (B, 22, 3) in the points' frame, and what made them, for the dense
        training loss: the canonical frame, the points as the head sees them ``x`` (B, N, 3, canonical, after
        the input transform), the weights over the points ``w`` (B, N, 22) and the offsets (B, N, 22, 3)."""
        if self.cfg.head != "votes":
            raise ValueError("votes() needs head='votes'")
        frame, x, g, local, mid = self._features(points)
        c1, c2 = self.cfg.conv1, self.cfg.conv2
        W, b = self.vote[0].weight, self.vote[0].bias
        h = local @ W[:, :c1].T + mid @ W[:, c1:c1 + c2].T + (g @ W[:, c1 + c2:].T + b)[:, None]
        v = self.vote[2](torch.relu(h)).view(h.shape[0], h.shape[1], 22, 4)   # (B, N, 22, 4)
        w = torch.softmax(v[..., 0], dim=1)                                  # over the points
        joints = torch.einsum("bnj,bnjc->bjc", w, x[:, :, None] + v[..., 1:])
        return from_canonical(joints, *frame), frame, x, w, v[..., 1:]
