"""Rotations computed directly from joint positions (the analytic baseline and SMRM's extra input), torch.

Per joint, parents first, the rotation that takes the template's bone
directions (the target's rest skeleton) to the observed ones: a minimal swing
from the parent's orientation for one child, a Kabsch fit for several (pelvis:
hips and spine; spine3: neck and collars). Leaves (head, feet, wrists) keep
their parent's orientation. The numpy twin is ``nets.core.ik.analytic_rotations``.
"""
from __future__ import annotations

import torch

from . import rotations as rot
from ..core.skeleton import PARENTS

CHILDREN = [[c for c, p in enumerate(PARENTS) if p == j] for j in range(len(PARENTS))]


def kabsch(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) M minimising sum_k |M a_k - b_k|^2 for directions a, b (..., K, 3)."""
    H = a.transpose(-1, -2) @ b                               # (..., 3, 3) sum_k a_k b_k^T
    U, _, Vh = torch.linalg.svd(H)
    d = torch.sign(torch.linalg.det(Vh.transpose(-1, -2) @ U.transpose(-1, -2)))
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    return Vh.transpose(-1, -2) @ D @ U.transpose(-1, -2)


def _unit(v):
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def analytic_rotations(joints: torch.Tensor, rest_joints: torch.Tensor) -> torch.Tensor:
    """joints (..., 22, 3) observed, rest_joints (..., 22, 3) template -> local quaternions (..., 22, 4) wxyz."""
    rest = rest_joints.expand_as(joints)
    G = [None] * len(PARENTS)
    for j, p in enumerate(PARENTS):
        Gp = G[p] if p >= 0 else rot.identity(*joints.shape[:-2], dtype=joints.dtype, device=joints.device)
        kids = CHILDREN[j]
        if not kids:
            G[j] = Gp
        elif len(kids) == 1:
            c = kids[0]
            u = rot.apply(Gp, rest[..., c, :] - rest[..., j, :])
            G[j] = rot.multiply(rot.between(u, joints[..., c, :] - joints[..., j, :]), Gp)
        else:
            a = _unit(torch.stack([rest[..., c, :] - rest[..., j, :] for c in kids], -2))
            b = _unit(torch.stack([joints[..., c, :] - joints[..., j, :] for c in kids], -2))
            G[j] = rot.canonical(rot.from_matrix(kabsch(a, b)))
    q = [G[0]] + [rot.multiply(rot.conjugate(G[p]), G[j]) for j, p in enumerate(PARENTS) if p >= 0]
    return rot.canonical(torch.stack(q, -2))


def heading(joints: torch.Tensor) -> torch.Tensor:
    """Yaw (...) of a skeleton (..., 22, 3): the angle of its left-right axis (hips and shoulders) from +X."""
    across = joints[..., 1, :] - joints[..., 2, :] + joints[..., 16, :] - joints[..., 17, :]
    return torch.atan2(across[..., 1], across[..., 0])


def yaw_quat(angle: torch.Tensor) -> torch.Tensor:
    """Rotation about +Z by ``angle`` (...) -> (..., 4)."""
    h = 0.5 * angle
    z = torch.zeros_like(h)
    return torch.stack([torch.cos(h), z, z, torch.sin(h)], -1)
