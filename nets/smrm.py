"""SMRM: skeletal motion retargeting (GRU encoder / decoder, Villegas et al. 2018 style).

Per frame the encoder reads the source joints relative to the root plus the
root velocity (both divided by the source pelvis height); the decoder reads
the encoder features and the target T-pose skeleton and outputs 22 unit
quaternions (local, SPEC 5) and a root velocity (in target pelvis heights).
Online: :meth:`SMRM.step` carries the GRU states; :meth:`SMRM.forward` over a
whole sequence gives the same result.
"""
from __future__ import annotations

import torch
from torch import nn

from . import rotations as rot
from .config import SMRMConfig


def source_features(joints: torch.Tensor, prev_root: torch.Tensor, height: torch.Tensor) -> torch.Tensor:
    """joints (B, T, 22, 3), prev_root (B, 3) root of the frame before, height (B,) -> (B, T, 69)."""
    root = joints[:, :, 0]
    vel = root - torch.cat([prev_root[:, None], root[:, :-1]], 1)
    rel = joints - root[:, :, None]
    h = height[:, None, None]
    return torch.cat([(rel / h[..., None]).flatten(2), vel / h], -1)


class SMRM(nn.Module):
    def __init__(self, cfg: SMRMConfig = SMRMConfig()):
        super().__init__()
        self.cfg = cfg
        H = cfg.hidden
        self.encoder = nn.GRU(69, H, cfg.layers, batch_first=True, dropout=cfg.dropout)
        self.decoder = nn.GRU(H + 66, H, cfg.layers, batch_first=True, dropout=cfg.dropout)
        self.quat_head = nn.Linear(H, 22 * 4)
        self.root_head = nn.Linear(H, 3)
        with torch.no_grad():   # start near the identity rotations
            self.quat_head.weight.mul_(0.01)
            self.quat_head.bias.copy_(rot.identity(22).flatten())

    def _decode(self, feats, rest_joints, h_enc, h_dec):
        B, T = feats.shape[:2]
        tgt = (rest_joints - rest_joints[:, :1]) / rest_joints[:, :1, 2:3].clamp_min(1e-3)
        enc, h_enc = self.encoder(feats, h_enc)
        dec, h_dec = self.decoder(torch.cat([enc, tgt.flatten(1)[:, None].expand(B, T, 66)], -1), h_dec)
        q = rot.normalize(self.quat_head(dec).view(B, T, 22, 4))
        return q, self.root_head(dec), h_enc, h_dec

    def forward(self, joints, prev_root, source_height, rest_joints, state=None):
        """Retarget a window or a whole sequence.

        Args:
            joints: (B, T, 22, 3) source joints; prev_root (B, 3) source root before frame 0
                (the frame-0 root for a fresh sequence); source_height (B,) source pelvis height;
                rest_joints: (B, 22, 3) target T-pose joints.
            state: GRU states from a previous call, or None.
        Returns:
            q (B, T, 22, 4), root_velocity (B, T, 3) in target pelvis heights, new state.
        """
        feats = source_features(joints, prev_root, source_height)
        h_enc, h_dec = state if state is not None else (None, None)
        q, v, h_enc, h_dec = self._decode(feats, rest_joints, h_enc, h_dec)
        return q, v, (h_enc, h_dec)


class Discriminator(nn.Module):
    """Scores windows of root-relative joint motion (B, T, 22, 3) / pelvis height -> (B,)."""

    def __init__(self, cfg: SMRMConfig = SMRMConfig()):
        super().__init__()
        self.gru = nn.GRU(66 + 66, cfg.disc_hidden, 1, batch_first=True)
        self.out = nn.Linear(cfg.disc_hidden, 1)

    def forward(self, joints: torch.Tensor, height: torch.Tensor) -> torch.Tensor:
        rel = (joints - joints[:, :, :1]) / height[:, None, None, None]
        vel = torch.cat([torch.zeros_like(rel[:, :1]), rel[:, 1:] - rel[:, :-1]], 1)
        h, _ = self.gru(torch.cat([rel.flatten(2), 10 * vel.flatten(2)], -1))
        return self.out(h[:, -1])[:, 0]
