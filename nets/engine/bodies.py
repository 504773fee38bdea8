"""Anny bodies in the SPEC T-pose (SPEC section 4), with 22 joints and weights.

An Anny body (rig ``cmu_mb``) is posed into the T-pose with its own collapsed
22-joint skinning weights and baked: legs straight down -Z, collar bones,
arms and hands along +-X, everything else (spine, neck, head, feet) keeps its
rest orientation, feet on z = 0, pelvis above the origin. The posing uses the
FK + LBS of :mod:`nets.kinematics`, which equals posing the ``cmu_mb`` rig
since every bone moves rigidly with the joint it collapses onto.

Building the Anny model takes about 80 s the first time (Anny caches it), a
few seconds after that; bodies are cached as ``.npz`` in the cache folder.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import torch

from ..models import rotations as rot
from ..models.kinematics import forward_kinematics, linear_blend_skinning
from ..core.skeleton import ANNY_BONE, JOINT_NAMES, LIMB_DIRECTIONS, NUM_JOINTS, PARENTS, collapse_weights

PHENOTYPES = ("gender", "age", "muscle", "weight", "height", "proportions")
# Anny's age axis: newborn -1/3, baby 0, child 1/3, young 2/3, old 1. Its height
# axis is wide (age 0.7: male 1.37 m at 0, 1.91 m at 0.5, 2.46 m at 1), so adults
# take heights 0.25-0.55 (men 1.64-1.97 m, women 1.50-1.83 m).
ADULT_RANGE = {"gender": (0.0, 1.0), "age": (0.55, 0.9), "muscle": (0.15, 0.85),
               "weight": (0.15, 0.85), "height": (0.25, 0.55), "proportions": (0.15, 0.85)}
ALL_AGES_RANGE = {**ADULT_RANGE, "age": (0.2, 1.0)}

# Test bodies: phenotype corners that training (ADULT_RANGE) never samples.
TEST_BODIES = {
    "tall_heavy_male": dict(gender=0.0, age=0.7, muscle=1.0, weight=1.0, height=0.65, proportions=0.0),
    "short_thin_female": dict(gender=1.0, age=0.7, muscle=0.0, weight=0.0, height=0.15, proportions=1.0),
    "tall_thin_female": dict(gender=1.0, age=0.7, muscle=0.0, weight=0.0, height=0.65, proportions=0.0),
    "short_heavy_male": dict(gender=0.0, age=0.7, muscle=1.0, weight=1.0, height=0.15, proportions=1.0),
}
EXTRA_TEST_BODIES = {
    "child": dict(gender=0.5, age=0.2, muscle=0.5, weight=0.5, height=0.5, proportions=0.5),
    "elderly": dict(gender=0.3, age=1.0, muscle=0.3, weight=0.6, height=0.35, proportions=0.5),
}

HAND_TIP = {"left_wrist": "LeftHandFinger1", "right_wrist": "RightHandFinger1"}
COLLARS = {"left_collar": ("left_shoulder", (1.0, 0.0, 0.0)),
           "right_collar": ("right_shoulder", (-1.0, 0.0, 0.0))}
HANDS = {"left_wrist": (1.0, 0.0, 0.0), "right_wrist": (-1.0, 0.0, 0.0)}


def cache_dir() -> Path:
    """Cache folder: ``$SCAN_RETARGET_CACHE`` or ``<repo>/cache`` (ignored by git)."""
    d = Path(os.environ.get("SCAN_RETARGET_CACHE", Path(__file__).resolve().parent.parent.parent / "cache"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def save_cached(path: Path, compressed: bool = False, **arrays) -> None:
    """Write a cache file whole or not at all: into a temporary file beside it, then renamed over it, so that
    processes started together (two window builders, say) never read one another's half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".part.npz", dir=path.parent)   # a name of its own
    os.close(fd)
    tmp = Path(name)
    try:
        (np.savez_compressed if compressed else np.savez)(tmp, **arrays)
        os.chmod(tmp, 0o644)                         # mkstemp's file is the owner's alone
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@dataclasses.dataclass
class Body:
    """A T-pose body. Arrays are float32 (faces int32)."""
    vertices: np.ndarray     # (V, 3) T-pose mesh, metres
    faces: np.ndarray        # (T, 3) triangles
    weights: np.ndarray      # (V, 22) skinning weights, rows sum to 1
    rest_joints: np.ndarray  # (22, 3)
    phenotype: dict
    name: str = ""

    @property
    def pelvis_height(self) -> float:
        return float(self.rest_joints[0, 2])

    @property
    def stature(self) -> float:
        return float(self.vertices[:, 2].max() - self.vertices[:, 2].min())

    def save(self, path) -> None:
        save_cached(path, compressed=True, vertices=self.vertices, faces=self.faces, weights=self.weights,
                    rest_joints=self.rest_joints, name=np.array(self.name),
                    phenotype=np.array(json.dumps(self.phenotype)))

    @classmethod
    def load(cls, path) -> "Body":
        with np.load(path, allow_pickle=False) as d:
            return cls(d["vertices"], d["faces"], d["weights"], d["rest_joints"],
                       json.loads(str(d["phenotype"])), str(d["name"]))


@functools.lru_cache(maxsize=1)
def anny_model():
    """The Anny model with the ``cmu_mb`` rig (built once per process)."""
    import anny
    return anny.Anny(rig="cmu_mb", topology="anny").to(torch.float64)


