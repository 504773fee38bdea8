"""CMU BVH files -> the SPEC motion representation (SPEC section 5).

A small reader for the MotionBuilder-friendly CMU BVH files (any joint
hierarchy, per-joint channel order read from the file) and the conversion of
SPEC section 5: axes (x, y, z) -> (x, -z, y), frame 0 as the calibration
T-pose made exact per limb bone, world-aligned local quaternions (w, x, y, z)
for the 22 joints, root normalised by the BVH skeleton's pelvis height, and
resampling to 30 fps. All the maths runs in float64; results are float32.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from ..models import rotations as rot
from ..core.skeleton import ANNY_BONE, NUM_JOINTS, PARENTS

# change of axes C: BVH (Y up, faces +Z) -> SPEC (Z up, faces -Y); a +90 degree turn about X
C_MATRIX = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
C_QUAT = torch.tensor([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0], dtype=torch.float64)

# SPEC section 5, step 2: the limb bones of the BVH made exact, with the joint
# that gives their direction and the T-pose direction (SPEC axes)
BVH_LIMBS = {
    "LeftUpLeg": ("LeftLeg", (0, 0, -1)), "LeftLeg": ("LeftFoot", (0, 0, -1)),
    "RightUpLeg": ("RightLeg", (0, 0, -1)), "RightLeg": ("RightFoot", (0, 0, -1)),
    "LeftArm": ("LeftForeArm", (1, 0, 0)), "LeftForeArm": ("LeftHand", (1, 0, 0)),
    "LeftHand": ("LeftHandIndex1", (1, 0, 0)),
    "RightArm": ("RightForeArm", (-1, 0, 0)), "RightForeArm": ("RightHand", (-1, 0, 0)),
    "RightHand": ("RightHandIndex1", (-1, 0, 0)),
}
FOOT_POINTS = ("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase")


class BVHError(ValueError):
    """A BVH file that cannot be read; the message names the file and the problem."""


@dataclasses.dataclass
class BVH:
    names: list[str]
    parents: list[int]
    offsets: np.ndarray          # (K, 3) joint offsets from the parent
    channels: list[list[str]]    # per joint, e.g. ["Zrotation", "Yrotation", "Xrotation"]
    end_sites: dict[int, np.ndarray]  # joint index -> end-site offset
    frame_time: float
    motion: np.ndarray           # (F, total channels) float64

    @property
    def fps(self) -> float:
        # frame times are printed to 7 digits (.0083333): round to the intended rate
        return round(1.0 / self.frame_time, 2)

    def index(self, name: str) -> int:
        return self.names.index(name)


def read_bvh(path) -> BVH:
    """Parse a BVH file (HIERARCHY + MOTION)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise BVHError(f"{path}: cannot read ({e})") from e
    head, sep, motion_text = text.partition("MOTION")
    if not sep:
        raise BVHError(f"{path}: no MOTION section")
    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    stack: list[int] = []
    tokens = head.split()
    i = 0
    in_end = False
    while i < len(tokens):
        t = tokens[i]
        if t in ("ROOT", "JOINT"):
            names.append(tokens[i + 1])
            parents.append(stack[-1] if stack else -1)
            offsets.append(np.zeros(3))
            channels.append([])
            i += 2
        elif t == "End":
            in_end = True
            i += 2
        elif t == "{":
            stack.append(-2 if in_end else len(names) - 1)
            i += 1
        elif t == "}":
            if stack.pop() == -2:
                in_end = False
            i += 1
        elif t == "OFFSET":
            off = np.array([float(x) for x in tokens[i + 1:i + 4]])
            if in_end:
                end_sites[stack[-2]] = off
            else:
                offsets[-1] = off
            i += 4
        elif t == "CHANNELS":
            n = int(tokens[i + 1])
            channels[-1] = tokens[i + 2:i + 2 + n]
            i += 2 + n
        else:
            i += 1
    if not names or stack:
        raise BVHError(f"{path}: malformed HIERARCHY")
    lines = motion_text.strip().splitlines()
    try:
        n_frames = int(lines[0].split(":")[1])
        frame_time = float(lines[1].split(":")[1])
        motion = np.array([[float(x) for x in ln.split()] for ln in lines[2:2 + n_frames]])
    except (IndexError, ValueError) as e:
        raise BVHError(f"{path}: malformed MOTION section ({e})") from e
    n_ch = sum(len(c) for c in channels)
    if motion.shape != (n_frames, n_ch):
        raise BVHError(f"{path}: expected {n_frames} frames of {n_ch} values, got {motion.shape}")
    return BVH(names, parents, np.array(offsets), channels, end_sites, frame_time, motion)


