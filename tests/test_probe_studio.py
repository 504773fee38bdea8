"""Inputs found wrong by a probe of studio input (2026-12-25): real 4D-capture output fed to the command.

Mesh frames read by their vertices (where the exporter put them, not spread over the surface: a wrong result
that changed with the vertex order, and 200,000-vertex frames held whole), binary PLY files whose faces mix
triangles and quads (unreadable, or called cut short), Draco-compressed glb files (read as zeros, refused with
a message about something else), an object or a second person beside the body in the scans (a wrong result
without a word), and a folder holding each frame in two formats (read twice over, at half the speed).
The command runs in-process (``tests/test_bad_inputs.py``'s harness).
"""
import importlib.util
import json
import struct

import numpy as np
import pytest
import trimesh

from nets.core.checks import apart_points
from nets.core.inputs import SCAN_POINTS, InputError, check_ply, load_points_file, open_source, scan_points
from test_bad_inputs import DEMO, ROOT, demo, job, ok, refused, run, save_target, weights, work  # noqa: F401


def _frames(folder, meshes):
    folder.mkdir()
    for i, m in enumerate(meshes):
        m.export(folder / f"{i:04d}.ply")
    return folder


def _walk(demo, n=6, step=0.02):
    """The demo target (a T-pose mesh whose head and hands hold most of its vertices) moved along -Y, n frames."""
    _, V, F = demo
    return [trimesh.Trimesh(V + [0, -step * i, 0], F, process=False) for i in range(n)]


# ----------------------------------------------------------------------------------------------- mesh frames

def test_mesh_frames_are_read_by_their_surface(capsys, weights, work, demo):
    """Mesh frames give the joints of their surface, whatever the order of their vertices. Read by its vertices,
    the same meshes with the vertices in another order came out 20 cm apart in the probe, and 12 cm from the
    surface's samples."""
    meshes = _walk(demo)
    _frames(work / "mesh", meshes)
    rng = np.random.default_rng(3)
    shuffled = []
    for m in meshes:
        p = rng.permutation(len(m.vertices))
        inv = np.empty_like(p)
        inv[p] = np.arange(len(p))
        shuffled.append(trimesh.Trimesh(m.vertices[p], inv[m.faces], process=False))
    _frames(work / "shuffled", shuffled)
    _frames(work / "sampled", [trimesh.PointCloud(np.asarray(m.sample(SCAN_POINTS, seed=i), np.float32))
                               for i, m in enumerate(meshes)])
    for name in ("mesh", "shuffled", "sampled"):
        ok(capsys, weights, *job(work, source=name, out=f"{name}.npz"))
    with np.load(work / "mesh.npz") as a, np.load(work / "shuffled.npz") as b, np.load(work / "sampled.npz") as c:
        np.testing.assert_allclose(b["joints"], a["joints"], atol=1e-4)
        assert np.linalg.norm(a["source_joints"] - c["source_joints"], axis=-1).mean() < 0.03


def test_scan_points_area_weighted_and_capped():
    """A mesh's samples fall on its faces by area; a point cloud of more than SCAN_POINTS points is cut to that
    many (a seeded subset), one of fewer is kept whole; a large mesh frame reads as SCAN_POINTS points."""
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [3, 0, 1], [6, 0, 1], [3, 2, 1]], np.float32)  # areas 0.5, 3
    P = scan_points(V, np.array([[0, 1, 2], [3, 4, 5]]), 20000, seed=1)
    assert P.shape == (20000, 3)
    assert abs((P[:, 2] > 0.5).mean() - 3 / 3.5) < 0.01
    cloud = np.random.default_rng(0).random((20000, 3)).astype(np.float32)
    Q = scan_points(cloud, None, seed=2)
    assert len(Q) == SCAN_POINTS and len(np.unique(Q, axis=0)) == SCAN_POINTS
    assert np.isin(Q.view("V12"), cloud.view("V12")).all()
    np.testing.assert_array_equal(scan_points(cloud[:500], None), cloud[:500])


