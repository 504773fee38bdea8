"""Forward kinematics and linear blend skinning, exactly as SPEC section 5.

Rotations are local, relative to world-aligned rest frames (SMPL convention)::

    G_0 = q_0,            G_j = G_parent(j) * q_j
    p_0 = root,           p_j = p_parent(j) + G_parent(j) (R_j - R_parent(j))
    v'  = sum_j w_j ( G_j (v - R_j) + p_j )

Shapes: B = any leading batch dims (e.g. frames), J = 22 joints, V = points.
"""
from __future__ import annotations

import torch

from . import rotations as rot
from ..core.skeleton import PARENTS, check_topology


def forward_kinematics(
    local_rotations: torch.Tensor,
    root: torch.Tensor,
    rest_joints: torch.Tensor,
    parents=PARENTS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose a skeleton.

    Args:
        local_rotations: (B..., J, 4) unit quaternions wxyz.
        root: (B..., 3) pelvis position in the world.
        rest_joints: (B..., J, 3) or (J, 3) T-pose joints.
    Returns:
        joints (B..., J, 3) and global rotations G (B..., J, 4).
    """
    check_topology(parents)
    J = len(parents)
    if local_rotations.shape[-2:] != (J, 4):
        raise ValueError(f"local_rotations must be (..., {J}, 4), got {tuple(local_rotations.shape)}")
    if rest_joints.shape[-2:] != (J, 3):
        raise ValueError(f"rest_joints must be (..., {J}, 3), got {tuple(rest_joints.shape)}")
    batch = local_rotations.shape[:-2]
    rest = rest_joints.expand(batch + (J, 3))
    G = [None] * J
    P = [None] * J
    for j, p in enumerate(parents):
        q = local_rotations[..., j, :]
        if p < 0:
            G[j] = q
            P[j] = root
        else:
            G[j] = rot.multiply(G[p], q)
            P[j] = P[p] + rot.apply(G[p], rest[..., j, :] - rest[..., p, :])
    return torch.stack(P, dim=-2), torch.stack(G, dim=-2)


def skinning_transforms(
    global_rotations: torch.Tensor, joints: torch.Tensor, rest_joints: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-joint affine maps v -> A_j v + b_j with A_j = G_j, b_j = p_j - G_j R_j.

    Args:
        global_rotations: (B..., J, 4); joints: (B..., J, 3); rest_joints: (B..., J, 3) or (J, 3).
    Returns:
        A (B..., J, 3, 3), b (B..., J, 3).
    """
    A = rot.to_matrix(global_rotations)
    b = joints - (A @ rest_joints.expand_as(joints)[..., None])[..., 0]
    return A, b


def linear_blend_skinning(
    rest_points: torch.Tensor,
    weights: torch.Tensor,
    global_rotations: torch.Tensor,
    joints: torch.Tensor,
    rest_joints: torch.Tensor,
) -> torch.Tensor:
    """Skin rest points.

    Args:
        rest_points: (V, 3) or (B..., V, 3) points of the T-pose body.
        weights: (V, J) or (B..., V, J), rows summing to 1.
        global_rotations: (B..., J, 4) from :func:`forward_kinematics`.
        joints: (B..., J, 3) posed joints.
        rest_joints: (J, 3) or (B..., J, 3) T-pose joints.
    Returns:
        (B..., V, 3) posed points.
    """
    A, b = skinning_transforms(global_rotations, joints, rest_joints)
    # blend the 12 affine coefficients of the joints per point with one matrix product
    T = torch.cat([A.flatten(-2), b], dim=-1)                      # (B..., J, 12)
    M = weights @ T                                                # (B..., V, 12)
    R = M[..., :9].unflatten(-1, (3, 3))                           # (B..., V, 3, 3)
    # R v as a broadcast product and sum (much faster than a batched 3x3 matmul per point)
    return (R * rest_points[..., None, :]).sum(-1) + M[..., 9:]


def pose_body(
    rest_points: torch.Tensor,
    weights: torch.Tensor,
    rest_joints: torch.Tensor,
    local_rotations: torch.Tensor,
    root: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """FK + LBS in one call. Returns (vertices (B..., V, 3), joints (B..., J, 3))."""
    joints, G = forward_kinematics(local_rotations, root, rest_joints)
    return linear_blend_skinning(rest_points, weights, G, joints, rest_joints), joints
