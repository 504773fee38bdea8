"""Benchmark of the Blender side alone: armature, vertex groups and keyframes of a 1000-frame
result on a 14k-vertex target, next to Blender's own "With Automatic Weights" parenting.

    python -m dev.bench_blender out/demo/case_07_01 [--frames 1000] [--out docs/benchmark_blender.md]

Inputs come from a test case folder (``target.ply`` and ``gt.npz``: rest joints, ground-truth
weights pruned like SKIN's, rotations tiled to the frame count).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

# a development tool run from the repository (not shipped in the zip); nets is used through the
# extension package the headless loader registers (scan_retarget.nets), so it is loaded once

def main(argv=None) -> None:
    import sys
    import bpy
    import trimesh
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "ops"))
    from headless import load_extension   # this checkout as the scan_retarget package
    load_extension()
    from scan_retarget.addon.armature import animate, bind, build_armature, write_vertex_groups
    from scan_retarget.addon.scan_io import mesh_from_arrays
    from scan_retarget.nets.core.skeleton import JOINT_NAMES, PARENTS
    from scan_retarget.nets.runtime.networks import prune_weights as prune
    ap = argparse.ArgumentParser(prog="python -m dev.bench_blender")
    ap.add_argument("case", type=Path)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--out", type=Path, default=Path("docs/benchmark_blender.md"))
    a = ap.parse_args(argv)
    g = np.load(a.case / "gt.npz")
    tm = trimesh.load(a.case / "target.ply", process=False)
    V, F = np.asarray(tm.vertices, np.float32), np.asarray(tm.faces, np.int32)
    reps = int(np.ceil(a.frames / len(g["rotations"])))
    rot = np.tile(g["rotations"], (reps, 1, 1))[:a.frames]
    root = np.tile(g["root"], (reps, 1))[:a.frames]
    W = prune(g["weights"])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ctx = bpy.context
    obj = bpy.data.objects.new("target", mesh_from_arrays("target", V, F))
    ctx.scene.collection.objects.link(obj)
    t = {}
    t0 = time.perf_counter()
    rig = build_armature(ctx, "target_rig", g["rest_joints"], JOINT_NAMES, PARENTS)
    t["armature_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    calls = write_vertex_groups(obj, W, JOINT_NAMES)
    t["vertex_groups_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    bind(obj, rig)
    animate(rig, JOINT_NAMES, rot, root, g["rest_joints"], 1)
    t["keyframes_s"] = time.perf_counter() - t0
    t["total_s"] = t["armature_s"] + t["vertex_groups_s"] + t["keyframes_s"]
    # Blender's own automatic weights on the same mesh and armature (bone heat)
    obj2 = bpy.data.objects.new("target_auto", mesh_from_arrays("target_auto", V, F))
    ctx.scene.collection.objects.link(obj2)
    rig2 = build_armature(ctx, "auto_rig", g["rest_joints"], JOINT_NAMES, PARENTS)
    for o in ctx.view_layer.objects:
        o.select_set(False)
    obj2.select_set(True)
    rig2.select_set(True)
    ctx.view_layer.objects.active = rig2
    t0 = time.perf_counter()
    bpy.ops.object.parent_set(type="ARMATURE_AUTO")
    t["automatic_weights_s"] = time.perf_counter() - t0
    res = {"frames": a.frames, "vertices": int(len(V)), "vg_add_calls": calls,
           "keyframes": int(a.frames * (22 * 4 + 3)), **{k: round(v, 3) for k, v in t.items()},
           "blender": bpy.app.version_string}
    text = (f"## Blender side: {a.frames} frames on a {len(V)}-vertex target\n\n"
            f"Command: `python -m dev.bench_blender {a.case}`; bpy {res['blender']}; "
            f"{res['keyframes']} keyframes, {calls} `vg.add` calls.\n\n"
            "| step | seconds |\n|---|---:|\n"
            f"| armature (22 bones) | {t['armature_s']:.3f} |\n| vertex groups (pruned SKIN weights) | "
            f"{t['vertex_groups_s']:.3f} |\n| modifier + action, every frame keyed | {t['keyframes_s']:.3f} |\n"
            f"| **total** | **{t['total_s']:.3f}** |\n| Blender's Parent > With Automatic Weights (same mesh "
            f"and armature, weights only) | {t['automatic_weights_s']:.3f} |\n")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    a.out.with_suffix(".json").write_text(json.dumps(res, indent=1))
    print(text)


if __name__ == "__main__":
    main()