def test_large_mesh_frames_are_not_held_whole(tmp_path, demo):
    """A chunk of frames held every vertex of every frame (2.4 MB a frame of 200,000 vertices: 1.2 GB peak for
    300 frames in the probe); now each frame is SCAN_POINTS points of its surface, the same on every read."""
    _, V, F = demo
    big = trimesh.Trimesh(*trimesh.remesh.subdivide(V, F), process=False)          # 54,848 vertices
    _frames(tmp_path / "big", [big, big])
    src = open_source(tmp_path / "big")
    first, again = next(iter(src.chunks(2))), next(iter(src.chunks(2)))
    assert [len(p) for p in first] == [SCAN_POINTS, SCAN_POINTS]
    np.testing.assert_array_equal(first[0], again[0])
    assert not np.array_equal(first[0], first[1])          # each frame its own samples (seeded by its index)


# ----------------------------------------------------------------------------------------------- PLY polygons

def _ply(path, V, polys, little=True):
    """A binary PLY with faces of any number of corners (as Blender's PLY exporter writes quads and triangles)."""
    e = "<" if little else ">"
    head = (f"ply\nformat binary_{'little' if little else 'big'}_endian 1.0\nelement vertex {len(V)}\n"
            "property float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\n"
            f"property uchar blue\nelement face {len(polys)}\nproperty list uchar int vertex_indices\nend_header\n")
    rows = np.zeros(len(V), [("p", e + "f4", 3), ("c", "u1", 3)])
    rows["p"] = V
    body = b"".join(struct.pack(f"{e}B{len(f)}i", len(f), *f) for f in polys)
    path.write_bytes(head.encode() + rows.tobytes() + body)
    return path


def _quads(F):
    """The demo's triangles, every other one written as a quad of its corners with the last repeated (the same
    surface, split back into the triangle and one of no area)."""
    return [list(f) + [f[2]] if i % 2 else list(f) for i, f in enumerate(F.tolist())]


@pytest.mark.parametrize("little", [True, False])
def test_binary_ply_of_triangles_and_quads(capsys, weights, work, demo, little):
    """trimesh takes the first face's corner count for every face: a file of triangles and quads could not be read
    ("is it a valid .ply file?"), and one whose first face is a quad was called cut short. Now both are read, the
    polygons split into triangles in the file's order, and the target's result is the plain file's."""
    _, V, F = demo
    polys = _quads(F)
    _ply(work / "mixed.ply", V, polys, little)
    _ply(work / "quad_first.ply", V, [polys[1]] + polys[:1] + polys[2:], little)
    for name in ("mixed.ply", "quad_first.ply"):
        check_ply(work / name, name)
        P, T = load_points_file(work / name)
        np.testing.assert_array_equal(P, V)
        assert len(T) == len(F) + len(F) // 2
    P, T = load_points_file(work / "mixed.ply")
    np.testing.assert_array_equal(T[0::3], F[0::2])         # triangle, then a quad's two triangles, in order
    ok(capsys, weights, *job(work, out="plain.npz"))
    ok(capsys, weights, *job(work, target="mixed.ply", out="mixed.npz"))
    with np.load(work / "plain.npz") as a, np.load(work / "mixed.npz") as b:
        np.testing.assert_allclose(b["rest_joints"], a["rest_joints"], atol=1e-5)


def test_binary_ply_of_quads_cut_short_is_refused(work, demo):
    _, V, F = demo
    path = _ply(work / "mixed.ply", V, _quads(F))
    path.write_bytes(path.read_bytes()[:-1000])
    with pytest.raises(InputError, match="cut short: its header promises 27420 faces, the file holds"):
        check_ply(path, "mixed.ply")


# ----------------------------------------------------------------------------------------------- glb

def _draco(mesh, path):
    """A glb laid out as a Draco-compressed one (the extension required, the accessors without buffer views)."""
    b = mesh.export(file_type="glb")
    n = struct.unpack("<I", b[12:16])[0]
    doc, rest = json.loads(b[20:20 + n]), b[20 + n:]
    prim = doc["meshes"][0]["primitives"][0]
    doc["extensionsUsed"] = doc["extensionsRequired"] = ["KHR_draco_mesh_compression"]
    prim["extensions"] = {"KHR_draco_mesh_compression": {"bufferView": 0, "attributes": {"POSITION": 0}}}
    for k in [*prim["attributes"].values(), prim["indices"]]:
        doc["accessors"][k].pop("bufferView", None)
        doc["accessors"][k].pop("byteOffset", None)
    j = json.dumps(doc).encode()
    j += b" " * (-len(j) % 4)
    body = struct.pack("<II", len(j), 0x4E4F534A) + j + rest
    path.write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body)
    return path


