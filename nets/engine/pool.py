"""Training data on the fly: a pool of Anny bodies over the whole phenotype space, posed and scanned per batch.

No sample is seen twice: every SKR batch draws bodies, training-clip poses,
a random yaw and position, a fresh area-weighted surface sample (or, for
T-poses, bare vertex subsets as point-cloud targets give), a point count,
sensor noise and, for some, a partial view (points whose face turns away from
1-3 random horizontal cameras are dropped). Posing is FK + LBS in torch
(``nets.models.kinematics``), so this runs where training runs (CPU or GPU).

Bodies: phenotypes uniform over all six Anny parameters (ages 0-1, every
gender, weight, muscle, height and proportion), except a box of +-0.08 around
each named test body (``nets.engine.bodies.TEST_BODIES``, ``EXTRA_TEST_BODIES``),
which stay held out.
"""
from __future__ import annotations

import numpy as np
import torch

from ..core.skeleton import JOINT_NAMES
from ..models import rotations as rot
from .bodies import EXTRA_TEST_BODIES, PHENOTYPES, TEST_BODIES, Body, cache_dir, make_bodies, save_cached
from ..models.kinematics import forward_kinematics, linear_blend_skinning

HELD_OUT = 0.08
BEND_MAX = 60.0     # degrees: the largest extra knee bend of skr_batch's bent-leg scans


def bend_legs(q: torch.Tensor, degrees: torch.Tensor) -> torch.Tensor:
    """Rotations (n, 22, 4) with both knees bent ``degrees`` (n,) more, the thighs half that forward at the
    hips and the feet half that up at the ankles (the shins lean forward, the soles stay level): a turn about
    each joint's X axis (the body's left-right axis, SPEC 2) in its rest frame, R' = R B, the minus sign
    forward. The root is left as it is (SKR reads a centred cloud; ``nets.engine.dataset.bent_legs``, which
    bends the crouched validation cases with this, lowers it)."""
    q = q.clone()
    x = torch.tensor([1.0, 0, 0], device=q.device).expand(len(q), 3)
    a = torch.deg2rad(degrees.to(q.dtype))
    for side in ("left", "right"):
        for name, k in (("hip", -0.5), ("knee", 1.0), ("ankle", -0.5)):
            j = JOINT_NAMES.index(f"{side}_{name}")
            q[:, j] = rot.multiply(q[:, j], rot.from_axis_angle(x, k * a))
    return q


def sample_phenotypes(n: int, rng: np.random.Generator, corners: bool = False) -> list[dict]:
    """n phenotypes outside the held-out boxes: uniform over [0, 1]^6, or with ``corners`` from the arcsine
    law (Beta(1/2, 1/2) per parameter), which puts more bodies near the extremes of every parameter (the
    very short, tall, heavy, thin, young and old bodies that SKR reads worst) and still covers the middle."""
    held = np.array([[b[k] for k in PHENOTYPES] for b in {**TEST_BODIES, **EXTRA_TEST_BODIES}.values()])
    out = []
    while len(out) < n:
        p = rng.beta(0.5, 0.5, len(PHENOTYPES)) if corners else rng.random(len(PHENOTYPES))
        if (np.abs(held - p).max(1) < HELD_OUT).any():
            continue
        out.append(dict(zip(PHENOTYPES, map(float, p))))
    return out


def build_pool(n: int, seed: int, batch: int = 16, corners: bool = False) -> dict:
    """Arrays of n bodies (cached as ``cache/pool/pool_<n>_<seed>[_corners].npz``)."""
    f = cache_dir() / "pool" / f"pool_{n}_{seed}{'_corners' if corners else ''}.npz"
    if not f.exists():
        ph = sample_phenotypes(n, np.random.default_rng(seed), corners)
        bodies: list[Body] = []
        for s in range(0, n, batch):
            bodies += make_bodies(ph[s:s + batch])
        save_cached(f, vertices=np.stack([b.vertices for b in bodies]), rest_joints=np.stack([b.rest_joints for b in bodies]),
                 faces=bodies[0].faces, weights=bodies[0].weights,
                 phenotypes=np.array([[p[k] for k in PHENOTYPES] for p in ph], np.float32))
    with np.load(f, allow_pickle=False) as d:
        return {k: d[k] for k in d.files}


