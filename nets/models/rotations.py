"""Quaternion helpers in torch, batched and differentiable.

Convention everywhere in this project: unit quaternions **(w, x, y, z)**, real
part first, as Blender and SPEC section 5 use. ``roma`` works in (x, y, z, w);
this module is the only place that converts, at the call into roma.

All functions take tensors of shape (..., 4) / (..., 3) / (..., 3, 3) and
broadcast over the leading dimensions.
"""
from __future__ import annotations

import roma
import torch


def _check(q: torch.Tensor, n: int, name: str) -> None:
    if q.shape[-1] != n:
        raise ValueError(f"{name} must have shape (..., {n}), got {tuple(q.shape)}")


def wxyz_to_xyzw(q: torch.Tensor) -> torch.Tensor:
    _check(q, 4, "q")
    return roma.quat_wxyz_to_xyzw(q)


def xyzw_to_wxyz(q: torch.Tensor) -> torch.Tensor:
    _check(q, 4, "q")
    return roma.quat_xyzw_to_wxyz(q)


def identity(*shape, dtype=torch.float32, device=None) -> torch.Tensor:
    """(*shape, 4) identity quaternions (1, 0, 0, 0)."""
    q = torch.zeros(*shape, 4, dtype=dtype, device=device)
    q[..., 0] = 1.0
    return q


def normalize(q: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    _check(q, 4, "q")
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def conjugate(q: torch.Tensor) -> torch.Tensor:
    """Inverse of a unit quaternion (..., 4) wxyz."""
    _check(q, 4, "q")
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b (rotation b first, then a), wxyz, broadcast.

    Written out in wxyz (equal to ``roma.quat_product`` in xyzw, tested) to save the
    layout conversions on the forward-kinematics hot path.
    """
    _check(a, 4, "a")
    _check(b, 4, "b")
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def apply(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4) wxyz."""
    _check(q, 4, "q")
    _check(v, 3, "v")
    w, u = q[..., :1], q[..., 1:]
    u, v = torch.broadcast_tensors(u, v)
    w = w.expand(u.shape[:-1] + (1,))
    t = 2.0 * torch.cross(u, v, dim=-1)
    return v + w * t + torch.cross(u, t, dim=-1)


def to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) unit wxyz -> (..., 3, 3) rotation matrices."""
    return roma.unitquat_to_rotmat(wxyz_to_xyzw(normalize(q)))


def from_matrix(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 4) unit wxyz with w >= 0."""
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"m must have shape (..., 3, 3), got {tuple(m.shape)}")
    return canonical(xyzw_to_wxyz(roma.rotmat_to_unitquat(m)))


def canonical(q: torch.Tensor) -> torch.Tensor:
    """The representative of +-q with w >= 0."""
    return torch.where(q[..., :1] < 0, -q, q)


def between(u: torch.Tensor, v: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """Smallest rotation taking direction u to direction v, (..., 3) -> (..., 4) wxyz.

    Antiparallel inputs get a half turn about an axis orthogonal to u.
    """
    _check(u, 3, "u")
    _check(v, 3, "v")
    u = u / u.norm(dim=-1, keepdim=True).clamp_min(eps)
    v = v / v.norm(dim=-1, keepdim=True).clamp_min(eps)
    u, v = torch.broadcast_tensors(u, v)
    d = (u * v).sum(-1, keepdim=True)
    axis = torch.cross(u, v, dim=-1)
    q = torch.cat([1.0 + d, axis], dim=-1)
    # antiparallel: pick any axis orthogonal to u
    anti = (1.0 + d)[..., 0] < 1e-7
    if anti.any():
        ex = torch.zeros_like(u)
        ex[..., 0] = 1.0
        ey = torch.zeros_like(u)
        ey[..., 1] = 1.0
        alt = torch.where(u[..., :1].abs() < 0.9, ex, ey)
        ortho = torch.cross(u, alt, dim=-1)
        q_anti = torch.cat([torch.zeros_like(d), ortho], dim=-1)
        q = torch.where(anti[..., None], q_anti, q)
    return normalize(q)


def from_axis_angle(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotation of ``angle`` radians (...) about unit ``axis`` (..., 3) -> (..., 4)."""
    axis = axis / axis.norm(dim=-1, keepdim=True)
    half = 0.5 * angle[..., None]
    return torch.cat([torch.cos(half), torch.sin(half) * axis], dim=-1)


def from_euler(angles_deg: torch.Tensor, order: str) -> torch.Tensor:
    """Intrinsic Euler angles in degrees (..., 3), in the order the axes are named
    (BVH ``Zrotation Yrotation Xrotation`` is order "ZYX", R = Rz Ry Rx) -> wxyz."""
    q = roma.euler_to_unitquat(order.upper(), angles_deg, degrees=True)
    return canonical(xyzw_to_wxyz(q))


def angle_between(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Geodesic angle (radians) between unit quaternions (..., 4)."""
    d = (normalize(a) * normalize(b)).sum(-1).abs().clamp(max=1.0)
    return 2.0 * torch.acos(d)