def tpose_rotations(rest_joints: torch.Tensor, hand_tips: torch.Tensor) -> torch.Tensor:
    """Global rotations (B, 22, 4) that take an Anny rest pose to the SPEC T-pose.

    Walks the hierarchy; each limb segment (thigh, shin, collar, upper arm,
    forearm, hand) is turned by the smallest rotation that puts it on its SPEC
    direction, after its parents' turns. Other joints keep identity.

    Args:
        rest_joints: (B, 22, 3) rest joints; hand_tips: (B, 2, 3) left/right hand tips.
    """
    B = rest_joints.shape[0]
    G = rot.identity(B, NUM_JOINTS, dtype=rest_joints.dtype)
    targets = {**{k: v for k, v in LIMB_DIRECTIONS.items()}, **COLLARS}
    for j, name in enumerate(JOINT_NAMES):
        p = PARENTS[j]
        inherited = G[:, p] if p >= 0 and JOINT_NAMES[p] in targets else rot.identity(B, dtype=G.dtype)
        if name in targets:
            child, direction = targets[name]
            c = JOINT_NAMES.index(child)
            d = rot.apply(inherited, rest_joints[:, c] - rest_joints[:, j])
        elif name in HANDS:
            direction = HANDS[name]
            tip = hand_tips[:, 0 if name.startswith("left") else 1]
            d = rot.apply(inherited, tip - rest_joints[:, j])
        else:
            continue
        corr = rot.between(d, torch.tensor(direction, dtype=G.dtype).expand_as(d))
        G[:, j] = rot.multiply(corr, inherited)
    return G


def global_to_local(G: torch.Tensor) -> torch.Tensor:
    """(B, 22, 4) global rotations -> local q_j = G_parent^-1 G_j."""
    q = G.clone()
    for j, p in enumerate(PARENTS):
        if p >= 0:
            q[:, j] = rot.multiply(rot.conjugate(G[:, p]), G[:, j])
    return q


def make_bodies(phenotypes: list[dict], names: list[str] | None = None) -> list[Body]:
    """Build T-pose bodies for a list of phenotype dicts (missing keys = 0.5)."""
    model = anny_model()
    B = len(phenotypes)
    kw = {k: torch.tensor([float(p.get(k, 0.5)) for p in phenotypes], dtype=torch.float64)
          for k in PHENOTYPES}
    with torch.no_grad():
        out = model(phenotype_kwargs=kw)
    Vr = out["rest_vertices"]                      # (B, V, 3)
    heads = out["rest_bone_heads"]                  # (B, 31, 3)
    tails = out["rest_bone_tails"]
    labels = list(model.bone_labels)
    R = heads[:, [labels.index(b) for b in ANNY_BONE]]
    tips = tails[:, [labels.index(HAND_TIP["left_wrist"]), labels.index(HAND_TIP["right_wrist"])]]
    # collapsed weights (shared by all phenotypes)
    idx = model.vertex_bone_indices.long().cpu().numpy()
    w = model.vertex_bone_weights.double().cpu().numpy()
    dense = np.zeros((idx.shape[0], len(labels)))
    np.add.at(dense, (np.arange(idx.shape[0])[:, None].repeat(idx.shape[1], 1), idx), w)
    W = collapse_weights(dense, labels)
    faces = model.get_triangular_faces().cpu().numpy().astype(np.int32) if hasattr(model, "get_triangular_faces") \
        else model.faces.cpu().numpy().astype(np.int32)
    G = tpose_rotations(R, tips)
    joints, Gf = forward_kinematics(global_to_local(G), R[:, 0], R)
    Wt = torch.from_numpy(W).double()
    V = linear_blend_skinning(Vr, Wt, Gf, joints, R)
    bodies = []
    for b in range(B):
        shift = torch.tensor([-joints[b, 0, 0], -joints[b, 0, 1], -V[b, :, 2].min()], dtype=V.dtype)
        bodies.append(Body((V[b] + shift).float().numpy(), faces, W, (joints[b] + shift).float().numpy(),
                           {k: float(kw[k][b]) for k in PHENOTYPES},
                           names[b] if names else f"body{b}"))
    return bodies


def sample_phenotypes(n: int, rng: np.random.Generator, ranges=ADULT_RANGE) -> list[dict]:
    """n random phenotypes drawn uniformly from ``ranges`` (ADULT_RANGE or ALL_AGES_RANGE)."""
    return [{k: float(rng.uniform(*ranges[k])) for k in PHENOTYPES} for _ in range(n)]


def _key(phenotype: dict) -> str:
    s = json.dumps({k: round(float(phenotype.get(k, 0.5)), 6) for k in PHENOTYPES}, sort_keys=True)
    return hashlib.sha1(s.encode()).hexdigest()[:16]


def get_bodies(phenotypes: list[dict], names: list[str] | None = None, batch: int = 16) -> list[Body]:
    """Cached :func:`make_bodies`: each body is built once and kept in ``cache/bodies``."""
    folder = cache_dir() / "bodies"
    folder.mkdir(exist_ok=True)
    names = names or [f"body_{_key(p)}" for p in phenotypes]
    out: list[Body | None] = [None] * len(phenotypes)
    todo = []
    for i, p in enumerate(phenotypes):
        f = folder / f"{_key(p)}.npz"
        if f.exists():
            out[i] = Body.load(f)
            out[i].name = names[i]
        else:
            todo.append(i)
    for s in range(0, len(todo), batch):
        chunk = todo[s:s + batch]
        for i, body in zip(chunk, make_bodies([phenotypes[i] for i in chunk], [names[i] for i in chunk])):
            body.save(folder / f"{_key(phenotypes[i])}.npz")
            out[i] = body
    return out  # type: ignore[return-value]


def test_bodies(extra: bool = False) -> list[Body]:
    """The four adult test bodies, or (extra=True) the child and elderly bodies."""
    table = EXTRA_TEST_BODIES if extra else TEST_BODIES
    return get_bodies(list(table.values()), list(table.keys()))