class Pool:
    """Bodies (torch) and the motion frames of one split; :meth:`skr_batch` and friends draw samples."""

    def __init__(self, pool: dict, motion: dict, device="cpu"):
        dev = torch.device(device)
        self.V = torch.from_numpy(pool["vertices"]).to(dev)              # (B, V, 3)
        self.R = torch.from_numpy(pool["rest_joints"]).to(dev)           # (B, 22, 3)
        self.faces = torch.from_numpy(pool["faces"]).long().to(dev)      # (F, 3)
        self.W = torch.from_numpy(pool["weights"]).to(dev)               # (V, 22)
        self.q = torch.from_numpy(motion["rotations"]).to(dev)           # (T, 22, 4)
        self.root = torch.from_numpy(motion["root"]).to(dev)             # (T, 3) normalised
        self.clip_start = motion["clip_start"]
        self.device = dev

    def __len__(self):
        return len(self.V)

    def random_yaw(self, n, g):
        a = torch.rand(n, generator=g, device=self.device) * 2 * np.pi
        return rot.from_axis_angle(torch.tensor([0.0, 0, 1], device=self.device).expand(n, 3), a)

    def pose(self, b, q, root):
        """bodies b (n,), rotations (n, 22, 4), root (n, 3) metres -> vertices (n, V, 3), joints (n, 22, 3)."""
        J, G = forward_kinematics(q, root, self.R[b])
        return linear_blend_skinning(self.V[b], self.W, G, J, self.R[b]), J

    def sample_surface(self, verts, n, g):
        """Area-weighted surface samples (B, n, 3) of posed meshes (B, V, 3), and their face normals."""
        tri = verts[:, self.faces]                                       # (B, F, 3, 3)
        cr = torch.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0], dim=-1)
        area = cr.norm(dim=-1)
        fi = torch.multinomial(area + 1e-12, n, replacement=True, generator=g)   # (B, n)
        u = torch.rand(verts.shape[0], n, 2, generator=g, device=self.device)
        flip = u.sum(-1, keepdim=True) > 1
        u = torch.where(flip, 1 - u, u)
        bary = torch.cat([1 - u.sum(-1, keepdim=True), u], -1)           # (B, n, 3)
        t = torch.gather(tri, 1, fi[..., None, None].expand(-1, -1, 3, 3))
        nrm = torch.gather(cr, 1, fi[..., None].expand(-1, -1, 3))
        return (t * bary[..., None]).sum(2), nrm / nrm.norm(dim=-1, keepdim=True).clamp_min(1e-12), fi, bary

    def skr_batch(self, n: int, points: int, g: torch.Generator, tpose: float = 0.15, partial: float = 0.3,
                  noise: float = 0.008, bend: float = 0.0, bend_max: float = BEND_MAX, tilt: float = 0.0):
        """n fresh (scan (n, points, 3), joints (n, 22, 3)) pairs. With ``bend`` > 0 that share of the posed
        scans has both legs bent more, by an angle uniform in 0..``bend_max`` degrees, as a crouched walk bends
        them (:func:`bend_legs`): the training clips' walks are upright, and SKR read crouched validation
        walks short in the leg. With ``tilt`` > 0 that share of the posed scans has the whole body turned about
        a horizontal axis through the pelvis (a random direction) by an angle uniform in 0..180 degrees: fewer
        than 0.1 % of the training frames have the pelvis turned more than 90 degrees from upright, and SKR
        could not read a cartwheel (``nets.evaluation.variety``)."""
        dev = self.device
        b = torch.randint(0, len(self), (n,), generator=g, device=dev)
        f = torch.randint(0, len(self.q), (n,), generator=g, device=dev)
        q = self.q[f].clone()
        root = self.root[f] * self.R[b, 0, 2:3]
        is_t = torch.rand(n, generator=g, device=dev) < tpose
        q[is_t] = rot.identity(22, device=dev)
        root[is_t] = self.R[b[is_t], 0]
        if bend > 0:
            bent = ~is_t & (torch.rand(n, generator=g, device=dev) < bend)
            deg = torch.rand(n, generator=g, device=dev) * bend_max
            q[bent] = bend_legs(q[bent], deg[bent])
        if tilt > 0:
            tilted = ~is_t & (torch.rand(n, generator=g, device=dev) < tilt)
            phi = torch.rand(n, generator=g, device=dev) * 2 * np.pi
            axis = torch.stack([phi.cos(), phi.sin(), torch.zeros_like(phi)], -1)
            turn = rot.from_axis_angle(axis, torch.rand(n, generator=g, device=dev) * np.pi)
            q[tilted, 0] = rot.multiply(turn[tilted], q[tilted, 0])
        yaw = self.random_yaw(n, g)
        q[:, 0] = rot.multiply(yaw, q[:, 0])
        root = rot.apply(yaw, root)
        verts, J = self.pose(b, q, root)
        shift = torch.randn(n, 1, 3, generator=g, device=dev) * torch.tensor([1.0, 1.0, 0.0], device=dev)
        pts, nrm, _, _ = self.sample_surface(verts, 3 * points, g)
        # partial views: keep the points whose face turns towards one of 1-3 horizontal cameras
        keep = torch.ones(pts.shape[:2], device=dev)
        part = torch.rand(n, generator=g, device=dev) < partial
        if part.any():
            k = 3
            ang = torch.rand(n, k, generator=g, device=dev) * 2 * np.pi
            cams = torch.stack([ang.cos(), ang.sin(), torch.zeros_like(ang)], -1)          # (n, k, 3)
            ncam = torch.randint(1, k + 1, (n, 1), generator=g, device=dev)
            active = torch.arange(k, device=dev)[None] < ncam                              # (n, k)
            seen = (((nrm @ cams.transpose(1, 2)) > -0.1) & active[:, None]).any(-1).float()
            keep = torch.where(part[:, None], seen, keep)
        idx = torch.multinomial(keep + 1e-6, points, replacement=False, generator=g)
        pts = torch.gather(pts, 1, idx[..., None].expand(-1, -1, 3))
        # T-poses: half of them as bare vertex subsets (a point-cloud target)
        bare = is_t & (torch.rand(n, generator=g, device=dev) < 0.5)
        if bare.any():
            vi = torch.stack([torch.randperm(verts.shape[1], generator=g, device=dev)[:points]
                              for _ in range(int(bare.sum()))])
            pts[bare] = torch.gather(verts[bare], 1, vi[..., None].expand(-1, -1, 3))
        sigma = torch.rand(n, 1, 1, generator=g, device=dev) * noise
        pts = pts + torch.randn(pts.shape, generator=g, device=dev) * sigma
        return pts + shift, J + shift

    def skin_batch(self, n: int, points: int, poses: int, g: torch.Generator):
        """T-pose points (n, P, 3) with their true weights (n, P, 22), the bodies' rest joints (n, 22, 3),
        rotations (n, poses, 22, 4) and the points posed in place (n, poses, P, 3)."""
        dev = self.device
        b = torch.randint(0, len(self), (n,), generator=g, device=dev)
        V = self.V[b]
        half = points // 2
        pts, _, fi, bary = self.sample_surface(V, points - half, g)
        wf = (self.W[self.faces[fi]] * bary[..., None]).sum(2)                   # (n, P1, 22)
        vi = torch.randint(0, V.shape[1], (n, half), generator=g, device=dev)
        pv = torch.gather(V, 1, vi[..., None].expand(-1, -1, 3))
        P = torch.cat([pts, pv], 1)
        Wt = torch.cat([wf, self.W[vi]], 1)
        f = torch.randint(0, len(self.q), (n, poses), generator=g, device=dev)
        q = self.q[f]
        R = self.R[b]
        J, G = forward_kinematics(q, R[:, None, 0].expand(-1, poses, 3), R[:, None])
        posed = linear_blend_skinning(P[:, None], Wt[:, None], G, J, R[:, None])
        return P, Wt, R, q, posed

    def windows(self, n: int, T: int, g: torch.Generator, stride: int = 1):
        """n motion windows of T+1 frames (the first is the frame before): rotations (n, T+1, 22, 4),
        normalised root (n, T+1, 3), source bodies a and target bodies b (n,), a != b. ``stride`` s > 1 takes
        every s-th frame of the clip: the motion played s times as fast (as the validation set's fast cases)."""
        if not (isinstance(stride, int) and stride >= 1):
            raise ValueError(f"stride must be a whole number of frames >= 1, got {stride!r}")
        starts = self.clip_start
        lengths = np.diff(starts)
        span = stride * T + 1                   # the clip frames a window covers
        ok = np.nonzero(lengths > span)[0]
        if not len(ok):
            raise ValueError(f"no clip is longer than {span} frames (windows of {T + 1} frames at stride {stride})")
        c = ok[torch.randint(0, len(ok), (n,), generator=g).numpy()]
        off = (torch.rand(n, generator=g).numpy() * (lengths[c] - span)).astype(int)
        idx = torch.from_numpy(starts[c][:, None] + off[:, None] + stride * np.arange(T + 1)[None]).to(self.device)
        q, root = self.q[idx].clone(), self.root[idx].clone()
        yaw = self.random_yaw(n, g)
        q[:, :, 0] = rot.multiply(yaw[:, None], q[:, :, 0])
        root = rot.apply(yaw[:, None], root)
        a = torch.randint(0, len(self), (n,), generator=g)
        b = (a + torch.randint(1, len(self), (n,), generator=g)) % len(self)
        return q, root, a.to(self.device), b.to(self.device)
