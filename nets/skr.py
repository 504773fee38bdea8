"""SKR: PointNet skeleton regressor (input and feature transform nets) -> 22 joints.

The cloud is translated to its centroid before the network and the centroid
is added back to the output, so the network sees centred clouds.
"""
from __future__ import annotations

import torch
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

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, k, N) -> (B, k, k)
        f = self.conv(x).max(dim=2).values
        return self.fc(f).view(-1, self.k, self.k) + torch.eye(self.k, device=x.device, dtype=x.dtype)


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
        x = (points - centre).transpose(1, 2)                  # (B, 3, N)
        x = torch.bmm(self.stn(x), x)
        x = self.conv1(x)                                      # (B, c1, N)
        x = torch.bmm(self.fstn(x), x)
        f = self.conv2(x).max(dim=2).values                    # (B, c3)
        return self.head(f).view(-1, 22, 3) + centre
