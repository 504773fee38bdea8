"""SKIN: MLP over the ordered distances from a point to the 22 T-pose joints -> softmax weights.

The distances are measured in units of the target's size (its rest pelvis
height), so that a child and a 2 m adult give the network the same inputs
for the same place on the body.
"""
from __future__ import annotations

import torch
from torch import nn

from ..core.config import SKINConfig


class SKIN(nn.Module):
    def __init__(self, cfg: SKINConfig = SKINConfig()):
        super().__init__()
        self.cfg = cfg
        h = cfg.hidden
        self.mlp = nn.Sequential(nn.Linear(22, h), nn.ReLU(), nn.Dropout(cfg.dropout), nn.Linear(h, h), nn.ReLU(),
                                 nn.Dropout(cfg.dropout), nn.Linear(h, 22))

    def logits(self, points: torch.Tensor, rest_joints: torch.Tensor) -> torch.Tensor:
        """points (B, V, 3), rest_joints (B, 22, 3) -> (B, V, 22) logits."""
        size = rest_joints[:, :1, 2:3].clamp_min(1e-3)                 # (B, 1, 1) pelvis height
        return self.mlp(torch.cdist(points, rest_joints) / size)

    def forward(self, points: torch.Tensor, rest_joints: torch.Tensor) -> torch.Tensor:
        """points (B, V, 3), rest_joints (B, 22, 3) -> weights (B, V, 22), rows sum to 1."""
        return torch.softmax(self.logits(points, rest_joints), dim=-1)


def prune_weights(weights: torch.Tensor, k: int = 4, threshold: float = 0.01) -> torch.Tensor:
    """Keep each row's ``k`` largest weights that are >= ``threshold`` (at least the largest), renormalise.

    (V, 22) -> (V, 22). glTF readers take at most 4 influences per vertex, and
    Blender's vertex groups store what is kept, so the headless output uses the
    same pruned weights as the Blender scene.
    """
    top = weights.topk(k, dim=-1)
    keep = torch.zeros_like(weights).scatter(-1, top.indices, top.values)
    keep = torch.where(keep >= threshold, keep, torch.zeros_like(keep))
    first = torch.nn.functional.one_hot(weights.argmax(-1), weights.shape[-1]).to(weights.dtype) * weights
    keep = torch.where(keep.sum(-1, keepdim=True) > 0, keep, first)
    return keep / keep.sum(-1, keepdim=True)