def bvh_global(bvh: BVH, zero_root_rotation: bool = False):
    """Global rotations and positions of every BVH joint, in BVH axes.

    Returns:
        G (F, K, 4) wxyz float64 tensors and P (F, K, 3).
    """
    m = torch.from_numpy(bvh.motion)
    F, K = m.shape[0], len(bvh.names)
    G, P = [None] * K, [None] * K
    col = 0
    for k in range(K):
        ch = bvh.channels[k]
        vals = m[:, col:col + len(ch)]
        col += len(ch)
        pos = torch.from_numpy(bvh.offsets[k]).expand(F, 3).clone()
        rot_names = [c[0].upper() for c in ch if c.endswith("rotation")]
        rot_vals = torch.stack([vals[:, i] for i, c in enumerate(ch) if c.endswith("rotation")], -1)
        for i, c in enumerate(ch):
            if c.endswith("position"):
                pos[:, "XYZ".index(c[0].upper())] = vals[:, i]
        q = rot.from_euler(rot_vals, "".join(rot_names)) if rot_names else rot.identity(F, dtype=torch.float64)
        p = bvh.parents[k]
        if p < 0:
            if zero_root_rotation:
                q = rot.identity(F, dtype=torch.float64)
            G[k], P[k] = q, pos
        else:
            G[k] = rot.multiply(G[p], q)
            P[k] = P[p] + rot.apply(G[p], pos)
    return torch.stack(G, 1), torch.stack(P, 1)


def _subtree(parents, k) -> list[int]:
    out = [k]
    for c in range(k + 1, len(parents)):
        if parents[c] in out:
            out.append(c)
    return out


def tpose_reference(bvh: BVH):
    """SPEC 5 steps 1-2: rest-to-T-pose rotations T_b (K, 4) and T-pose joint
    positions (K, 3) in SPEC axes (hips at the origin), float64 tensors."""
    G0, _ = bvh_global(BVH(**{**dataclasses.asdict(bvh), "motion": bvh.motion[:1]}), zero_root_rotation=True)
    F = rot.multiply(rot.multiply(C_QUAT, G0[0]), rot.conjugate(C_QUAT))  # (K, 4)
    offs = torch.from_numpy(bvh.offsets) @ torch.from_numpy(C_MATRIX).T

    def positions(Fr):
        X = [None] * len(bvh.names)
        for k, p in enumerate(bvh.parents):
            X[k] = torch.zeros(3, dtype=torch.float64) if p < 0 else X[p] + rot.apply(Fr[p], offs[k])
        return torch.stack(X)

    for k, name in enumerate(bvh.names):
        if name not in BVH_LIMBS:
            continue
        child, target = BVH_LIMBS[name]
        X = positions(F)
        d = X[bvh.index(child)] - X[k]
        corr = rot.between(d, torch.tensor(target, dtype=torch.float64))
        sub = _subtree(bvh.parents, k)
        F = F.clone()
        F[sub] = rot.multiply(corr, F[sub])
    return F, positions(F)


def pelvis_height(bvh: BVH, tpose=None) -> float:
    """Hips height above the lowest foot point (ankles, toe bases, toe end sites), T-pose.

    ``tpose``: the (T_b, positions) pair of :func:`tpose_reference`, if already computed.
    """
    T, X = tpose if tpose is not None else tpose_reference(bvh)
    zs = [X[bvh.index(n), 2] for n in FOOT_POINTS]
    C = torch.from_numpy(C_MATRIX)
    for n in ("LeftToeBase", "RightToeBase"):
        k = bvh.index(n)
        if k in bvh.end_sites:
            zs.append(X[k, 2] + rot.apply(T[k], C @ torch.from_numpy(bvh.end_sites[k]))[2])
    return float(X[bvh.index("Hips"), 2] - min(zs))


