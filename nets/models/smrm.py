"""SMRM: skeletal motion retargeting (GRU encoder / decoder, Villegas et al. 2018 style).

Per frame the encoder reads the source pose in the body's own heading frame
(:func:`source_features`): root-relative joints with the yaw removed, the root
velocity in that frame and the yaw rate, the root height, all in source pelvis
heights, and the rotations computed directly from the joints
(:func:`nets.ik.analytic_rotations`, the target rest skeleton as template,
root yaw removed). The decoder reads the encoder features and the target
T-pose skeleton (in its pelvis heights) and outputs per joint a correction
``dq`` applied to the analytic rotation, ``q = q_analytic * dq`` (local, SPEC 5),
and a root velocity (target pelvis heights). The correction starts at the
identity, so an untrained SMRM is the analytic rule; training teaches twist,
temporal denoising and the target's proportions. Online: :meth:`SMRM.forward`
carries the GRU states across calls.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from . import rotations as rot
from ..core.config import SMRMConfig
from .ik import analytic_rotations, heading, yaw_quat

FEATURES = 66 + 3 + 1 + 1 + 88


def source_features(joints, prev_joints, height, rest_joints):
    """joints (B, T, 22, 3), prev_joints (B, 22, 3) the frame before (frame 0 itself for a fresh sequence),
    height (B,) source pelvis height, rest_joints (B, 22, 3) target T-pose -> features (B, T, 159),
    analytic rotations (B, T, 22, 4)."""
    allj = torch.cat([prev_joints[:, None], joints], 1)                 # (B, T+1, 22, 3)
    psi = heading(allj)                                                 # (B, T+1)
    yq = yaw_quat(-psi[:, 1:])                                          # (B, T, 4)
    root = allj[:, :, 0]
    h = height[:, None, None]
    rel = rot.apply(yq[:, :, None], joints - root[:, 1:, None]) / h[..., None]
    vel = rot.apply(yq, root[:, 1:] - root[:, :-1]) / h
    d = psi[:, 1:] - psi[:, :-1]
    dpsi = torch.remainder(d + math.pi, 2 * math.pi) - math.pi
    qa = analytic_rotations(joints, rest_joints[:, None])
    qa0 = rot.canonical(rot.multiply(yq, qa[:, :, 0]))
    qin = torch.cat([qa0[:, :, None], qa[:, :, 1:]], 2)
    feats = torch.cat([rel.flatten(2), vel, 10 * dpsi[..., None], root[:, 1:, 2:] / h, qin.flatten(2)], -1)
    return feats, qa


def target_features(rest_joints):
    """(B, 22, 3) -> (B, 66): root-relative rest joints in target pelvis heights."""
    return ((rest_joints - rest_joints[:, :1]) / rest_joints[:, :1, 2:3].clamp_min(1e-3)).flatten(1)


class SMRM(nn.Module):
    def __init__(self, cfg: SMRMConfig = SMRMConfig()):
        super().__init__()
        self.cfg = cfg
        H = cfg.hidden
        self.encoder = nn.GRU(FEATURES, H, cfg.layers, batch_first=True, dropout=cfg.dropout)
        self.decoder = nn.GRU(H + 66, H, cfg.layers, batch_first=True, dropout=cfg.dropout)
        self.quat_head = nn.Linear(H, 22 * 4)
        self.root_head = nn.Linear(H, 3)
        with torch.no_grad():   # start at the identity correction: the analytic rotations
            self.quat_head.weight.mul_(0.01)
            self.quat_head.bias.copy_(rot.identity(22).flatten())

    def forward(self, joints, prev_joints, source_height, rest_joints, state=None):
        """Retarget a window or a whole sequence.

        Args:
            joints: (B, T, 22, 3) source joints; prev_joints (B, 22, 3) source joints of the frame
                before (frame 0 itself for a fresh sequence); source_height (B,) source pelvis height;
                rest_joints (B, 22, 3) target T-pose joints.
            state: GRU states from a previous call, or None.
        Returns:
            q (B, T, 22, 4), root_velocity (B, T, 3) in target pelvis heights, new state.
        """
        B, T = joints.shape[:2]
        feats, qa = source_features(joints, prev_joints, source_height, rest_joints)
        h_enc, h_dec = state if state is not None else (None, None)
        enc, h_enc = self.encoder(feats, h_enc)
        tgt = target_features(rest_joints)
        dec, h_dec = self.decoder(torch.cat([enc, tgt[:, None].expand(B, T, 66)], -1), h_dec)
        dq = rot.normalize(self.quat_head(dec).view(B, T, 22, 4))
        q = rot.normalize(rot.multiply(qa, dq))
        return q, self.root_head(dec), (h_enc, h_dec)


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
