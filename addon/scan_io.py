"""Scan sequences and targets as Blender data, from the numpy arrays of ``nets.scanfiles``.

A source sequence is kept compact: all frames packed in one float32 array
(sum of N_t, 3) with frame offsets, held in memory once per source path, and
shown by one point-cloud mesh object whose vertices follow the current frame
(``frame_change_post``). The object stores the source path, so a reopened
file reloads the sequence on demand.
"""
from __future__ import annotations

import numpy as np

try:
    from bpy.app.handlers import persistent
except ImportError:  # outside Blender
    def persistent(f):
        return f

SOURCE_KEY = "scan_retarget_source"
START_KEY = "scan_retarget_frame_start"
_SEQUENCES: dict[str, "PackedSequence"] = {}


class PackedSequence:
    """All scans of a sequence in one (sum N_t, 3) float32 array with offsets (F+1,)."""

    def __init__(self, scans):
        self.offsets = np.cumsum([0] + [len(s) for s in scans]).astype(np.int64)
        self.points = np.concatenate([np.asarray(s, np.float32) for s in scans]) if scans else np.zeros((0, 3), np.float32)

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def frame(self, i: int) -> np.ndarray:
        return self.points[self.offsets[i]:self.offsets[i + 1]]

    def frames(self) -> list[np.ndarray]:
        return [self.frame(i) for i in range(len(self))]


def load_sequence(path: str, wm=None) -> PackedSequence:
    """Read (or reuse) a source sequence, showing progress on the window manager ``wm`` if given;
    raises ``nets.scanfiles.InputError`` on bad input."""
    from ..nets.scanfiles import load_source
    seq = _SEQUENCES.get(path)
    if seq is None:
        if wm is not None:
            wm.progress_begin(0, 100)
        try:
            seq = PackedSequence(load_source(path, (lambda i, n: wm.progress_update(100 * i // n)) if wm else None))
        finally:
            if wm is not None:
                wm.progress_end()
        _SEQUENCES[path] = seq
    return seq


def forget_sequences() -> None:
    _SEQUENCES.clear()


def mesh_from_arrays(name: str, vertices: np.ndarray, faces: np.ndarray | None = None):
    """A mesh datablock from numpy arrays through ``foreach_set``, vertex order kept."""
    import bpy
    me = bpy.data.meshes.new(name)
    set_vertices(me, vertices)
    if faces is not None and len(faces):
        faces = np.asarray(faces, np.int32)
        me.loops.add(faces.size)
        me.loops.foreach_set("vertex_index", faces.ravel())
        me.polygons.add(len(faces))
        me.polygons.foreach_set("loop_start", (faces.shape[1] * np.arange(len(faces))).astype(np.int32))
    me.update()
    return me


def set_vertices(me, vertices: np.ndarray) -> None:
    if len(me.vertices) != len(vertices):
        me.clear_geometry()
        me.vertices.add(len(vertices))
    me.vertices.foreach_set("co", np.ascontiguousarray(vertices, np.float32).ravel())
    me.update()


def show_frame(obj, scene) -> None:
    seq = _SEQUENCES.get(obj.get(SOURCE_KEY, ""))
    if seq is None or len(seq) == 0:
        return
    i = int(np.clip(scene.frame_current - int(obj.get(START_KEY, 1)), 0, len(seq) - 1))
    if obj.get("scan_retarget_shown") != i:
        set_vertices(obj.data, seq.frame(i))
        obj["scan_retarget_shown"] = i


@persistent
def frame_change_handler(scene, depsgraph=None) -> None:
    for obj in scene.objects:
        if SOURCE_KEY in obj and obj.type == "MESH":
            if obj[SOURCE_KEY] not in _SEQUENCES:
                try:
                    load_sequence(obj[SOURCE_KEY])
                except Exception:  # the files moved: leave the object as it is
                    continue
            show_frame(obj, scene)
