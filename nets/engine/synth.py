"""Posing bodies with motions and synthesising scans (SPEC sections 5 and 6).

A scan is an unordered point cloud of one frame: area-weighted random
surface samples of the posed mesh, shuffled, a fresh sample every frame.
Options imitate raw multi-view capture: a point count per frame drawn from a
range, Gaussian noise, and partial-visibility dropout (points whose normal
faces away from a random set of virtual cameras are dropped).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import torch

from ..core.checks import face_areas
from .bodies import Body
from ..models.kinematics import forward_kinematics, linear_blend_skinning


@dataclasses.dataclass
class PosedSequence:
    """The ground truth of one body performing one motion (float32 arrays)."""
    vertices: np.ndarray   # (F, V, 3)
    joints: np.ndarray     # (F, 22, 3)
    rotations: np.ndarray  # (F, 22, 4) wxyz local
    root: np.ndarray       # (F, 3)


def retarget_root(normalised_root: np.ndarray, body: Body) -> np.ndarray:
    """SPEC 5 ground-truth rule for a BVH motion: root_B = normalised root x B's pelvis height."""
    return (np.asarray(normalised_root, dtype=np.float32) * body.pelvis_height).astype(np.float32)


def transfer_root(root_a: np.ndarray, rest_a: np.ndarray, rest_b: np.ndarray) -> np.ndarray:
    """SPEC 5 ground-truth rule between bodies: root_B(t) = s root_A(t), s = R_B[0].z / R_A[0].z."""
    s = float(rest_b[0, 2]) / float(rest_a[0, 2])
    return (np.asarray(root_a) * s).astype(np.float32)


def pose_sequence(body: Body, rotations: np.ndarray, root: np.ndarray, chunk: int = 64) -> PosedSequence:
    """FK + LBS of a body for every frame (root in metres, world)."""
    R = torch.from_numpy(body.rest_joints)
    V = torch.from_numpy(body.vertices)
    W = torch.from_numpy(body.weights)
    verts, joints = [], []
    with torch.no_grad():
        for s in range(0, len(rotations), chunk):
            q = torch.from_numpy(np.ascontiguousarray(rotations[s:s + chunk], dtype=np.float32))
            r = torch.from_numpy(np.ascontiguousarray(root[s:s + chunk], dtype=np.float32))
            J, G = forward_kinematics(q, r, R)
            verts.append(linear_blend_skinning(V, W, G, J, R).numpy())
            joints.append(J.numpy())
    return PosedSequence(np.concatenate(verts), np.concatenate(joints),
                         np.asarray(rotations, np.float32), np.asarray(root, np.float32))


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator,
                   return_barycentric: bool = False):
    """Area-weighted uniform surface samples, in random order.

    Returns points (n, 3) float32, and with ``return_barycentric`` also the face
    index (n,) and barycentric coordinates (n, 3) of each point.
    """
    areas = face_areas(vertices, faces).astype(np.float64)
    fi = rng.choice(len(faces), size=n, p=areas / areas.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    bary = np.stack([1 - u - v, u, v], axis=1)
    tri = vertices[faces[fi]]                            # (n, 3, 3)
    pts = (tri * bary[:, :, None]).sum(1).astype(np.float32)
    if return_barycentric:
        return pts, fi, bary.astype(np.float32)
    return pts


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    fn = np.cross(b - a, c - a)
    vn = np.zeros_like(vertices)
    for i in range(3):
        np.add.at(vn, faces[:, i], fn)
    return vn / np.linalg.norm(vn, axis=1, keepdims=True).clip(1e-12)


@dataclasses.dataclass(frozen=True)
class ScanConfig:
    points: tuple[int, int] = (2048, 2048)  # point count per frame drawn from [lo, hi]
    noise: float = 0.0                      # Gaussian noise std, metres
    dropout_cameras: int = 0                # 0: full visibility; k: keep points seen by k random cameras


def synthesize_scan(vertices: np.ndarray, faces: np.ndarray, rng: np.random.Generator,
                    config: ScanConfig = ScanConfig()) -> np.ndarray:
    """One scan (N, 3) float32 of a posed mesh, shuffled, fresh sample."""
    lo, hi = config.points
    n = int(rng.integers(lo, hi + 1))
    if config.dropout_cameras <= 0:
        pts = sample_surface(vertices, faces, n, rng)
    else:
        # oversample, then keep points whose normal faces one of k horizontal cameras
        pts, fi, bary = sample_surface(vertices, faces, 3 * n, rng, return_barycentric=True)
        vn = vertex_normals(vertices, faces)
        nrm = (vn[faces[fi]] * bary[:, :, None]).sum(1)
        ang = rng.uniform(0, 2 * np.pi, size=config.dropout_cameras)
        cams = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], 1)
        seen = (nrm @ cams.T > -0.1).any(1)
        pts = pts[seen][:n]
    if config.noise > 0:
        pts = pts + rng.normal(0, config.noise, pts.shape).astype(np.float32)
    return pts[rng.permutation(len(pts))].astype(np.float32)


def synthesize_scans(seq_vertices: np.ndarray, faces: np.ndarray, rng: np.random.Generator,
                     config: ScanConfig = ScanConfig()) -> list[np.ndarray]:
    """One fresh scan per frame of (F, V, 3) posed vertices."""
    return [synthesize_scan(v, faces, rng, config) for v in seq_vertices]
