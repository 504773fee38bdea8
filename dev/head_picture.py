"""A picture of the target's head seen from above: the truth, ours without the head's turn, ours with it.

    python -m dev.head_picture CASE_DIR BEFORE.npz AFTER.npz OUT.png [--frames 20 60 100]

CASE_DIR is a test or validation case (``target.ply``, ``gt.npz``); BEFORE and AFTER are the command's outputs
on it (``python -m nets.retarget``) with two settings, say without and with ``runtime.json``'s ``head_twist``.
For each frame asked, a row: the head's vertices (those the true weights give most to the head), each copy
moved to its own head joint and seen from above, the face toward the bottom of the picture: truth (green),
before (grey), after (blue); a red mark on each at the tip of the nose (the head's most forward vertex at rest). Rendered with the bpy module (dev.render).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from nets.core.inputs import load_points_file
from nets.runtime.head import HEAD

from .render import render

COLOURS = ((0.35, 0.7, 0.35), (0.6, 0.6, 0.6), (0.3, 0.5, 0.85))


def top_down(v: np.ndarray) -> np.ndarray:
    """(x, y, z) -> (x, -z, y): the front camera of dev.render then looks down on the head (its face, -Y, at the
    bottom of the picture)."""
    return np.stack([v[..., 0], -v[..., 2], v[..., 1]], -1)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m dev.head_picture", description=__doc__.splitlines()[0])
    ap.add_argument("case", type=Path)
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--frames", type=int, nargs="+", default=[20, 60, 100])
    a = ap.parse_args(argv)
    V, F = load_points_file(a.case / "target.ply")
    g = dict(np.load(a.case / "gt.npz"))
    outs = [dict(np.load(p)) for p in (a.before, a.after)]
    keep = g["weights"].argmax(1) == HEAD
    faces = np.asarray(F)[keep[np.asarray(F)].all(1)]
    index = -np.ones(len(V), int)
    index[keep] = np.arange(keep.sum())
    faces = index[faces]
    nose = int(np.flatnonzero(keep)[np.argmin(V[keep, 1])])     # the head's most forward vertex at rest (faces -Y)
    meshes, marks, step = [], [], 0.35
    frames = [f for f in a.frames if f < len(g["vertices"])]
    for row, f in enumerate(frames):
        for col, (verts, joints) in enumerate([(g["vertices"], g["joints"])] + [(o["vertices"], o["joints"]) for o in outs]):
            shift = [col * step, 0, -row * step]
            v = verts[f][keep] - joints[f, HEAD]
            meshes.append((top_down(v) + shift, faces, COLOURS[col]))
            marks.append(top_down(verts[f][nose] - joints[f, HEAD]) + shift - [0, 0.3, 0])   # above the head
    a.out.parent.mkdir(parents=True, exist_ok=True)
    render(str(a.out), meshes=meshes, points=[(np.array(marks), (0.85, 0.2, 0.2), 0.012)],
           resolution=(900, 300 * len(frames)))
    print(f"wrote {a.out}: frames {frames}, columns truth, before, after")


if __name__ == "__main__":
    main()
