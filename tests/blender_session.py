"""Run inside a bpy process (see test_blender_extension.py): install the built zip in an
isolated user folder, drive the operators, export and re-import, and print a JSON report."""
import json
import os
import sys
import traceback
from pathlib import Path

import bpy
import numpy as np

zip_path, case, work = (Path(a) for a in sys.argv[sys.argv.index("--") + 1:][:3])
R = {}


def frames_of(obj):
    ad = obj.animation_data
    return tuple(ad.action.frame_range) if ad and ad.action else None


def evaluated_vertices(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    me = ev.to_mesh()
    V = np.zeros(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", V)
    M = np.array(ev.matrix_world)
    ev.to_mesh_clear()
    return V.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]


def op_error(fn, **kw):
    """Call an operator that must fail: returns (cancelled, message), and whether the scene kept its objects."""
    before = sorted(o.name for o in bpy.data.objects)
    try:
        res = fn(**kw)
        cancelled, msg = "CANCELLED" in res, ""
    except RuntimeError as e:
        cancelled, msg = True, str(e)
    return {"cancelled": cancelled, "message": msg, "scene_unchanged": before == sorted(o.name for o in bpy.data.objects)}


try:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo="user_default", enable_on_install=True)
    R["operators"] = sorted(n for n in dir(bpy.ops.scan_retarget) if not n.startswith("_"))
    R["torch_loaded_at_enable"] = "torch" in sys.modules
    # bad input first, on an empty scene
    (work / "empty").mkdir(exist_ok=True)
    R["bad_empty_folder"] = op_error(bpy.ops.scan_retarget.import_scans, directory=str(work / "empty"))
    (work / "corrupt").mkdir(exist_ok=True)
    (work / "corrupt" / "0000.ply").write_text("ply\nformat nonsense\n")
    (work / "corrupt" / "0001.ply").write_bytes(b"\x00\x01garbage")
    R["bad_corrupt_file"] = op_error(bpy.ops.scan_retarget.import_scans, directory=str(work / "corrupt"))
    np.savez(work / "one.npz", points=np.random.default_rng(0).random((1, 500, 3)).astype(np.float32))
    R["bad_one_frame"] = op_error(bpy.ops.scan_retarget.import_scans, filepath=str(work / "one.npz"))
    import trimesh
    trimesh.PointCloud(np.eye(3)).export(work / "three.ply")
    R["bad_three_point_target"] = op_error(bpy.ops.scan_retarget.import_target, filepath=str(work / "three.ply"))
    R["bad_retarget_without_input"] = op_error(bpy.ops.scan_retarget.retarget)
    # the real job
    bpy.ops.scan_retarget.import_scans(directory=str(case / "source"))
    bpy.ops.scan_retarget.import_target(filepath=str(case / "target.ply"))
    bpy.ops.scan_retarget.retarget(save_npz=str(work / "blender.npz"))
    scene = bpy.context.scene
    tgt = bpy.data.objects["target"]
    rig = bpy.data.objects["target_rig"]
    R["bones"] = [b.name for b in rig.data.bones]
    R["parents"] = [b.parent.name if b.parent else None for b in rig.data.bones]
    R["rotation_modes"] = sorted({pb.rotation_mode for pb in rig.pose.bones})
    R["vertex_groups"] = [g.name for g in tgt.vertex_groups]
    sums = np.zeros(len(tgt.data.vertices))
    for v in tgt.data.vertices:
        sums[v.index] = sum(g.weight for g in v.groups)
    R["weight_sum_min"], R["weight_sum_max"] = float(sums.min()), float(sums.max())
    R["max_influences"] = max(len(v.groups) for v in tgt.data.vertices)
    R["nonempty_groups"] = len({g.group for v in tgt.data.vertices for g in v.groups})
    action = rig.animation_data.action
    bag_curves = []
    if hasattr(action, "layers") and len(action.layers):
        for strip in action.layers[0].strips:
            for bag in strip.channelbags:
                bag_curves += list(bag.fcurves)
    else:
        bag_curves = list(action.fcurves)
    R["fcurves"] = len(bag_curves)
    R["keyframes"] = sum(len(fc.keyframe_points) for fc in bag_curves)
    R["frame_range"] = [scene.frame_start, scene.frame_end]
    R["modifier"] = [m.type for m in tgt.modifiers]
    R["parent"] = tgt.parent.name if tgt.parent else None
    out = np.load(work / "blender.npz")
    R["frames"] = int(len(out["vertices"]))
    errs = {}
    for i in (0, R["frames"] // 2, R["frames"] - 1):
        scene.frame_set(scene.frame_start + i)
        errs[i] = float(np.abs(evaluated_vertices(tgt) - out["vertices"][i]).max())
    R["max_vertex_error_m"] = errs
    # the scan object follows the timeline
    src = scene.scan_retarget.source
    scene.frame_set(scene.frame_start + 3)
    R["scan_frame3_points"] = len(src.data.vertices)
    R["torch_loaded_after_retarget"] = "torch" in sys.modules
    R["blender_version"] = list(bpy.app.version)
    # export and re-import
    bpy.ops.scan_retarget.export(filepath=str(work / "out.glb"))
    bpy.ops.scan_retarget.export(filepath=str(work / "out.fbx"))
    R["bad_export_format"] = op_error(bpy.ops.scan_retarget.export, filepath=str(work / "out.xyz"))
    bpy.ops.wm.save_as_mainfile(filepath=str(work / "scene.blend"))
    for ext in ("glb", "fbx"):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        if ext == "glb":
            bpy.ops.import_scene.gltf(filepath=str(work / "out.glb"))
        else:
            bpy.ops.import_scene.fbx(filepath=str(work / "out.fbx"))
        arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
        # the largest mesh (the glTF importer adds an icosphere for bone shapes)
        meshes = sorted((o for o in bpy.data.objects if o.type == "MESH"), key=lambda o: -len(o.data.vertices))
        r = {"armatures": len(arms), "bones": sorted(b.name for b in arms[0].data.bones) if arms else [],
             "mesh_vertex_groups": len(meshes[0].vertex_groups) if meshes else 0,
             "frame_range": list(frames_of(arms[0])) if arms and frames_of(arms[0]) else None,
             "fps": bpy.context.scene.render.fps / bpy.context.scene.render.fps_base,
             "height": float(max(o.dimensions.z for o in meshes)) if meshes else 0.0}
        R[f"reimport_{ext}"] = r
    # unregister cleanly
    bpy.ops.preferences.addon_disable(module="bl_ext.user_default.scan_retarget")
    R["unregistered"] = not hasattr(bpy.types.Scene, "scan_retarget")
except Exception:
    R["exception"] = traceback.format_exc()
print("REPORT " + json.dumps(R))
sys.stdout.flush()
sys.stderr.flush()
os._exit(0)   # the bpy 4.2 module can crash at interpreter exit after a glTF export
