"""The bundled demo of the data engine: one synthetic case and its pictures.

``python -m nets.evaluation.demo --out out/demo`` builds one test case (PLY scans of a
CMU walk on one body, the T-pose target mesh of a very different body, the
ground-truth retarget as ``gt.npz``) and writes picture scenes
(``*.scene.npz``) that ``python -m dev.render out/demo/*.scene.npz`` renders
with Blender's Workbench (``make demo`` runs both).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ..engine.bodies import EXTRA_TEST_BODIES, TEST_BODIES, get_bodies
from ..engine.dataset import build_test_case, motion
from ..engine.synth import ScanConfig, pose_sequence, retarget_root, synthesize_scan
from ..core.skeleton import PARENTS

GREY, RED, BLUE, GREEN = (0.75, 0.75, 0.78), (0.85, 0.1, 0.1), (0.15, 0.35, 0.85), (0.1, 0.6, 0.2)


def write_scene(path: Path, meshes=(), points=(), skeletons=(), resolution=(1600, 800), view="front",
                floor=False) -> Path:
    """Store a picture as plain arrays for :func:`dev.render.render_scene_file`."""
    d = {"n_meshes": len(meshes), "n_points": len(points), "n_skeletons": len(skeletons),
         "resolution": np.array(resolution), "view": np.array(view), "floor": np.array(floor)}
    for i, (v, f, c) in enumerate(meshes):
        d.update({f"mesh{i}_v": np.asarray(v, np.float32), f"mesh{i}_f": np.asarray(f, np.int32),
                  f"mesh{i}_c": np.array(c, np.float32)})
    for i, (v, c, r) in enumerate(points):
        d.update({f"points{i}_v": np.asarray(v, np.float32), f"points{i}_c": np.array(c, np.float32),
                  f"points{i}_r": np.float32(r)})
    for i, (j, p, c) in enumerate(skeletons):
        d.update({f"skeleton{i}_j": np.asarray(j, np.float32), f"skeleton{i}_p": np.array(p, np.int32),
                  f"skeleton{i}_c": np.array(c, np.float32)})
    np.savez_compressed(path, **d)
    return path


def _row(items, gap=0.15, axis=0):
    """Offsets that lay (V, 3) arrays side by side along ``axis``."""
    offs, x = [], 0.0
    for v in items:
        o = np.zeros(3, np.float32)
        o[axis] = x - v[:, axis].min()
        offs.append(o)
        x += v[:, axis].max() - v[:, axis].min() + gap
    return offs


def scene_bodies(out: Path) -> Path:
    bodies = get_bodies(list(TEST_BODIES.values()) + list(EXTRA_TEST_BODIES.values()),
                        list(TEST_BODIES) + list(EXTRA_TEST_BODIES))
    offs = _row([b.vertices for b in bodies])
    return write_scene(out / "test_bodies_tpose.scene.npz",
                       meshes=[(b.vertices + o, b.faces, GREY) for b, o in zip(bodies, offs)],
                       skeletons=[(b.rest_joints + o, PARENTS, RED) for b, o in zip(bodies, offs)],
                       resolution=(2400, 700), floor=True)


def scene_walk(out: Path, clip: str = "07_01", frames=(0, 12, 24, 36, 48, 60)) -> Path:
    """A CMU walk on two very different bodies (ground-truth retarget), seen from the side,
    each frame at its own root position: the walk must go forward (towards -Y)."""
    big, small = get_bodies([TEST_BODIES["tall_heavy_male"], EXTRA_TEST_BODIES["child"]],
                            ["tall_heavy_male", "child"])
    m = motion(clip)
    meshes, skels = [], []
    for k, (body, colour) in enumerate(((big, GREY), (small, (0.8, 0.7, 0.6)))):
        seq = pose_sequence(body, m["rotations"][list(frames)], retarget_root(m["root"][list(frames)], body))
        shift = np.array([0, 0, 0], np.float32) if k == 0 else np.array([0, 0, -big.stature - 0.3], np.float32)
        for v, j in zip(seq.vertices, seq.joints):
            meshes.append((v + shift, body.faces, colour))
            skels.append((j + shift, PARENTS, RED))
    # floor lines for both rows
    return write_scene(out / f"walk_{clip}_two_bodies.scene.npz", meshes=meshes, skeletons=skels,
                       resolution=(2400, 1100), view="side")


def scene_scan(out: Path, case_dir: Path) -> Path:
    """One synthetic scan frame: clean, and with noise + partial visibility."""
    import trimesh
    clean = np.asarray(trimesh.load(case_dir / "source" / "0000.ply", process=False).vertices)
    body = get_bodies([TEST_BODIES["short_thin_female"]], ["short_thin_female"])[0]
    m = motion("07_01")
    seq = pose_sequence(body, m["rotations"][:1], retarget_root(m["root"][:1], body))
    rough = synthesize_scan(seq.vertices[0], body.faces, np.random.default_rng(3),
                            ScanConfig(points=(2048, 2048), noise=0.005, dropout_cameras=2))
    offs = _row([clean, rough], gap=0.3)
    return write_scene(out / "scan_frame.scene.npz",
                       points=[(clean + offs[0], BLUE, 0.006), (rough + offs[1], GREEN, 0.006)],
                       resolution=(1600, 1000))


def scene_rest_joints(out: Path, testset: Path, weights=None) -> Path:
    """The six test bodies in T-pose with their true rest joints (green) and SKR's (red)."""
    import json
    from ..core.inputs import load_points_file
    from ..runtime import Retargeter
    cases = json.loads((testset / "cases.json").read_text())
    items = []
    for c in cases:
        V, F = load_points_file(testset / c["name"] / "target.ply")
        items.append((V, F, np.load(testset / c["name"] / "gt.npz")["rest_joints"], Retargeter(V, F, weights).rest_joints))
    offs = _row([v for v, *_ in items])
    return write_scene(out / "test_bodies_skr_rest_joints.scene.npz",
                       meshes=[(v + o, f, GREY) for (v, f, _, _), o in zip(items, offs)],
                       skeletons=[x for (_, _, g, p), o in zip(items, offs)
                                  for x in ((g + o, PARENTS, GREEN), (p + o, PARENTS, RED))],
                       resolution=(2400, 700), floor=True)


