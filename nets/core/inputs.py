"""Reading scan sequences and targets (SPEC section 7), numpy + trimesh only.

A source is a folder of per-frame ``.ply/.obj/.stl/.off/.glb`` files (point
clouds or meshes; frame order = natural sort of the file names) or one
``.npz`` with ``points`` (F, N, 3). A target is one such file. Vertex order is
the file's own (loaded without merging or reordering). Problems raise
:class:`InputError` with a message that says what is wrong and what to do.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

FORMATS = (".ply", ".obj", ".stl", ".off", ".glb")
MIN_POINTS = 64


class InputError(ValueError):
    """Bad input; the message says what is wrong and what to do."""


def check_points(points, what: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float32)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{what}: expected N x 3 points, got shape {p.shape}")
    if len(p) < MIN_POINTS:
        raise InputError(f"{what}: only {len(p)} points; give at least {MIN_POINTS} (a scan of a whole body)")
    if not np.isfinite(p).all():
        raise InputError(f"{what}: contains NaN or infinite coordinates; clean the file first")
    return p


def check_target(points) -> np.ndarray:
    """A target must be a standing human in T-pose, Z up, in metres."""
    V = check_points(points, "target")
    ext = V.max(0) - V.min(0)
    if not (0.5 < ext[2] < 2.6) or ext[2] < 0.5 * ext[1]:
        raise InputError(f"target is {ext[0]:.2f} x {ext[1]:.2f} x {ext[2]:.2f} m: expected a standing human in "
                         "T-pose, Z up, in metres (0.5-2.6 m tall); check the units and the up axis")
    return V


def subsample(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """At most n of the points, a seeded random subset (the same in every runtime)."""
    if len(points) <= n:
        return points
    return points[np.random.default_rng(seed).choice(len(points), n, replace=False)]


def target_sample(vertices: np.ndarray, faces, n: int, seed: int = 0) -> np.ndarray:
    """n points of the target for SKR: area-weighted surface samples of a mesh, else its points."""
    if faces is not None and len(faces):
        import trimesh
        pts = trimesh.Trimesh(vertices, faces, process=False).sample(n, seed=seed)
        return np.asarray(pts, np.float32)
    return subsample(np.asarray(vertices, np.float32), n, seed)


def natural_key(s: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", s)]


def load_points_file(path: Path):
    """(points (N, 3), faces or None) from a mesh or point-cloud file, vertex order kept."""
    import trimesh
    try:
        g = trimesh.load(path, process=False, maintain_order=True)
    except Exception as e:
        raise InputError(f"{path}: cannot read ({type(e).__name__}: {e}); is it a valid {path.suffix} file?") from e
    if isinstance(g, trimesh.Scene):
        geoms = list(g.dump()) if hasattr(g, "dump") else list(g.geometry.values())
        if not geoms:
            raise InputError(f"{path}: the file holds no geometry")
        g = geoms[0] if len(geoms) == 1 else trimesh.util.concatenate(geoms)
    faces = np.asarray(g.faces, np.int64) if hasattr(g, "faces") and g.faces is not None and len(g.faces) else None
    return np.asarray(g.vertices, np.float32), faces


def load_source(path, progress=None) -> list[np.ndarray]:
    """The frames of a source as a list of (N_t, 3) float32 arrays.

    ``progress(i, n)``, if given, is called after each file is read.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"source {path} does not exist")
    if path.is_file() and path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as d:
            if "points" not in d:
                raise InputError(f"{path}: an .npz source needs a 'points' array (F, N, 3)")
            pts = d["points"]
        if pts.ndim != 3:
            raise InputError(f"{path}: 'points' must be (F, N, 3), got {pts.shape}")
        return [p for p in pts]
    if not path.is_dir():
        raise InputError(f"source {path}: give a folder of per-frame files or an .npz")
    files = sorted((f for f in path.iterdir() if f.suffix.lower() in FORMATS), key=lambda f: natural_key(f.name))
    if not files:
        raise InputError(f"source folder {path} has no {'/'.join(FORMATS)} files")
    out = []
    for i, f in enumerate(files):
        out.append(load_points_file(f)[0])
        if progress:
            progress(i + 1, len(files))
    return out
