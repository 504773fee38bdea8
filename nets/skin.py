"""SKIN: MLP over the ordered distances from a point to the 22 T-pose joints -> softmax weights."""
from __future__ import annotations

import torch
from torch import nn

from .config import SKINConfig


class SKIN(nn.Module):
    def __init__(self, cfg: SKINConfig = SKINConfig()):
        super().__init__()
        self.cfg = cfg
        h = cfg.hidden
        self.mlp = nn.Sequential(nn.Linear(22, h), nn.ReLU(), nn.Dropout(cfg.dropout), nn.Linear(h, h), nn.ReLU(),
                                 nn.Dropout(cfg.dropout), nn.Linear(h, 22))

    def forward(self, points: torch.Tensor, rest_joints: torch.Tensor) -> torch.Tensor:
        """points (B, V, 3), rest_joints (B, 22, 3) -> weights (B, V, 22), rows sum to 1."""
        d = torch.cdist(points, rest_joints)                   # (B, V, 22)
        return torch.softmax(self.mlp(d), dim=-1)
