"""Workbench pictures of bodies, skeletons and point clouds from numpy arrays.

Used for the pictures in ``docs/`` and the demo preview; runs in Blender or with
the ``bpy`` module headless (``python -m addon.render`` is not a command: call
:func:`render` from a script). Geometry is built in one mesh per colour through
``foreach_set``; points and joints are drawn as small octahedra, bones as thin
prisms, so everything shows in the Workbench engine.
"""
from __future__ import annotations

import math

import numpy as np

_OCTA_V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float32)
_OCTA_F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])


def octahedra(centres: np.ndarray, radius: float):
    """Vertices and triangles of one octahedron per centre (N, 3)."""
    n = len(centres)
    v = (centres[:, None, :] + radius * _OCTA_V[None]).reshape(-1, 3)
    f = (_OCTA_F[None] + 6 * np.arange(n)[:, None, None]).reshape(-1, 3)
    return v, f


def segments(a: np.ndarray, b: np.ndarray, radius: float):
    """A thin square prism from each a[i] to b[i]."""
    d = b - a
    length = np.linalg.norm(d, axis=1, keepdims=True).clip(1e-9)
    d = d / length
    ref = np.where(np.abs(d[:, 2:3]) < 0.9, [[0, 0, 1.0]], [[1.0, 0, 0]])
    u = np.cross(d, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(d, u)
    corners = [u * radius, w * radius, -u * radius, -w * radius]
    v = np.concatenate([np.stack([a + c for c in corners], 1), np.stack([b + c for c in corners], 1)], 1)
    quad = np.array([[0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    f = quad[None] + 8 * np.arange(len(a))[:, None, None]
    return v.reshape(-1, 3), f.reshape(-1, 3)


def add_mesh(name: str, vertices: np.ndarray, faces: np.ndarray, color):
    """A mesh object from numpy arrays (bulk ``foreach_set``), coloured for Workbench."""
    import bpy
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(vertices))
    me.vertices.foreach_set("co", np.ascontiguousarray(vertices, np.float32).ravel())
    faces = np.asarray(faces, np.int32)
    me.loops.add(faces.size)
    me.loops.foreach_set("vertex_index", faces.ravel())
    me.polygons.add(len(faces))
    me.polygons.foreach_set("loop_start", (3 * np.arange(len(faces))).astype(np.int32))
    me.update()
    ob = bpy.data.objects.new(name, me)
    ob.color = (*color, 1.0)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def skeleton_geometry(joints: np.ndarray, parents, radius: float = 0.018):
    jv, jf = octahedra(joints, radius)
    kids = [j for j, p in enumerate(parents) if p >= 0]
    sv, sf = segments(joints[[parents[j] for j in kids]], joints[kids], radius * 0.4)
    return np.concatenate([jv, sv]), np.concatenate([jf, sf + len(jv)])


def render(path: str, meshes=(), points=(), skeletons=(), resolution=(1600, 800), margin: float = 0.08,
           view: str = "front", floor: bool = False) -> None:
    """Render a front (or side) orthographic Workbench picture to ``path``.

    Args:
        meshes: iterable of (vertices (V, 3), faces (T, 3), rgb) tuples.
        points: iterable of (points (N, 3), rgb, radius) tuples.
        skeletons: iterable of (joints (22, 3), parents, rgb) tuples.
        floor: draw the ground plane z = 0 (seen edge-on from the front or side).
    """
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    allv = []
    for i, (v, f, c) in enumerate(meshes):
        add_mesh(f"mesh{i}", v, f, c)
        allv.append(v)
    for i, (p, c, r) in enumerate(points):
        v, f = octahedra(np.asarray(p, np.float32), r)
        add_mesh(f"points{i}", v, f, c)
        allv.append(p)
    for i, (j, parents, c) in enumerate(skeletons):
        v, f = skeleton_geometry(np.asarray(j, np.float32), parents)
        ob = add_mesh(f"skeleton{i}", v, f, c)
        ob.show_in_front = True
        allv.append(j)
    allv = np.concatenate(allv)
    lo, hi = allv.min(0), allv.max(0)
    centre = (lo + hi) / 2
    cam_data = bpy.data.cameras.new("cam")
    cam_data.type = "ORTHO"
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    aspect = resolution[0] / resolution[1]
    if view == "front":   # looking along +Y at the body's front (faces -Y)
        cam.location = (centre[0], lo[1] - 10, centre[2])
        cam.rotation_euler = (math.pi / 2, 0, 0)
        w, h = hi[0] - lo[0], hi[2] - lo[2]
    else:                 # from the body's left (+X), looking along -X
        cam.location = (hi[0] + 10, centre[1], centre[2])
        cam.rotation_euler = (math.pi / 2, 0, math.pi / 2)
        w, h = hi[1] - lo[1], hi[2] - lo[2]
    if floor:
        add_mesh("floor", np.array([[lo[0] - 1, lo[1] - 1, 0], [hi[0] + 1, lo[1] - 1, 0], [hi[0] + 1, hi[1] + 1, 0],
                                    [lo[0] - 1, hi[1] + 1, 0]], np.float32) + [0, 0, -0.002],
                 np.array([[0, 1, 2], [0, 2, 3]]), (0.55, 0.6, 0.55))
    cam_data.ortho_scale = max(w, h * aspect) * (1 + 2 * margin)
    cam_data.clip_end = 100
    scene.camera = cam
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "OBJECT"
    scene.display.shading.show_xray = False
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.film_transparent = False
    world = bpy.data.worlds.new("w")
    scene.world = world
    world.color = (1, 1, 1)
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)


def render_scene_file(scene_path: str, png_path: str | None = None) -> str:
    """Render a scene written by :func:`nets.demo.write_scene` (an ``.npz``)."""
    with np.load(scene_path, allow_pickle=False) as d:
        n = {k: int(d[f"n_{k}"]) for k in ("meshes", "points", "skeletons")}
        meshes = [(d[f"mesh{i}_v"], d[f"mesh{i}_f"], tuple(d[f"mesh{i}_c"])) for i in range(n["meshes"])]
        points = [(d[f"points{i}_v"], tuple(d[f"points{i}_c"]), float(d[f"points{i}_r"])) for i in range(n["points"])]
        skels = [(d[f"skeleton{i}_j"], d[f"skeleton{i}_p"].tolist(), tuple(d[f"skeleton{i}_c"]))
                 for i in range(n["skeletons"])]
        png_path = png_path or str(scene_path).replace(".scene.npz", ".png")
        render(png_path, meshes, points, skels, tuple(int(x) for x in d["resolution"]), view=str(d["view"]),
               floor=bool(d["floor"]))
    return png_path


if __name__ == "__main__":
    import sys
    for f in sys.argv[1:]:
        print("rendered", render_scene_file(f))