@dataclasses.dataclass
class Motion:
    """A motion in the SPEC representation."""
    rotations: np.ndarray   # (F, 22, 4) wxyz local, world-aligned rest frames
    root: np.ndarray        # (F, 3) pelvis position / pelvis height (normalised)
    fps: float
    tpose_joints: np.ndarray  # (22, 3) BVH skeleton's own T-pose joints / pelvis height, hips at 0
    pelvis_height: float      # BVH units
    name: str = ""


def convert(bvh: BVH, fps: float = 30.0, name: str = "") -> Motion:
    """SPEC section 5 conversion of a CMU BVH clip (frame 0 dropped, resampled)."""
    T, X = tpose_reference(bvh)
    h = pelvis_height(bvh, (T, X))
    G, P = bvh_global(bvh)
    G, P = G[1:], P[1:]  # frame 0 is the calibration T-pose, not motion
    Cq = C_QUAT.expand_as(G)
    D = rot.multiply(rot.multiply(rot.multiply(Cq, G), rot.conjugate(Cq)), rot.conjugate(T).expand_as(G))
    Pw = P @ torch.from_numpy(C_MATRIX).T
    idx = [bvh.index(b) for b in ANNY_BONE]
    D22 = D[:, idx].clone()
    # step 4: the neck segment points from the BVH Neck joint to the Head joint as captured
    neck, head = bvh.index("Neck"), bvh.index("Head")
    j_neck = ANNY_BONE.index("Neck")
    d0 = (X[head] - X[neck]).expand(D22.shape[0], 3)
    dt = Pw[:, head] - Pw[:, neck]
    D22[:, j_neck] = rot.multiply(rot.between(rot.apply(D22[:, j_neck], d0), dt), D22[:, j_neck])
    # step 5: local rotations
    q = torch.empty_like(D22)
    for j, p in enumerate(PARENTS):
        q[:, j] = D22[:, j] if p < 0 else rot.multiply(rot.conjugate(D22[:, p]), D22[:, j])
    q = rot.canonical(rot.normalize(q))
    root = Pw[:, bvh.index("Hips")] / h
    q, root = resample(q, root, bvh.fps, fps)
    tj = (X[idx] - X[bvh.index("Hips")]) / h
    return Motion(q.float().numpy(), root.float().numpy(), float(fps), tj.float().numpy(), h, name)


def resample(q: torch.Tensor, root: torch.Tensor, fps_in: float, fps_out: float):
    """Resample (F, J, 4) rotations (slerp) and (F, 3) root (lerp) from fps_in to fps_out.

    Output frame k is at time k / fps_out, for every such time within the clip.
    An integer ratio (120 -> 30) picks every n-th frame exactly.
    """
    F = q.shape[0]
    ratio = fps_in / fps_out
    n_out = int(np.floor((F - 1) / ratio + 1e-9)) + 1
    t = torch.arange(n_out, dtype=torch.float64) * ratio
    i0 = t.floor().long().clamp(max=F - 1)
    i1 = (i0 + 1).clamp(max=F - 1)
    a = (t - i0.double())
    if torch.all(a < 1e-9):
        return q[i0], root[i0]
    q0, q1 = q[i0], q[i1]
    q1 = torch.where((q0 * q1).sum(-1, keepdim=True) < 0, -q1, q1)
    w = a.to(q.dtype).view(-1, *([1] * (q.dim() - 1)))
    dot = (q0 * q1).sum(-1, keepdim=True).clamp(-1.0, 1.0)
    theta = torch.acos(dot)
    s = torch.sin(theta)
    small = s < 1e-6
    k0 = torch.where(small, 1 - w, torch.sin((1 - w) * theta) / torch.where(small, 1.0, s))
    k1 = torch.where(small, w, torch.sin(w * theta) / torch.where(small, 1.0, s))
    qs = k0 * q0 + k1 * q1
    r = root[i0] * (1 - a[:, None]) + root[i1] * a[:, None]
    return rot.canonical(rot.normalize(qs)), r


def load_motion(path, fps: float = 30.0) -> Motion:
    """Read and convert one BVH clip."""
    return convert(read_bvh(path), fps=fps, name=Path(path).stem)
