"""Online retargeting: the ``Retargeter`` API and the headless command.

    python -m nets.retarget --source S --target T --out OUT.npz [--preset compact]

S: a folder of per-frame ``.ply/.obj/.stl/.off/.glb`` files (natural sort) or an
``.npz`` with ``points`` (F, N, 3); T: one file (mesh or point cloud, vertex
order kept). Output keys: SPEC section 7.

The ``Retargeter`` predicts the target rest joints (SKR) and skinning weights
(SKIN) once, then :meth:`Retargeter.step` takes one scan per frame (SKR on the
scan, one SMRM step carrying the GRU state, FK, LBS). The root follows the SPEC
5 rule: the source pelvis scaled by the ratio of pelvis heights (the source's
estimated from its leg length in the first frame).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from .config import SKINConfig, SKRConfig, SMRMConfig, from_dict
from .kinematics import forward_kinematics, linear_blend_skinning
from .filters import RootFilter
from .scanfiles import InputError, check_points, check_target, load_points_file, load_source, subsample, target_sample
from .skin import SKIN, prune_weights
from .skr import SKR
from .smrm import SMRM

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

def load_network(path: Path, cls, cfg_cls):
    from safetensors import safe_open
    from safetensors.torch import load_file
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"weights {path} not found")
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    model = cls(from_dict(cfg_cls, json.loads(meta["config"])))
    model.load_state_dict(load_file(str(path)))
    return model.eval()


def leg_length(joints: torch.Tensor) -> torch.Tensor:
    """(..., 22, 3) -> mean of left/right thigh + shin lengths (...)."""
    n = lambda a, b: (joints[..., a, :] - joints[..., b, :]).norm(dim=-1)
    return 0.5 * (n(1, 4) + n(4, 7) + n(2, 5) + n(5, 8))


class Retargeter:
    runtime = "torch"
    def __init__(self, target_points, faces=None, weights_dir: Path | None = None, preset: str = "compact",
                 n_points: int | None = None):
        folder = Path(weights_dir or WEIGHTS_DIR / preset)
        self.skr = load_network(folder / "skr.safetensors", SKR, SKRConfig)
        self.smrm = load_network(folder / "smrm.safetensors", SMRM, SMRMConfig)
        self.skin = load_network(folder / "skin.safetensors", SKIN, SKINConfig)
        self.n_points = n_points or self.skr.cfg.points
        V = check_target(target_points)
        self.vertices = torch.from_numpy(V)
        with torch.no_grad():
            sample = target_sample(V, faces, self.n_points)
            self.rest_joints = self.skr(torch.from_numpy(sample)[None])[0]
            # at most 4 influences per vertex, as Blender's vertex groups and glTF will hold them
            self.weights = prune_weights(self.skin(self.vertices[None], self.rest_joints[None])[0])
        self.reset()

    def reset(self) -> None:
        """Start a new sequence."""
        self.state, self.prev_root, self.source_height, self.frame = None, None, None, 0
        self.root_filter = RootFilter()

    @torch.no_grad()
    def _source_joints(self, scans) -> torch.Tensor:
        f0 = self.frame
        pts = [torch.from_numpy(subsample(check_points(s, f"scan {f0 + i}"), self.n_points, f0 + i))
               for i, s in enumerate(scans)]
        self.frame += len(pts)
        if len({len(p) for p in pts}) == 1:
            return self.skr(torch.stack(pts))
        return torch.cat([self.skr(p[None]) for p in pts])

    @torch.no_grad()
    def _retarget(self, src: torch.Tensor) -> dict:
        """src (T, 22, 3) source joints of the next T frames -> outputs of those frames."""
        if self.source_height is None:
            ratio = leg_length(src[0]) / leg_length(self.rest_joints)
            self.source_height = self.rest_joints[0, 2] * ratio
            self.prev_root = src[0, 0]
        q, _, self.state = self.smrm(src[None], self.prev_root[None], self.source_height[None], self.rest_joints[None],
                                     self.state)
        self.prev_root = src[-1, 0]
        # SPEC 5 rule on the online-filtered source pelvis (nets.filters)
        pelvis = torch.from_numpy(self.root_filter.run(src[:, 0].numpy()))
        root = pelvis * (self.rest_joints[0, 2] / self.source_height)
        joints, G = forward_kinematics(q[0], root, self.rest_joints)
        verts = linear_blend_skinning(self.vertices, self.weights, G, joints, self.rest_joints)
        return {"vertices": verts.numpy(), "joints": joints.numpy(), "rotations": q[0].numpy(),
                "root": root.numpy(), "source_joints": src.numpy()}

    def step(self, scan_points) -> dict:
        """One frame: (N, 3) scan -> dict of (1, ...) arrays (keys of SPEC 7 that vary per frame)."""
        return self._retarget(self._source_joints([scan_points]))

    def static_outputs(self) -> dict:
        """The per-target outputs: rest_joints (22, 3) and weights (V, 22)."""
        return {"rest_joints": self.rest_joints.numpy(), "weights": self.weights.numpy()}

    def run(self, scans) -> dict:
        """A whole sequence (list of (N_t, 3) scans) in one call; equal to calling :meth:`step` per frame."""
        self.reset()
        src = self._source_joints(scans)
        out = self._retarget(src)
        return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m nets.retarget", description="retarget a scan sequence onto a target")
    ap.add_argument("--source", required=True, type=Path)
    ap.add_argument("--target", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--preset", default="compact")
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--runtime", choices=["auto", "torch", "numpy"], default="auto")
    a = ap.parse_args(argv)
    try:
        t0 = time.time()
        scans = load_source(a.source)
        if not a.target.exists():
            raise InputError(f"target {a.target} does not exist")
        V, faces = load_points_file(a.target)
        from .runtime import create_retargeter
        r = create_retargeter(V, faces, a.weights, a.preset, a.runtime)
        from tqdm import tqdm
        frames = [r.step(s) for s in tqdm(scans, desc="retarget", unit="frame")]
        out = {k: np.concatenate([f[k] for f in frames]) for k in frames[0]}
        out.update(**r.static_outputs(), fps=np.float32(a.fps))
        a.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = a.out.with_name(a.out.name + ".tmp.npz")
        np.savez(tmp, **out)
        tmp.replace(a.out)
        dt = time.time() - t0
        print(f"wrote {a.out}: {len(scans)} frames, {len(V)} vertices in {dt:.1f} s")
        return 0
    except (InputError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
