"""SKR: PointNet skeleton regressor (input and feature transform nets) -> 22 joints.

The cloud is translated to its centroid before the network and the centroid
is added back to the output, so the network sees centred clouds.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import SKRConfig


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


def _pointwise(seq: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """Run a Sequential of kernel-1 Conv1d + ReLU on channel-last (B, N, C) points as matrix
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
        self.head = nn.Sequential(nn.Linear(cfg.conv3, cfg.fc1), nn.ReLU(), nn.Linear(cfg.fc1, cfg.fc2), nn.ReLU(),
                                  nn.Dropout(cfg.dropout), nn.Linear(cfg.fc2, 22 * 3))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """points (B, N, 3), any N and order -> joints (B, 22, 3) in the same frame."""
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
        centre = points.mean(dim=1, keepdim=True)              # (B, 1, 3)
        x = points - centre                                    # (B, N, 3), channel-last
        x = x @ self.stn(x).transpose(1, 2)                    # apply the input transform
        x = _pointwise(self.conv1, x)                          # (B, N, c1)
        x = x @ self.fstn(x).transpose(1, 2)                   # apply the feature transform
        f = _pointwise(self.conv2, x).max(dim=1).values        # (B, c3)
        return self.head(f).view(-1, 22, 3) + centre