def test_draco_glb_is_refused_by_name(capsys, weights, work, demo):
    """trimesh read a Draco mesh (without the DracoPy package) as zeros: the target was refused as "every face has
    zero area" and a source as "0 units across". Now the compression is named, with what to do."""
    if importlib.util.find_spec("DracoPy") is not None:
        pytest.skip("DracoPy is installed: trimesh decodes Draco")
    _, V, F = demo
    _draco(trimesh.Trimesh(V, F, process=False), work / "target.glb")
    line = refused(capsys, weights, *job(work, target="target.glb"), match="Draco-compressed")
    assert "export it without compression" in line
    (work / "glb").mkdir()
    for i in range(3):
        _draco(trimesh.Trimesh(V + [0, -0.02 * i, 0], F, process=False), work / "glb" / f"{i:04d}.glb")
    refused(capsys, weights, *job(work, source="glb"), match="0000.glb: the mesh is Draco-compressed")


# ----------------------------------------------------------------------------------------------- objects apart

def _ball(p, rng, radius=0.3, n=200, off=0.9):
    c = np.median(p, 0) + [off, 0, 0]
    c[2] = radius
    d = rng.normal(size=(n, 3))
    return np.concatenate([p, c + radius * d / np.linalg.norm(d, axis=1, keepdims=True)]).astype(np.float32)


def test_object_beside_the_body_is_refused_or_dropped(capsys, weights, work, demo):
    """A ball beside the body (200 points by its 1,024) moved the joints half a metre without a word; now it is
    refused, naming the option, and with --keep-largest-island dropped: the result is the scans' without it."""
    rng = np.random.default_rng(0)
    scans = demo[0][:6]
    np.savez(work / "ball.npz", points=np.stack([_ball(p, rng) for p in scans]))
    line = refused(capsys, weights, *job(work, source="ball.npz"), match="lie in parts apart from the body")
    assert "--keep-largest-island" in line
    err = ok(capsys, weights, *job(work, source="ball.npz", out="kept.npz"), "--keep-largest-island")
    assert "parts apart from the body in 6 frame(s)" in err
    ok(capsys, weights, *job(work, out="clean.npz"))
    with np.load(work / "kept.npz") as a, np.load(work / "clean.npz") as b:
        np.testing.assert_allclose(a["joints"], b["joints"], atol=1e-5)


def test_object_on_a_floor_is_told_once_the_floor_is_dropped(capsys, weights, work, demo):
    """A floor joins a ball standing on it to the feet: the floor was dropped, the ball kept, the joints 52 cm off
    in the probe. Now the frames looked at for the floor are looked at again without it."""
    rng = np.random.default_rng(0)
    scans = demo[0][:6]
    # a floor 1.6 m across under each frame (at 2 m, wider than the 1.35 m body is tall, the command reads the
    # scans as Y-up when the floor's Y extent is the larger: a defect of the floor's handling, not this test's)
    floors = [np.c_[rng.uniform(-0.8, 0.8, (300, 2)) + np.median(p[:, :2], 0),
                    rng.normal(0, 0.002, 300) + p[:, 2].min()] for p in scans]
    np.savez(work / "ball.npz", points=np.stack([np.concatenate([_ball(p, rng), f]) for p, f in zip(scans, floors)]))
    np.savez(work / "floor.npz",
             points=np.stack([np.concatenate([p, f]) for p, f in zip(scans, floors)]).astype(np.float32))
    refused(capsys, weights, *job(work, source="ball.npz"), match="lie in parts apart from the body")
    err = ok(capsys, weights, *job(work, source="ball.npz", out="kept.npz"), "--keep-largest-island")
    assert "a floor is in the scans" in err and "parts apart from the body" in err
    ok(capsys, weights, *job(work, source="floor.npz", out="floor_only.npz"))
    with np.load(work / "kept.npz") as a, np.load(work / "floor_only.npz") as b:     # the ball's points dropped,
        assert np.linalg.norm(a["joints"] - b["joints"], axis=-1).mean() < 0.01     # those the floor kept aside