def scene_case(out: Path, case: Path, result: Path, frames=None) -> Path:
    """One test case at four frames: source scan (blue points), truth (green mesh), ours (grey mesh, red
    skeleton), each frame in its own column, the three rows one above the other."""
    import trimesh
    from ..core.inputs import load_source
    r, g = np.load(result), np.load(case / "gt.npz")
    scans = load_source(case / "source")
    faces = trimesh.load(case / "target.ply", process=False).faces
    frames = frames or [int(f) for f in np.linspace(0, len(r["vertices"]) - 1, 4)]
    meshes, points, skels = [], [], []
    for k, f in enumerate(frames):
        off = np.array([1.4 * k - g["root"][f, 0], -g["root"][f, 1], 0], np.float32)
        up = np.array([0, 0, 2.4], np.float32)
        src_off = np.array([1.4 * k - g["source_joints"][f, 0, 0], -g["source_joints"][f, 0, 1], 0], np.float32)
        points.append((scans[f] + src_off + 2 * up, BLUE, 0.006))
        meshes.append((g["vertices"][f] + off + up, faces, (0.55, 0.8, 0.55)))
        meshes.append((r["vertices"][f] + off, faces, GREY))
        skels.append((r["joints"][f] + off, PARENTS, RED))
    return write_scene(out / f"{case.name}.scene.npz", meshes=meshes, points=points, skeletons=skels,
                       resolution=(1800, 2000))


BUNDLED = Path(__file__).resolve().parent.parent / "data" / "demo"


def bundle(out: Path = BUNDLED, frames: int = 40) -> None:
    """Write the bundled demo: scans of CMU walk 07_01 on the short thin body (1024 points a frame,
    PLY) and the tall heavy body's T-pose mesh as the target."""
    import shutil
    src, tgt = get_bodies([TEST_BODIES["short_thin_female"], TEST_BODIES["tall_heavy_male"]],
                          ["short_thin_female", "tall_heavy_male"])
    tmp = out.parent / (out.name + ".tmp")
    build_test_case(tmp, "07_01", src, tgt, frames, np.random.default_rng(11), ScanConfig(points=(1024, 1024)))
    (tmp / "gt.npz").unlink()
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)


def scene_preview(result: Path, source: Path, out: Path, frames=(0, 13, 26, 39)) -> Path:
    """Source scans (blue points) above the retargeted target (grey mesh, red skeleton) at a few frames."""
    import trimesh
    from ..core.inputs import load_source
    r = np.load(result)
    scans = load_source(source)
    tm = trimesh.load(source.parent / "target.ply", process=False)
    frames = [f for f in frames if f < len(r["vertices"])]
    meshes, points, skels = [], [], []
    for k, f in enumerate(frames):
        off = np.array([1.3 * k - r["root"][f, 0], -r["root"][f, 1], 0], np.float32)
        meshes.append((r["vertices"][f] + off, tm.faces, GREY))
        skels.append((r["joints"][f] + off, PARENTS, RED))
        points.append((scans[f] + off + np.array([0, 0, 2.6], np.float32) - [0, 0, 0], BLUE, 0.006))
    return write_scene(out, meshes=meshes, points=points, skeletons=skels, resolution=(1800, 1400))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.demo", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/demo"))
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--bundle", action="store_true", help="rewrite the bundled demo sequence in nets/data/demo")
    ap.add_argument("--pictures", nargs="*", default=None, help="test cases (after the evaluation): the rest-joint "
                    "picture of the test bodies and a source/truth/ours picture of each named case")
    ap.add_argument("--preview", type=Path, default=None, help="a retarget result .npz: write its preview scene")
    ap.add_argument("--weights", type=Path, default=None, help="with --pictures: a weights folder other than the "
                    "shipped one (its evaluation's results, `evaluate --weights` of the same folder, are read)")
    a = ap.parse_args(argv)
    if a.bundle:
        bundle()
        print(f"wrote {BUNDLED}")
        return
    if a.pictures:
        from ..engine.bodies import cache_dir
        from .evaluate import work_folder
        testset, ev = cache_dir() / "testset", work_folder("compact", a.weights)
        a.out.mkdir(parents=True, exist_ok=True)
        print(f"scene: {scene_rest_joints(a.out, testset, a.weights)}")
        for name in a.pictures:
            print(f"scene: {scene_case(a.out, testset / name, ev / f'{name}.npz')}")
        return
    if a.preview:
        print(f"scene: {scene_preview(a.preview, BUNDLED / 'source', a.out / 'preview.scene.npz')}")
        return
    t0 = time.time()
    a.out.mkdir(parents=True, exist_ok=True)
    src, tgt = get_bodies([TEST_BODIES["short_thin_female"], TEST_BODIES["tall_heavy_male"]],
                          ["short_thin_female", "tall_heavy_male"])
    case = a.out / "case_07_01"
    build_test_case(case, "07_01", src, tgt, a.frames, np.random.default_rng(0))
    print(f"case: {case} ({a.frames} PLY scans, target.ply, gt.npz)")
    for s in (scene_bodies(a.out), scene_walk(a.out), scene_scan(a.out, case)):
        print(f"scene: {s}")
    print(f"demo data built in {time.time() - t0:.1f} s")


if __name__ == "__main__":
    main()