def test_second_person_is_refused(capsys, weights, work, demo):
    """Two people a metre apart: 65 cm off in the probe, without a word; now refused, with the option too."""
    scans = demo[0][:6]
    np.savez(work / "two.npz", points=np.concatenate([scans, scans + [1.0, 0.3, 0]], 1))
    for extra in ((), ("--keep-largest-island",)):
        refused(capsys, weights, *job(work, source="two.npz"), *extra, match="holds more than one body")


def test_no_parts_apart_in_the_demo_scans(demo):
    assert not any(apart_points(p)[0].any() for p in demo[0])


@pytest.mark.parametrize("n", [64, 128, 256])
def test_sparse_scans_are_one_part(demo, n):
    """A body read from few points is still one part: with the grid at 1/20 of its size whatever the points (as a
    target's islands are told), 128-point scans fell apart in 380 of 923 validation frames and a source of them would
    have been refused (a review's scratch count); the cell now grows as the points thin out (APART_SPACING)."""
    from nets.core.inputs import subsample
    assert not [t for t, p in enumerate(demo[0]) if apart_points(subsample(p, n, t))[0].any()]


# ----------------------------------------------------------------------------------------------- the folder

def test_same_frame_in_two_formats_is_refused(capsys, weights, work):
    """0000.obj beside 0000.ply: every frame was read twice, the motion at half its speed, without a note."""
    for f in sorted((work / "frames").glob("*.ply")):
        trimesh.load(f).export(f.with_suffix(".obj"))
    refused(capsys, weights, *job(work, source="frames"), match="holds the same frame in more than one format")


def test_floor_wider_than_the_body_is_tall_keeps_z_up(capsys, weights, work, demo):
    """A floor 2.4 m across under the 1.35 m demo body made the scans widest along Y: the command read them as Y-up
    (with a note that said so) and the joints came out about 2.3 m off. Now a floor read with Z up keeps Z up, is
    dropped, and the result is near the scans' without it."""
    scans = demo[0][:6]
    for half in (0.8, 1.2):         # 1.6 m across (read as Z-up before too) and 2.4 m
        rng = np.random.default_rng(0)
        floors = [np.c_[rng.uniform(-half, half, (600, 2)) + np.median(p[:, :2], 0),
                        rng.normal(0, 0.002, 600) + p[:, 2].min()] for p in scans]
        np.savez(work / f"floor{half}.npz",
                 points=np.stack([np.concatenate([p, f]) for p, f in zip(scans, floors)]).astype(np.float32))
    ok(capsys, weights, *job(work, source="floor0.8.npz", out="narrow.npz"))
    err = ok(capsys, weights, *job(work, source="floor1.2.npz", out="wide.npz"))
    assert "read as Y-up" not in err and "a floor is in the scans" in err and "read with Z up, under its floor" in err
    with np.load(work / "wide.npz") as a, np.load(work / "narrow.npz") as b:    # the floor dropped either way
        assert np.linalg.norm(a["joints"] - b["joints"], axis=-1).mean() < 0.01


def test_parts_apart_looked_for_in_every_fourth_frame(demo):
    """The rule costs about 1.5 ms a frame, so a batch is looked at in every 4th frame and, once one shows a part
    apart, in all of its frames: an object in frames 3 to 6 is counted in each of them, as frame by frame."""
    from nets.core.checks import tell_frame, tell_frames
    rng = np.random.default_rng(0)
    frames = [(_ball(p, rng) if 3 <= t <= 6 else p) for t, p in enumerate(demo[0][:8])]
    told = tell_frames(frames)
    assert [t[2] for t in told] == [tell_frame(p)[2] for p in frames]
    assert [t[2] > 0 for t in told] == [3 <= t <= 6 for t in range(8)]
    clean = tell_frames(list(demo[0][:8]))
    assert all(t[2] == 0 for t in clean)
