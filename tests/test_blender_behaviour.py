"""The extension behaves like Blender's own tools (issue 12) and fails cleanly (issue 13, Blender side).

pytest runs this file as a script in a bpy subprocess with an isolated user folder (the built zip
installed, as in test_blender_extension.py): each scenario starts from an empty scene, and records
what a user would see: operator results and reports, the data blocks, objects, modifiers, vertex
groups and actions. The tests below read that report. A scenario's failure is recorded, not fatal.
"""
from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "nets" / "data" / "demo"
FRAMES = 12


# ------------------------------------------------------------------------------------------------------------
# the bpy side (runs in the subprocess)
# ------------------------------------------------------------------------------------------------------------

def _bpy_main(zip_path: Path, work: Path) -> None:   # noqa: C901 - one scenario per issue bullet
    import traceback
    import types

    import bpy
    import numpy as np

    R = {}
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo="user_default", enable_on_install=True)
    import trimesh   # the extension's bundled wheel, where the Python has no trimesh of its own
    PKG = "bl_ext.user_default.scan_retarget"
    ops = bpy.ops.scan_retarget
    src_dir, target = work / "source", work / "target.ply"

    def mod(name):
        return sys.modules[f"{PKG}.{name}"]

    def reset():
        bpy.ops.wm.read_homefile(use_empty=True)

    def call(fn, *args, **kw):
        """(result set or 'RuntimeError', message) of an operator call."""
        try:
            return sorted(fn(*args, **kw)), ""
        except RuntimeError as e:
            return "RuntimeError", str(e).strip()

    def all_ids():
        out = {}
        for p in bpy.data.bl_rna.properties:
            if p.type == "COLLECTION" and p.identifier not in ("window_managers", "screens", "workspaces"):
                t = getattr(bpy.types, p.fixed_type.identifier, None)
                if t is not None and issubclass(t, bpy.types.ID):
                    out[p.identifier] = sorted(i.name for i in getattr(bpy.data, p.identifier))
        return out

    def weights_digest(o):
        sums = np.zeros(len(o.vertex_groups))
        for v in o.data.vertices:
            for g in v.groups:
                sums[g.group] += g.weight
        return [round(float(x), 4) for x in sums]

    def action_info(a):
        if getattr(a, "layers", None) is not None and len(a.layers):
            fcs = [fc for ly in a.layers for st in ly.strips for bag in st.channelbags for fc in bag.fcurves]
        else:
            fcs = list(getattr(a, "fcurves", []))
        return {"users": a.users, "fake_user": a.use_fake_user, "fcurves": len(fcs),
                "keys": sum(len(fc.keyframe_points) for fc in fcs)}

    def snapshot():
        """Everything a failed operator must leave as it was."""
        d = {"ids": all_ids(), "mode": bpy.context.mode,
             "active": bpy.context.view_layer.objects.active.name if bpy.context.view_layer.objects.active else None}
        for o in bpy.data.objects:
            e = {"type": o.type, "parent": o.parent.name if o.parent else None, "mode": o.mode,
                 "matrix": [round(x, 5) for row in o.matrix_world for x in row],
                 "modifiers": [(m.name, m.type, getattr(getattr(m, "object", None), "name", None)) for m in o.modifiers],
                 "collections": sorted(c.name for c in o.users_collection),
                 "selected": o.select_get(), "hidden": o.hide_get(),
                 "action": o.animation_data.action.name if o.animation_data and o.animation_data.action else None,
                 "props": sorted(k for k in o.keys() if k != "scan_retarget_shown")}
            if o.type == "MESH":
                co = np.zeros(3 * len(o.data.vertices))
                o.data.vertices.foreach_get("co", co)
                e.update(vertex_groups=[g.name for g in o.vertex_groups], weights=weights_digest(o),
                         vertices=len(o.data.vertices), coords=round(float(np.abs(co).sum()), 3))
            if o.type == "ARMATURE":
                e["bones"] = [b.name for b in o.data.bones]
            d["object " + o.name] = e
        for a in bpy.data.actions:
            d["action " + a.name] = action_info(a)
        s = bpy.context.scene
        st = s.scan_retarget
        d["scene"] = [s.frame_start, s.frame_end, s.render.fps, round(s.render.fps_base, 6)]
        d["settings"] = [getattr(getattr(st, k, None), "name", None) for k in ("source", "target", "rig")]
        return d

    def diff(a, b):
        keys = sorted(set(a) | set(b))
        return {k: [a.get(k), b.get(k)] for k in keys if a.get(k) != b.get(k)}

    def failure(fn, *args, **kw):
        """A call that must fail: its result, message, and what changed in the scene (must be nothing)."""
        before = snapshot()
        res, msg = call(fn, *args, **kw)
        return {"result": res, "message": msg, "changed": diff(before, snapshot())}

    def failure_after(name, fn, message="injected"):
        """:func:`failure` of ``fn`` with ``addon.armature``'s function ``name`` made to fail once it has done
        its work (a rig half built)."""
        arm = mod("addon.armature")
        real = getattr(arm, name)

        def broken(*a, **k):
            real(*a, **k)
            raise RuntimeError(message)
        setattr(arm, name, broken)
        try:
            return failure(fn)
        finally:
            setattr(arm, name, real)

    def setup(frames_dir=None, tgt=None):
        reset()
        assert ops.import_scans(directory=str(frames_dir or src_dir)) == {"FINISHED"}
        assert ops.import_target(filepath=str(tgt or target)) == {"FINISHED"}

    def glb_json(path):
        data = Path(path).read_bytes()
        n = struct.unpack_from("<I", data, 12)[0]
        return json.loads(data[20:20 + n])

    only = [n for n in os.environ.get("SCAN_RETARGET_SCENARIOS", "").split(",") if n]   # a developer's run of a few

    def scenario(name):
        def wrap(fn):
            if only and name not in only:
                return fn
            try:
                R[name] = fn()
            except Exception:  # noqa: BLE001
                R[name] = {"exception": traceback.format_exc()}
            return fn
        return wrap

    # the inputs: the bundled demo, FRAMES frames
    src_dir.mkdir()
    for i, f in enumerate(sorted((DEMO / "source").glob("*.ply"))[:FRAMES]):
        (src_dir / f"{i:04d}.ply").write_bytes(f.read_bytes())
    target.write_bytes((DEMO / "target.ply").read_bytes())
    tm = trimesh.load(target, process=False)
    V0, F0 = np.asarray(tm.vertices, np.float32), np.asarray(tm.faces)

    # 1. re-run hygiene --------------------------------------------------------------------------------------
    @scenario("rerun")
    def _():
        setup()
        for _ in range(3):
            assert ops.retarget() == {"FINISHED"}
        out = {"armature_objects": [o.name for o in bpy.data.objects if o.type == "ARMATURE"],
               "armatures": [a.name for a in bpy.data.armatures], "actions": [a.name for a in bpy.data.actions]}
        ops.export(filepath=str(work / "rerun.glb"))
        out["glb_animations"] = [a.get("name") for a in glb_json(work / "rerun.glb").get("animations", [])]
        bpy.context.scene.scan_retarget.keep_previous = True
        assert ops.retarget() == {"FINISHED"}
        out["kept_actions"] = {a.name: a.use_fake_user for a in bpy.data.actions}
        out["kept_armatures"] = [a.name for a in bpy.data.armatures]
        ops.export(filepath=str(work / "kept.glb"))
        out["kept_glb_animations"] = len(glb_json(work / "kept.glb").get("animations", []))
        take = bpy.data.actions.get("target_rig_take_1")
        rig = bpy.data.objects["target_rig"]
        if take is not None:   # the kept take plays on the new rig
            mod("addon.animation").assign(rig, take)
            out["take_assignable"] = rig.animation_data.action == take
        return out

    # 2. Edit Mode, and a failed re-run keeps the previous rig -----------------------------------------------
    @scenario("edit_mode")
    def _():
        setup()
        assert ops.retarget() == {"FINISHED"}
        tgt = bpy.data.objects["target"]
        bpy.context.view_layer.objects.active = tgt
        bpy.ops.object.mode_set(mode="EDIT")
        out = {"retarget": failure(ops.retarget), "export": failure(ops.export, filepath=str(work / "e.glb")),
               "mode_after": bpy.context.mode, "active_after": bpy.context.view_layer.objects.active.name}
        bpy.ops.object.mode_set(mode="OBJECT")
        # a failure while the new rig is half built (injected) restores the previous rig and the target
        out["half_built"] = failure_after("write_vertex_groups", ops.retarget,
                                          "injected failure after the vertex groups")
        return out

    # 3. targets and scans from other tools ------------------------------------------------------------------
    @scenario("other_tools")
    def _():
        out = {}
        reset()   # a .glb written by Blender's own exporter (Y up)
        me = mod("addon.scan_io").mesh_from_arrays("body", V0, F0)
        ob = bpy.data.objects.new("body", me)
        bpy.context.collection.objects.link(ob)
        ob.select_set(True)
        bpy.ops.export_scene.gltf(filepath=str(work / "body.glb"), use_selection=True)
        reset()
        out["glb"] = call(ops.import_target, filepath=str(work / "body.glb"))
        t = bpy.context.scene.scan_retarget.target
        out["glb_dims"] = [round(x, 3) for x in t.dimensions] if t else None
        reset()   # an STL (a triangle soup in the file)
        trimesh.Trimesh(V0, F0, process=False).export(work / "body.stl")
        out["stl"] = call(ops.import_target, filepath=str(work / "body.stl"))
        t = bpy.context.scene.scan_retarget.target
        out["stl_vertices"] = len(t.data.vertices) if t else None
        reset()   # millimetres
        trimesh.Trimesh(V0 * 1000, F0, process=False).export(work / "body_mm.ply")
        out["mm"] = call(ops.import_target, filepath=str(work / "body_mm.ply"))
        t = bpy.context.scene.scan_retarget.target
        out["mm_dims"] = [round(x, 3) for x in t.dimensions] if t else None
        out["ply_order_kept"] = None
        reset()
        ops.import_target(filepath=str(target))
        t = bpy.context.scene.scan_retarget.target
        co = np.zeros(3 * len(t.data.vertices), np.float32)
        t.data.vertices.foreach_get("co", co)
        out["ply_order_kept"] = bool(np.abs(co.reshape(-1, 3) - V0).max() < 1e-6)
        # .glb scan frames (Y up, as glTF writes them): converted to Z up
        glb_dir = work / "glb_frames"
        glb_dir.mkdir()
        frames = [np.asarray(trimesh.load(f, process=False).vertices, np.float32) for f in sorted(src_dir.glob("*.ply"))]
        for i, p in enumerate(frames):
            y_up = np.stack([p[:, 0], p[:, 2], -p[:, 1]], -1)
            trimesh.PointCloud(y_up).export(glb_dir / f"{i:04d}.glb")
        reset()
        out["glb_scans"] = call(ops.import_scans, directory=str(glb_dir))
        src = bpy.context.scene.scan_retarget.source
        seq = mod("addon.scan_io").cached_sequence(src) if src else None
        out["glb_scans_error_m"] = float(np.abs(seq.frame(0) - frames[0]).max()) if seq else None
        out["glb_scans_up"] = src.get("scan_retarget_up") if src else None
        # a rigged, animated .glb as a target: only its mesh is kept
        reset()
        ob = bpy.data.objects.new("body", mod("addon.scan_io").mesh_from_arrays("body", V0, F0))
        bpy.context.collection.objects.link(ob)
        bpy.ops.object.armature_add(location=(0, 0, 1))
        arm = bpy.context.active_object
        ob.parent = arm
        ob.modifiers.new("Armature", "ARMATURE").object = arm
        arm.keyframe_insert("location", frame=1)
        arm.location = (0, 1, 1)
        arm.keyframe_insert("location", frame=20)
        ob.select_set(True)
        bpy.ops.export_scene.gltf(filepath=str(work / "rigged.glb"), use_selection=True)
        reset()
        s = bpy.context.scene
        s.frame_start, s.frame_end, s.render.fps = 1, 250, 24
        out["rigged_glb"] = call(ops.import_target, filepath=str(work / "rigged.glb"))
        out["rigged_glb_left"] = {"objects": sorted(o.type for o in bpy.data.objects),
                                  "armatures": len(bpy.data.armatures), "actions": len(bpy.data.actions),
                                  "meshes": len(bpy.data.meshes), "scene": [s.frame_end, s.render.fps]}
        return out

    # 4. findable and drivable like Blender's own tools ------------------------------------------------------
    @scenario("find_and_drive")
    def _():
        from bpy_extras.io_utils import ExportHelper, ImportHelper
        reset()
        out = {}
        menus = {}
        for m in ("TOPBAR_MT_file_import", "TOPBAR_MT_file_export", "VIEW3D_MT_object_animation"):
            fns = getattr(getattr(bpy.types, m).draw, "_draw_funcs", [])
            menus[m] = [f.__name__ for f in fns if "scan_retarget" in getattr(f, "__module__", "")]
        out["menus"] = menus
        out["file_handlers"] = {n: [getattr(bpy.types, n).bl_import_operator, getattr(bpy.types, n).bl_file_extensions]
                                for n in ("SCAN_RETARGET_FH_scans", "SCAN_RETARGET_FH_target")
                                if hasattr(bpy.types, n)}
        classes = {n: getattr(mod(f"ops.{n}"), f"SCAN_RETARGET_OT_{n}") for n in ("import_scans", "import_target",
                                                                                   "export")}
        out["import_helpers"] = [n for n, c in classes.items() if issubclass(c, ImportHelper)]
        out["export_helpers"] = [n for n, c in classes.items() if issubclass(c, ExportHelper)]
        out["filter_globs"] = {n: getattr(ops, n).get_rna_type().properties["filter_glob"].default for n in classes}
        out["descriptions"] = {n: bool(getattr(ops, n).get_rna_type().description) for n in
                               ("import_scans", "import_target", "retarget", "export")}
        # the scene's frame range and fps change only when asked
        s = bpy.context.scene
        s.frame_start, s.frame_end, s.render.fps = 1, 250, 24
        ops.import_scans(directory=str(src_dir), fps=30, set_scene_range=False)
        out["range_kept"] = [s.frame_end, s.render.fps]
        ops.import_scans(directory=str(src_dir), fps=30)
        out["range_set"] = [s.frame_end, s.render.fps]
        ops.import_target(filepath=str(target))
        ops.retarget()
        # export: the extension is appended, the selection and active object come back
        src = s.scan_retarget.source
        for o in bpy.context.view_layer.objects:
            o.select_set(o == src)
        bpy.context.view_layer.objects.active = src
        out["source_name"] = src.name
        out["export_noext"] = call(ops.export, filepath=str(work / "noext"))
        out["noext_written"] = (work / "noext.glb").is_file()
        out["selection_after_export"] = sorted(o.name for o in bpy.context.view_layer.objects if o.select_get())
        out["active_after_export"] = bpy.context.view_layer.objects.active.name
        out["check_existing"] = ops.export.get_rna_type().properties["check_existing"].default
        # options for game engines: FBX scale, leaf bones, Mixamo names, a ground root bone, in place
        before = snapshot()
        out["fbx_unreal"] = call(ops.export, filepath=str(work / "unreal.fbx"), fbx_scale="CENTIMETERS",
                                 add_leaf_bones=True, bone_names="MIXAMO", root_motion="ROOT_BONE")
        out["glb_in_place"] = call(ops.export, filepath=str(work / "inplace.glb"), root_motion="IN_PLACE")
        out["glb_root_bone"] = call(ops.export, filepath=str(work / "root.glb"), root_motion="ROOT_BONE",
                                    bone_names="MIXAMO")
        out["scene_after_options"] = diff(before, snapshot())
        g = glb_json(work / "root.glb")
        out["root_glb_joints"] = sorted(n.get("name", "") for n in g["nodes"] if "mesh" not in n)
        out["root_glb_animations"] = len(g.get("animations", []))
        for name in ("noext.glb", "unreal.fbx", "inplace.glb", "root.glb"):
            reset()
            if name.endswith(".fbx"):
                bpy.ops.import_scene.fbx(filepath=str(work / name))
            else:
                bpy.ops.import_scene.gltf(filepath=str(work / name))
            arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
            meshes = sorted((o for o in bpy.data.objects if o.type == "MESH"), key=lambda o: -len(o.data.vertices))
            mesh = meshes[0]
            sc = bpy.context.scene
            heights, xs = [], []
            for f in (1, FRAMES):
                sc.frame_set(f)
                dg = bpy.context.evaluated_depsgraph_get()
                ev = mesh.evaluated_get(dg)
                m = ev.to_mesh()
                co = np.zeros(3 * len(m.vertices))
                m.vertices.foreach_get("co", co)
                co = co.reshape(-1, 3) @ np.array(ev.matrix_world)[:3, :3].T + np.array(ev.matrix_world)[:3, 3]
                ev.to_mesh_clear()
                heights.append(float(co[:, 2].max() - co[:, 2].min()))
                xs.append(co.mean(0).tolist())
            out["reimport " + name] = {"bones": sorted(b.name for b in arms[0].data.bones) if arms else [],
                                       "height": heights, "centre": xs}
        return out

    # 5. poll() with a message on every operator -------------------------------------------------------------
    @scenario("poll")
    def _():
        reset()
        out = {"empty": {n: [getattr(ops, n).poll(), call(getattr(ops, n))[1]] for n in ("retarget", "export")}}
        out["empty_imports"] = {n: getattr(ops, n).poll() for n in ("import_scans", "import_target")}
        setup()
        tgt = bpy.context.scene.scan_retarget.target
        bpy.context.view_layer.objects.active = tgt
        bpy.ops.object.mode_set(mode="EDIT")
        out["edit_mode"] = {n: [getattr(ops, n).poll(), call(getattr(ops, n))[1]]
                            for n in ("import_scans", "import_target", "retarget", "export")}
        bpy.ops.object.mode_set(mode="OBJECT")
        out["ready"] = ops.retarget.poll()
        return out

    # 6. a long run: stepped with progress, Esc cancels leaving the scene as it was --------------------------
    @scenario("cancel")
    def _():
        setup()
        assert ops.retarget() == {"FINISHED"}
        rt = mod("ops.retarget")
        before = snapshot()
        op = types.SimpleNamespace(reports=[])
        op.report = lambda kind, msg: op.reports.append(msg)
        op.stop = lambda context: rt.SCAN_RETARGET_OT_retarget.stop(op, context)
        op.show = lambda context: rt.SCAN_RETARGET_OT_retarget.show(op, context)
        op.fail = lambda e: (op.reports.append(str(e)), {"CANCELLED"})[1]
        op.timer = None   # no window in the bpy module: the ticks below stand for the timer's events
        op.job = rt.RetargetJob(bpy.context)
        rt._RUNNING[:] = [op.job]
        tick = types.SimpleNamespace(type="TIMER", value="NOTHING", timer=None)
        esc = types.SimpleNamespace(type="ESC", value="PRESS", timer=None)
        modal = rt.SCAN_RETARGET_OT_retarget.modal
        progress, results = [], []
        op.job.step = (lambda real: (lambda budget=0: real(budget, max_frames=1)))(op.job.step)   # a frame a tick
        for _ in range(4):
            results.append(sorted(modal(op, bpy.context, tick)))
            progress.append(op.job.done)
        # the panel draws a progress bar while the job runs
        drawn = []

        class Layout:
            def __getattr__(self, name):
                def f(*a, **k):
                    drawn.append(name)
                    return Layout()
                return f
        panel = mod("panels.sidebar").VIEW3D_PT_scan_retarget
        panel.draw(types.SimpleNamespace(layout=Layout()), bpy.context)
        results.append(sorted(modal(op, bpy.context, esc)))
        return {"progress": progress, "results": results, "reports": op.reports, "panel_progress": "progress" in drawn,
                "running_after": rt.running_job() is not None, "changed": diff(before, snapshot())}

    # 7. references, not names; the active collection; hidden and unselected objects ------------------------
    @scenario("references")
    def _():
        reset()
        coll = bpy.data.collections.new("Characters")
        bpy.context.scene.collection.children.link(coll)
        vl = bpy.context.view_layer
        vl.active_layer_collection = vl.layer_collection.children["Characters"]
        ops.import_scans(directory=str(src_dir))
        ops.import_target(filepath=str(target))
        s = bpy.context.scene.scan_retarget
        s.source.name, s.target.name = "walker", "hero"
        out = {"retarget_renamed": call(ops.retarget)}
        out["objects"] = {o.name: sorted(c.name for c in o.users_collection) for o in bpy.data.objects}
        out["settings"] = [s.source.name, s.target.name, s.rig.name if s.rig else None]
        # a hidden collection, a hidden and unselected target
        vl.layer_collection.children["Characters"].hide_viewport = True
        s.target.hide_set(True)
        for o in vl.objects:
            o.select_set(False)
        out["retarget_hidden"] = call(ops.retarget)
        out["export_hidden"] = call(ops.export, filepath=str(work / "hidden.glb"))
        g = glb_json(work / "hidden.glb") if (work / "hidden.glb").exists() else {}
        out["hidden_glb"] = {"meshes": len(g.get("meshes", [])), "skins": len(g.get("skins", [])),
                             "animations": len(g.get("animations", []))}
        out["hidden_after"] = s.target.hide_get()
        vl.layer_collection.children["Characters"].hide_viewport = False
        # linked data: a target sharing its mesh with another object is refused
        other = bpy.data.objects.new("twin", s.target.data)
        coll.objects.link(other)
        out["shared_mesh"] = failure(ops.retarget)
        return out

    # issue 13, item 4: re-import reads the files again when they changed --------------------------------------
    @scenario("stale")
    def _():
        reset()
        folder = work / "changing"
        folder.mkdir()
        for i in range(FRAMES):
            (folder / f"{i:04d}.ply").write_bytes((src_dir / f"{i:04d}.ply").read_bytes())
        ops.import_scans(directory=str(folder))
        first = len(mod("addon.scan_io").cached_sequence(bpy.context.scene.scan_retarget.source))
        for f in folder.iterdir():
            f.unlink()
        rng = np.random.default_rng(1)
        new = [rng.random((700, 3)).astype(np.float32) * [0.5, 0.3, 1.7] for _ in range(5)]
        for i, p in enumerate(new):
            trimesh.PointCloud(p).export(folder / f"{i:04d}.ply")
        ops.import_scans(directory=str(folder))
        obj = bpy.context.scene.scan_retarget.source
        seq = mod("addon.scan_io").cached_sequence(obj)
        co = np.zeros(3 * len(obj.data.vertices), np.float32)
        obj.data.vertices.foreach_get("co", co)
        return {"first": first, "second": len(seq), "frame_end": bpy.context.scene.frame_end,
                "shown_matches_file": bool(len(co) == new[0].size and np.abs(co.reshape(-1, 3) - new[0]).max() < 1e-6)}

    # a probe of bad input: the up axes of the command's --source-up; save_npz keeps the file's permissions ------
    @scenario("up_axes")
    def _():
        reset()
        sio, checks = mod("addon.scan_io"), mod("nets.core.checks")
        frames = [np.asarray(trimesh.load(f, process=False).vertices, np.float32)
                  for f in sorted(src_dir.glob("*.ply"))]
        down = work / "y_down"       # head down, as a camera's frame: the file's (x, y, z) is the body's (x, z, -y)
        down.mkdir()
        raw = [np.stack([p[:, 0], -p[:, 2], p[:, 1]], -1) for p in frames]
        for i, p in enumerate(raw):
            trimesh.PointCloud(p).export(down / f"{i:04d}.ply")
        rna = lambda op: [e.identifier for e in getattr(ops, op).get_rna_type().properties["up_axis"].enum_items]
        out = {"items": rna("import_scans"), "target_items": rna("import_target"), "ups": list(checks.UPS)}
        out["auto_note"] = sio.choose_axes(raw[:3], "Z", "AUTO", "AUTO", upside_down_hint=True)[2]
        out["upright_note"] = sio.choose_axes(frames[:3], "Z", "AUTO", "AUTO", upside_down_hint=True)[2]
        out["import"] = call(ops.import_scans, directory=str(down), up_axis="Y_DOWN")
        src = bpy.context.scene.scan_retarget.source
        seq = sio.cached_sequence(src)
        out["up"] = src.get("scan_retarget_up")
        out["error_m"] = float(max(np.abs(seq.frame(i) - frames[i]).max() for i in range(len(seq))))
        out["height"] = [round(float(np.median(p[:, 2]) - p[:, 2].min()) / float(np.ptp(p[:, 2])), 3)
                         for p in (seq.frame(0), sio.convert(raw[0], "Y", 1.0))]   # upright, and read as Y up
        sio.forget_sequences()          # as a reopened file: read again from the files, turned the same way
        bpy.context.scene.frame_set(bpy.context.scene.frame_start + 3)
        co = np.zeros(3 * len(src.data.vertices), np.float32)
        src.data.vertices.foreach_get("co", co)
        out["reloaded_error_m"] = float(np.abs(co.reshape(-1, 3) - frames[3]).max()) if len(co) == frames[3].size \
            else None
        assert ops.import_target(filepath=str(target)) == {"FINISHED"}
        kept = work / "kept.npz"
        kept.write_bytes(b"an older result")
        kept.chmod(0o640)
        out["retarget"] = call(ops.retarget, save_npz=str(kept))
        out["kept_mode"] = oct(kept.stat().st_mode & 0o777)
        out["kept_frames"] = int(len(np.load(kept)["joints"]))
        return out

    # a probe of the Blender workflow (a pipeline TD's) -----------------------------------------------------------
    def glb_accessor(g, i):
        return g["accessors"][i]

    def posed_joints(rig, frame):
        """The pose bones' heads in world space at a scene frame, in SPEC joint order."""
        bpy.context.scene.frame_set(frame)
        M = np.array(rig.matrix_world)
        names = mod("nets.core.skeleton").JOINT_NAMES
        return np.array([(M @ np.r_[np.array(rig.pose.bones[n].head), 1])[:3] for n in names])

    def evaluated_co(obj):
        dg = bpy.context.evaluated_depsgraph_get()
        ev = obj.evaluated_get(dg)
        me = ev.to_mesh()
        co = np.zeros(3 * len(me.vertices))
        me.vertices.foreach_get("co", co)
        M = np.array(ev.matrix_world)
        ev.to_mesh_clear()
        return co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]

    @scenario("export_frames")
    def _():
        """What the exporters write is the rig's frames: not the scene's longer range, not nothing."""
        out = {}
        setup()
        s = bpy.context.scene
        assert ops.retarget() == {"FINISHED"}
        s.frame_end = 250                          # a scene longer than the take
        out["long_fbx"] = call(ops.export, filepath=str(work / "long.fbx"))
        out["long_glb"] = call(ops.export, filepath=str(work / "long.glb"))
        g = glb_json(work / "long.glb")
        times = glb_accessor(g, g["animations"][0]["samplers"][0]["input"])
        out["long_glb_times"] = [times["count"], times["min"][0], times["max"][0]]
        out["scene_after"] = [s.frame_start, s.frame_end]
        s.frame_start, s.frame_end = 101, 112      # a range beside the take's frames
        out["beside"] = failure(ops.export, filepath=str(work / "beside.glb"))
        out["beside_written"] = (work / "beside.glb").exists()
        reset()
        bpy.ops.import_scene.fbx(filepath=str(work / "long.fbx"))
        arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
        fr = arm.animation_data.action.frame_range
        out["long_fbx_frames"] = round(fr[1] - fr[0]) + 1
        reset()                                    # a scene numbered from 1001 (VFX): the glTF starts at 0 s
        bpy.context.scene.frame_start = 1001
        assert ops.import_scans(directory=str(src_dir)) == {"FINISHED"}
        assert ops.import_target(filepath=str(target)) == {"FINISHED"}
        assert ops.retarget() == {"FINISHED"}
        out["vfx_glb"] = call(ops.export, filepath=str(work / "vfx.glb"))
        g = glb_json(work / "vfx.glb")
        times = glb_accessor(g, g["animations"][0]["samplers"][0]["input"])
        out["vfx_glb_times"] = [times["min"][0], times["max"][0]]
        return out

    @scenario("scene_rate")
    def _():
        """Scans at 30 fps in a scene kept at 24 fps: resampled, so that the motion plays in real time."""
        reset()
        s = bpy.context.scene
        s.frame_start, s.frame_end, s.render.fps = 1, 250, 24
        assert ops.import_scans(directory=str(src_dir), fps=30, set_scene_range=False) == {"FINISHED"}
        assert ops.import_target(filepath=str(target)) == {"FINISHED"}
        res = call(ops.retarget, save_npz=str(work / "rate.npz"))
        rig = s.scan_retarget.rig
        res_npz = np.load(work / "rate.npz")
        act = rig.animation_data.action
        keys = sorted({round(float(f), 4) for _, _, _, fr, _ in mod("addon.animation").read_channels(act) for f in fr})
        # scene frame 1 + 4 is 4 / 24 s in: scan frame 5 (at 30 fps); 1 + 8 is scan frame 10
        errs = [float(np.abs(posed_joints(rig, 1 + k) - res_npz["joints"][i]).max())
                for k, i in ((0, 0), (4, 5), (8, 10))]
        s.frame_set(1 + 4)
        out = {"retarget": res, "keys": keys, "joint_err_m": errs,
               "shown": s.scan_retarget.source.get("scan_retarget_shown")}
        out["export"] = call(ops.export, filepath=str(work / "rate.glb"))
        g = glb_json(work / "rate.glb")
        times = glb_accessor(g, g["animations"][0]["samplers"][0]["input"])
        out["glb_seconds"] = times["max"][0] - times["min"][0]
        return out

    @scenario("target_in_a_scene")
    def _():
        """A character as riggers leave it: an unapplied transform, shape keys, a child parented to the object and one
        to a vertex, a Subdivision Surface; then a re-run into a stack the user arranged, and a failure on top."""
        reset()
        assert ops.import_scans(directory=str(src_dir)) == {"FINISHED"}
        c, sn = np.cos(0.2), np.sin(0.2)     # the object turned 0.2 rad about Z, its mesh the other way (faces -Y)
        me = mod("addon.scan_io").mesh_from_arrays("hero", (V0 * 0.5) @ np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]]),
                                                   F0)
        ob = bpy.data.objects.new("hero", me)
        bpy.context.collection.objects.link(ob)
        ob.scale, ob.location = (2, 2, 2), (0.3, 0.2, 0.0)
        ob.shape_key_add(name="Basis")
        ob.shape_key_add(name="smile")
        ob.modifiers.new("Subdiv", "SUBSURF")
        ob.rotation_euler = (0.0, 0.0, 0.2)
        hat = bpy.data.objects.new("hat", None)
        eye = bpy.data.objects.new("eye", None)
        badge = bpy.data.objects.new("badge", None)
        for c in (hat, eye, badge):
            bpy.context.collection.objects.link(c)
            c.parent = ob
        hat.location = (0, 0, 0.95)
        eye.parent_type, eye.parent_vertices = "VERTEX", (int(np.argmax(V0[:, 2])), 0, 0)
        chest = np.argsort(np.abs(V0[:, 2] - 0.75 * V0[:, 2].max()) + np.abs(V0[:, 0]))[:3]
        badge.parent_type, badge.parent_vertices = "VERTEX_3", tuple(int(i) for i in chest)
        badge.location, badge.rotation_euler = (0.02, -0.05, 0.01), (0.3, 0.0, 0.1)
        bpy.context.view_layer.objects.active = ob
        bpy.context.view_layer.update()
        world = {c.name: np.array(c.matrix_world) for c in (hat, eye, badge)}
        rest_before = np.asarray(V0 * 0.5, np.float64) * 2 + [0.3, 0.2, 0.0]
        assert ops.import_target() == {"FINISHED"}
        out = {"retarget": call(ops.retarget, save_npz=str(work / "hero.npz"))}
        rig = bpy.context.scene.scan_retarget.rig
        basis = np.zeros(3 * len(V0), np.float32)
        ob.data.shape_keys.key_blocks["Basis"].data.foreach_get("co", basis)
        out["basis_err_m"] = float(np.abs(basis.reshape(-1, 3) - rest_before).max())
        out["stack"] = [m.type for m in ob.modifiers]
        rig.data.pose_position = "REST"
        bpy.context.view_layer.update()
        out["children_moved_m"] = {n: float(np.abs(np.array(bpy.data.objects[n].matrix_world) - w).max())
                                   for n, w in world.items()}
        rig.data.pose_position = "POSE"
        ob.modifiers["Subdiv"].show_viewport = False
        bpy.context.scene.frame_set(bpy.context.scene.frame_start + 5)
        out["frame5_err_m"] = float(np.abs(evaluated_co(ob) - np.load(work / "hero.npz")["vertices"][5]).max())
        # the user renames the Armature modifier and puts a Corrective Smooth after it: a re-run keeps both
        ob.modifiers["Armature"].name = "Body Deform"
        ob.modifiers.new("Smooth", "CORRECTIVE_SMOOTH")
        ob.modifiers.move(2, 1)
        arranged = [(m.name, m.type) for m in ob.modifiers]
        out["rerun"] = call(ops.retarget)
        out["rerun_stack"] = [[m.name, m.type] for m in ob.modifiers] == [list(a) for a in arranged]
        # a failure on top, with the rig moved (a transform to bake): keys and children as they were
        bpy.context.scene.scan_retarget.rig.location = (1, 0, 0)
        bpy.context.view_layer.update()
        keys_before = [np.array([d.co[:] for d in kb.data]) for kb in ob.data.shape_keys.key_blocks]
        inverses = {c.name: np.array(c.matrix_parent_inverse) for c in (hat, eye, badge)}
        out["failed"] = failure_after("bind", ops.retarget)
        keys_after = [np.array([d.co[:] for d in kb.data]) for kb in ob.data.shape_keys.key_blocks]
        out["failed_keys_kept"] = all(np.array_equal(a, b) for a, b in zip(keys_before, keys_after))
        out["failed_inverses_kept"] = all(np.array_equal(np.array(c.matrix_parent_inverse), inverses[c.name])
                                          for c in (hat, eye, badge))
        return out

    @scenario("units_and_shading")
    def _():
        """A scene whose Unit Scale is 0.01 (centimetres: 170 units show as 1.7 m); a PLY target without normals
        (every face flat)."""
        def cm_scene():
            reset()
            bpy.context.scene.unit_settings.scale_length = 0.01
            return bpy.context.scene
        sc = cm_scene()
        assert ops.import_scans(directory=str(src_dir)) == {"FINISHED"}
        st = sc.scan_retarget
        first = trimesh.load(sorted(src_dir.glob("*.ply"))[0], process=False).vertices
        out = {"scan_units_per_file_metre": float(np.ptp(evaluated_co(st.source)[:, 2]) / np.ptp(first[:, 2]))}
        # the Unit Scale changed with the scans in the scene: they are shown again in the new units at once (the
        # depsgraph update), not at the next frame change
        for scale in (1.0, 0.01):
            sc.unit_settings.scale_length = scale
            bpy.context.view_layer.update()
            out[f"scan_units_per_file_metre_at_{scale}"] = float(np.ptp(evaluated_co(st.source)[:, 2]) / np.ptp(first[:, 2]))
        assert ops.import_target(filepath=str(target)) == {"FINISHED"}
        tgt = st.target
        out["target_units_per_file_metre"] = float(np.ptp(evaluated_co(tgt)[:, 2]) / np.ptp(V0[:, 2]))
        out["flat_faces"] = sum(not p.use_smooth for p in tgt.data.polygons)
        out["retarget"] = call(ops.retarget, save_npz=str(work / "cm_scene.npz"))
        res = np.load(work / "cm_scene.npz")
        rig = st.rig
        names = mod("nets.core.skeleton").JOINT_NAMES
        heads = np.array([rig.data.bones[n].head_local for n in names])
        out["bone_heads_err"] = float(np.abs(heads - 100 * res["rest_joints"]).max())
        sc.frame_set(sc.frame_start + 5)
        out["posed_err"] = float(np.abs(evaluated_co(tgt) - 100 * res["vertices"][5]).max())
        out["npz_height_m"] = float(np.ptp(res["vertices"][5][:, 2]))
        out["fbx"] = call(ops.export, filepath=str(work / "cm_scene.fbx"))
        out["glb"] = call(ops.export, filepath=str(work / "cm_scene.glb"))
        out["after_export_err"] = float(np.abs(evaluated_co(tgt) - 100 * res["vertices"][5]).max())
        g = glb_json(work / "cm_scene.glb")
        prim = g["meshes"][0]["primitives"][0]
        out["glb_vertices"] = glb_accessor(g, prim["attributes"]["POSITION"])["count"]
        out["mesh_vertices"] = len(tgt.data.vertices)
        heights = {}
        for name in ("cm_scene.fbx", "cm_scene.glb"):
            for unit in (1.0, 0.01):   # read back at one metre a unit, and into a centimetre scene (glTF: 170 units)
                reset()
                bpy.context.scene.unit_settings.scale_length = unit
                importer = bpy.ops.import_scene.fbx if name.endswith(".fbx") else bpy.ops.import_scene.gltf
                importer(filepath=str(work / name))
                meshes = sorted((o for o in bpy.data.objects if o.type == "MESH"), key=lambda o: -len(o.data.vertices))
                heights[f"{name} at {unit}"] = float(np.ptp(evaluated_co(meshes[0])[:, 2]))
        out["heights"] = heights
        # the same take exported from a scene at one metre a unit and from the centimetre one, the rig moved and
        # turned in each (by the same metres): read back, the files pose the same vertices (location keys, the
        # objects' own translations, the bones and the mesh all scaled back to metres)
        for unit in (1.0, 0.01):
            sc = cm_scene()
            sc.unit_settings.scale_length = unit
            assert ops.import_scans(directory=str(src_dir)) == {"FINISHED"}
            assert ops.import_target(filepath=str(target)) == {"FINISHED"}
            assert ops.retarget() == {"FINISHED"}
            rig = sc.scan_retarget.rig
            rig.location, rig.rotation_euler = tuple(np.array([0.4, -0.3, 0.1]) / unit), (0.0, 0.0, 0.5)
            for ext in ("glb", "fbx"):
                for root in ("PELVIS", "ROOT_BONE"):
                    out[f"moved_{unit}_{ext}_{root}"] = call(ops.export, filepath=str(work / f"moved_{unit}_{root}.{ext}"),
                                                             root_motion=root)
        read = {}
        for ext in ("glb", "fbx"):
            for root in ("PELVIS", "ROOT_BONE"):
                for unit in (1.0, 0.01):
                    reset()
                    importer = bpy.ops.import_scene.fbx if ext == "fbx" else bpy.ops.import_scene.gltf
                    importer(filepath=str(work / f"moved_{unit}_{root}.{ext}"))
                    mesh = max((o for o in bpy.data.objects if o.type == "MESH"), key=lambda o: len(o.data.vertices))
                    poses = []
                    for f in (1, 6, 11):
                        bpy.context.scene.frame_set(f)
                        poses.append(evaluated_co(mesh))
                    read[unit] = np.array(poses)
                out[f"moved_{ext}_{root}_err_m"] = float(np.abs(read[1.0] - read[0.01]).max())
                out[f"moved_{ext}_{root}_travel_m"] = float(np.abs(read[1.0][2] - read[1.0][0]).max())
        # a glTF target in metres, Units given as Metres: Blender's importer scales it to the scene's units first
        trimesh.Trimesh(V0 @ np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]]).T, F0, process=False).export(
            work / "target_m.glb")   # glTF's +Y up
        sc = cm_scene()
        out["glb_target"] = call(ops.import_target, filepath=str(work / "target_m.glb"), units="METERS")
        if out["glb_target"][0] == ["FINISHED"]:
            out["glb_target_units_per_metre"] = float(np.ptp(evaluated_co(sc.scan_retarget.target)[:, 2])
                                                      / np.ptp(V0[:, 2]))
        # the active mesh as the target: a body already in the scene at 170 units
        sc = cm_scene()
        ob = bpy.data.objects.new("hero", mod("addon.scan_io").mesh_from_arrays("hero", 100 * V0, F0))
        sc.collection.objects.link(ob)
        bpy.context.view_layer.objects.active = ob
        out["active_target"] = call(ops.import_target)
        return out

    @scenario("objects_in_the_scans")
    def _():
        """Scans with a ball beside the body and a few stray points: the importer drops them as the command does
        (it read the scans as they were: the ball moved the joints half a metre in the command's probe)."""
        rng = np.random.default_rng(0)
        frames = [trimesh.load(f, process=False).vertices for f in sorted(src_dir.glob("*.ply"))]
        (work / "ball").mkdir()
        for i, p in enumerate(frames):
            c = np.median(p, 0) + [0.9, 0, 0]
            c[2] = 0.3
            d = rng.normal(size=(200, 3))
            stray = np.median(p, 0) + [0, 1.5, 0.2] + rng.normal(0, 0.01, (5, 3))
            q = np.concatenate([p, c + 0.3 * d / np.linalg.norm(d, axis=1, keepdims=True), stray])
            trimesh.PointCloud(q).export(work / "ball" / f"{i:04d}.ply")
        out = {}
        for name, folder in (("clean", src_dir), ("ball", work / "ball")):
            reset()
            out[f"{name}_import"] = call(ops.import_scans, directory=str(folder))
            out[f"{name}_shown"] = len(bpy.context.scene.scan_retarget.source.data.vertices)
            assert ops.import_target(filepath=str(target)) == {"FINISHED"}
            out[f"{name}_retarget"] = call(ops.retarget, save_npz=str(work / f"{name}.npz"))
            seq = mod("addon.scan_io").cached_sequence(bpy.context.scene.scan_retarget.source)
            out[f"{name}_notes"] = list(seq.notes) if seq is not None else None
        a, b = np.load(work / "clean.npz"), np.load(work / "ball.npz")
        out["joints_diff_m"] = float(np.abs(a["joints"] - b["joints"]).max())
        out["points_per_frame"] = len(frames[0])
        return out

    @scenario("misread_frames")
    def _():
        """The demo's 40 frames with frames 24-33 turned upside down (half a turn about X about each frame's centre):
        Retarget's report names the scene frames whose source skeleton does not fit the scan, as the command does."""
        frames = [trimesh.load(f, process=False).vertices for f in sorted((DEMO / "source").glob("*.ply"))]
        (work / "turned").mkdir()
        for i, p in enumerate(frames):
            c = p.mean(0)
            trimesh.PointCloud((p - c) * [1, -1, -1] + c if 24 <= i < 34 else p).export(work / "turned" / f"{i:04d}.ply")
        out = {}
        for name in ("plain", "turned", "turned_24fps_from_1001"):
            reset()
            folder = DEMO / "source" if name == "plain" else work / "turned"
            if name.endswith("1001"):
                bpy.context.scene.frame_start = 1001
            assert ops.import_scans(directory=str(folder)) == {"FINISHED"}
            assert ops.import_target(filepath=str(target)) == {"FINISHED"}
            if name.endswith("1001"):
                bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = 24, 1.0   # 0.8 frames a scan
            job = mod("ops.retarget").RetargetJob(bpy.context, "")
            while not job.step():
                pass
            job.finish(bpy.context)
            out[f"{name}_notes"] = job.notes
            out[f"{name}_last_misread"] = bpy.context.scene.scan_retarget.last_misread
            labels = []

            class Layout:       # records the sidebar's labels
                def __getattr__(self, attr):
                    def f(*a, **k):
                        if attr == "label":
                            labels.append(k.get("text", ""))
                        return Layout()
                    return f
            mod("panels.sidebar").VIEW3D_PT_scan_retarget.draw(types.SimpleNamespace(layout=Layout()), bpy.context)
            out[f"{name}_labels"] = labels
            out[f"{name}_start"] = bpy.context.scene.frame_start
        return out

    @scenario("relative_paths")
    def _():
        """A project folder (its scans beside its .blend) saved, moved and opened again: the scans come back (the
        path was stored absolute, so the moved project's scan object kept its saved frame with a console message);
        with Default Relative Paths off only the absolute path is stored. Save Copy elsewhere, a first save that
        fails, and an object appended into a file elsewhere keep reading the scans (a review found each lost them
        when the relative path replaced the absolute one)."""
        import shutil
        sio = mod("addon.scan_io")
        proj = work / "project"
        (proj / "scans").mkdir(parents=True)
        files = sorted(src_dir.glob("*.ply"))
        for f in files:
            shutil.copy(f, proj / "scans" / f.name)

        def src_obj():
            return bpy.context.scene.scan_retarget.source

        def shows(folder, k=2):
            sc = bpy.context.scene
            sc.frame_set(sc.frame_start + k)
            co = evaluated_co(src_obj())
            want = trimesh.load(folder / files[k].name, process=False).vertices
            return bool(co.shape == want.shape and np.abs(co - want).max() < 1e-5)
        out = {}
        # a first save that fails (no such folder) leaves the paths as they were
        reset()
        assert ops.import_scans(directory=str(proj / "scans")) == {"FINISHED"}
        try:
            bpy.ops.wm.save_as_mainfile(filepath=str(work / "no_such_folder" / "x.blend"))
            out["failed_save"] = "saved"
        except RuntimeError:
            out["failed_save"] = "refused"
        out["after_failed_save"] = [sio.source_path(src_obj()), shows(proj / "scans", 3)]
        assert ops.import_target(filepath=str(target)) == {"FINISHED"}
        bpy.ops.wm.save_as_mainfile(filepath=str(proj / "scene.blend"))
        out["stored"] = [src_obj()[sio.SOURCE_KEY], src_obj().get(sio.RELATIVE_KEY)]
        # Save Copy into another folder: the copy holds its own relative path, the session reads on
        (work / "copies").mkdir()
        bpy.ops.wm.save_as_mainfile(filepath=str(work / "copies" / "copy.blend"), copy=True)
        out["after_copy"] = [sio.source_path(src_obj()), shows(proj / "scans", 4)]
        bpy.ops.wm.save_mainfile()
        out["after_resave"] = src_obj().get(sio.RELATIVE_KEY)
        prefs = bpy.context.preferences.filepaths
        prefs.use_relative_paths = False
        bpy.ops.wm.save_as_mainfile(filepath=str(proj / "absolute.blend"))
        out["stored_off"] = [src_obj()[sio.SOURCE_KEY], src_obj().get(sio.RELATIVE_KEY)]
        prefs.use_relative_paths = True
        bpy.ops.wm.save_as_mainfile(filepath=str(proj / "scene.blend"))
        shutil.move(str(proj), str(work / "moved"))
        bpy.ops.wm.open_mainfile(filepath=str(work / "moved" / "scene.blend"))
        out["cached_after_open"] = len(sio._SEQUENCES)      # the file before's sequences left the cache
        out["moved_shows"] = shows(work / "moved" / "scans")
        out["retarget"] = call(ops.retarget)
        bpy.ops.wm.save_mainfile()        # the absolute path follows the move
        out["moved_stored"] = src_obj()[sio.SOURCE_KEY]
        # appended into a file in another folder: its relative path names nothing there, the absolute one is read
        (work / "other").mkdir()
        reset()
        bpy.ops.wm.save_as_mainfile(filepath=str(work / "other" / "other.blend"))
        with bpy.data.libraries.load(str(work / "moved" / "scene.blend"), link=False) as (src, dst):
            dst.objects = [n for n in src.objects if n.endswith("_scans")]
        for o in dst.objects:
            bpy.context.collection.objects.link(o)
        bpy.context.scene.scan_retarget.source = dst.objects[0]
        bpy.context.scene.render.fps = 30       # the scans' rate (a new scene's is 24: the frames would be resampled)
        out["appended_shows"] = shows(work / "moved" / "scans", 5)
        # Save Copy into a subfolder: the copy's relative path ('//../scans') named another, existing folder from
        # the session's file, and the session read it
        (work / "shoot" / "take1" / "scans").mkdir(parents=True)
        (work / "shoot" / "scans").mkdir()
        for f in files:
            shutil.copy(f, work / "shoot" / "take1" / "scans" / f.name)
        shutil.copy(files[0], work / "shoot" / "scans" / files[0].name)      # a folder that is not the take
        reset()
        assert ops.import_scans(directory=str(work / "shoot" / "take1" / "scans")) == {"FINISHED"}
        bpy.ops.wm.save_as_mainfile(filepath=str(work / "shoot" / "take1" / "take.blend"))
        (work / "shoot" / "take1" / "backup").mkdir()
        bpy.ops.wm.save_as_mainfile(filepath=str(work / "shoot" / "take1" / "backup" / "copy.blend"), copy=True)
        out["copy_in_subfolder"] = [sio.source_path(src_obj()), src_obj().get(sio.RELATIVE_KEY)]
        # saved while the scans cannot be reached (the project moved, its scans not copied yet): the relative path
        # is kept, and found once the scans are there
        shutil.move(str(work / "shoot"), str(work / "shoot2"))
        shutil.move(str(work / "shoot2" / "take1" / "scans"), str(work / "away"))
        bpy.ops.wm.open_mainfile(filepath=str(work / "shoot2" / "take1" / "take.blend"))
        bpy.ops.wm.save_mainfile()
        out["saved_unreachable"] = src_obj().get(sio.RELATIVE_KEY)
        shutil.move(str(work / "away"), str(work / "shoot2" / "take1" / "scans"))
        bpy.ops.wm.open_mainfile(filepath=str(work / "shoot2" / "take1" / "take.blend"))
        out["found_later"] = shows(work / "shoot2" / "take1" / "scans")
        # a file of the first version, which stored the relative path in place of the absolute one
        o = src_obj()
        o[sio.SOURCE_KEY] = "//scans"
        del o[sio.RELATIVE_KEY]
        out["first_version_path"] = sio.source_path(o)
        return out

    @scenario("export_skips_scans")
    def _():
        """The exporters step through the take's frames: the scan object, which they do not write, is not redrawn at
        each (9 % of a 3,000-frame glb's export time in a probe's run, not recorded), and shows the current frame
        afterwards."""
        reset()
        assert ops.import_scans(directory=str(src_dir)) == {"FINISHED"}
        assert ops.import_target(filepath=str(target)) == {"FINISHED"}
        assert ops.retarget() == {"FINISHED"}
        sc = bpy.context.scene
        sc.frame_set(sc.frame_start + 3)
        sio = mod("addon.scan_io")
        calls, real = [], sio.show_frame
        sio.show_frame = lambda obj, scene: (calls.append(scene.frame_current), real(obj, scene))
        out = {}
        try:
            for ext in ("glb", "fbx"):
                calls.clear()
                out[ext] = call(ops.export, filepath=str(work / f"skips.{ext}"))
                out[f"{ext}_redraws"] = len(calls)
        finally:
            sio.show_frame = real
        frames = sorted(src_dir.glob("*.ply"))
        want = trimesh.load(frames[3], process=False).vertices
        out["frame"] = sc.frame_current - sc.frame_start
        out["shown_err"] = float(np.abs(evaluated_co(sc.scan_retarget.source) - want).max())
        return out

    @scenario("import_modal")
    def _():
        """Import Scan Sequence in the UI reads the files in a thread, modal over it (no window here: the ticks
        stand for the timer's events): the result is the headless import's; Esc stops the reading at the next
        file and leaves the scene as it was."""
        import time as _time
        reset()
        assert ops.import_scans(directory=str(src_dir)) == {"FINISHED"}
        want = evaluated_co(bpy.context.scene.scan_retarget.source)
        mod("addon.scan_io").forget_sequences()
        reset()
        im = mod("ops.import_scans")
        cls = im.SCAN_RETARGET_OT_import_scans
        tick = types.SimpleNamespace(type="TIMER", value="NOTHING", timer=None)
        esc = types.SimpleNamespace(type="ESC", value="PRESS", timer=None)

        def new_op():
            op = types.SimpleNamespace(reports=[], directory=str(src_dir), filepath="", files=[], fps=30.0,
                                       up_axis="AUTO", units="AUTO", set_scene_range=True, timer=None)
            op.report = lambda kind, msg: op.reports.append(msg)
            for m in ("stop", "build", "chosen"):
                setattr(op, m, (lambda f: lambda *a: f(op, *a))(getattr(cls, m)))
            op.fail = lambda e: (op.reports.append(str(e)), {"CANCELLED"})[1]
            path, names, ext = op.chosen()
            op.job = im.ImportJob(path, names, ext, "AUTO", "AUTO")
            return op
        out = {}
        op = new_op()
        op.job.start()
        results = []
        for _ in range(600):
            results.append(sorted(cls.modal(op, bpy.context, tick)))
            if results[-1] != ["RUNNING_MODAL"]:
                break
            _time.sleep(0.01)
        out["done_results"] = [results[0], results[-1]]
        src = bpy.context.scene.scan_retarget.source
        out["same_as_headless"] = bool(src is not None and np.array_equal(evaluated_co(src), want))
        out["reports"] = op.reports
        # cancelled: the reading slowed to 20 ms a file, Esc once a file is in
        mod("addon.scan_io").forget_sequences()
        reset()
        before = snapshot()
        op = new_op()
        real = op.job._progress
        op.job._progress = lambda i, n: (_time.sleep(0.02), real(i, n))
        op.job.start()
        while op.job.done < 1 and op.job.thread.is_alive():
            _time.sleep(0.005)
        cls.modal(op, bpy.context, tick)
        out["cancel_result"] = sorted(cls.modal(op, bpy.context, esc))
        op.job.thread.join(10)
        out["cancel_at"], out["total"] = op.job.done, op.job.total
        out["thread_alive"] = op.job.thread.is_alive()
        out["cancel_reports"] = op.reports
        out["cancel_changed"] = diff(before, snapshot())
        out["cached_after_cancel"] = len(mod("addon.scan_io")._SEQUENCES)
        # Esc after the last file, while the scans are cleaned (slowed to 1 s): the operator does not wait, and the
        # thread drops what it read once it ends
        sio = mod("addon.scan_io")
        real_cleaned = sio.cleaned
        sio.cleaned = lambda *a, **k: (_time.sleep(1.0), real_cleaned(*a, **k))[1]
        try:
            op = new_op()
            op.job.start()
            while op.job.done < op.job.total or not op.job.total:
                _time.sleep(0.005)
            t0 = _time.perf_counter()
            out["clean_cancel_result"] = sorted(cls.modal(op, bpy.context, esc))
            out["clean_cancel_s"] = _time.perf_counter() - t0
            op.job.thread.join(10)
        finally:
            sio.cleaned = real_cleaned
        out["clean_cancel_cached"] = len(sio._SEQUENCES)
        out["clean_cancel_changed"] = diff(before, snapshot())
        return out

    @scenario("memory")
    def _():
        """What a run holds per frame: the posed vertices (F x V x 3) are not kept when the rig deforms the mesh."""
        setup()
        rt = mod("ops.retarget")
        job = rt.RetargetJob(bpy.context)
        job.step()
        held = sum(a.nbytes for f in job.frames for a in f.values() if hasattr(a, "nbytes"))
        return {"bytes_per_frame": held / len(job), "vertex_bytes": 12 * job.n_vertices,
                "finished": job.finish(bpy.context).startswith("retargeted")}

    # issue 13, item 6: every failure path of every operator leaves the scene exactly as it was ----------------
    @scenario("failures")
    def _():
        out = {}
        (work / "empty").mkdir()
        (work / "corrupt").mkdir()
        (work / "corrupt" / "0000.ply").write_text("ply\nformat nonsense\n")
        (work / "corrupt" / "0001.ply").write_bytes(b"\x00\x01garbage")
        np.savez(work / "one.npz", points=np.zeros((1, 500, 3), np.float32))
        trimesh.PointCloud(np.eye(3)).export(work / "three.ply")
        plate = trimesh.creation.box((2.0, 2.0, 0.05))
        plate.export(work / "plate.glb")
        (work / "broken.glb").write_bytes(b"glTF\x02\x00\x00\x00garbage")
        (work / "a_file").write_text("x")
        data = target.read_bytes()      # cut just after its vertices (3 floats each): Blender read a point cloud
        (work / "cut.ply").write_bytes(data[:data.index(b"end_header\n") + len(b"end_header\n") + 12 * len(V0)])
        reset()
        out["scans_empty_folder"] = failure(ops.import_scans, directory=str(work / "empty"))
        out["scans_corrupt"] = failure(ops.import_scans, directory=str(work / "corrupt"))
        out["scans_one_frame"] = failure(ops.import_scans, filepath=str(work / "one.npz"))
        out["scans_missing"] = failure(ops.import_scans, directory=str(work / "nowhere"))
        out["target_three_points"] = failure(ops.import_target, filepath=str(work / "three.ply"))
        out["target_not_human_glb"] = failure(ops.import_target, filepath=str(work / "plate.glb"))
        out["target_corrupt_glb"] = failure(ops.import_target, filepath=str(work / "broken.glb"))
        out["target_cut_ply"] = failure(ops.import_target, filepath=str(work / "cut.ply"))
        out["target_folder"] = failure(ops.import_target, filepath=str(work / "empty"))
        out["target_missing"] = failure(ops.import_target, filepath=str(work / "nowhere.ply"))
        out["target_active_not_mesh"] = failure(ops.import_target)
        out["retarget_empty_scene"] = failure(ops.retarget)
        out["export_empty_scene"] = failure(ops.export, filepath=str(work / "x.glb"))
        setup()
        out["retarget_npz_not_npz"] = failure(ops.retarget, save_npz=str(work / "x.bin"))
        out["retarget_npz_folder"] = failure(ops.retarget, save_npz=str(work / "empty"))
        out["retarget_npz_is_input"] = failure(ops.retarget, save_npz=str(src_dir / "0000.ply"))
        out["retarget_npz_under_file"] = failure(ops.retarget, save_npz=str(work / "a_file" / "x.npz"))
        rt = mod("ops.retarget")
        real = rt.RetargetJob.write_npz_temp

        def no_space(self, out_):
            raise rt.RetargetError(f"cannot write save_npz {self.save_path}: No space left on device")
        rt.RetargetJob.write_npz_temp = no_space
        try:
            out["retarget_npz_write_fails"] = failure(ops.retarget, save_npz=str(work / "ok.npz"))
        finally:
            rt.RetargetJob.write_npz_temp = real
        # the move into place fails (Windows: the old .npz open in another program): no rig, no temporary file
        import importlib
        cli = importlib.import_module(f"{PKG}.nets.runtime.cli")   # (the job imports it when it writes)
        real_commit = cli.Output.commit

        def held_open(self):
            raise PermissionError(13, "Permission denied")
        cli.Output.commit = held_open
        try:
            out["retarget_npz_commit_fails"] = failure(ops.retarget, save_npz=str(work / "held.npz"))
        finally:
            cli.Output.commit = real_commit
        out["retarget_npz_commit_fails"]["left"] = sorted(p.name for p in work.iterdir() if "held" in p.name
                                                          or p.name.endswith(".part"))
        prefs = bpy.context.preferences.addons[PKG].preferences
        prefs.weights_path = str(work / "empty")
        out["retarget_no_weights"] = failure(ops.retarget)
        prefs.weights_path = ""
        assert ops.retarget() == {"FINISHED"}   # a rig exists: now fail on top of it
        for fn in ("build_armature", "animate", "bind"):
            arm = mod("addon.armature")
            real_fn = getattr(arm, fn)

            def broken(*a, _real=real_fn, **k):
                _real(*a, **k)
                raise RuntimeError("injected")
            setattr(arm, fn, broken)
            try:
                out[f"rerun_fails_in_{fn}"] = failure(ops.retarget)
            finally:
                setattr(arm, fn, real_fn)
        out["export_bad_format"] = failure(ops.export, filepath=str(work / "out.xyz"))
        (work / "dir.glb").mkdir()
        out["export_folder"] = failure(ops.export, filepath=str(work / "dir.glb"))
        out["export_under_file"] = failure(ops.export, filepath=str(work / "a_file" / "out.glb"))
        er = mod("addon.export_rig")
        real_rename = er.rename_bones

        def broken_rename(*a, **k):
            raise RuntimeError("injected")
        er.rename_bones = broken_rename
        try:
            out["export_copies_fail"] = failure(ops.export, filepath=str(work / "m.fbx"), bone_names="MIXAMO")
        finally:
            er.rename_bones = real_rename
        return out

    print("REPORT " + json.dumps(R))
    sys.stdout.flush()
    os._exit(0)   # the bpy 4.2 module can crash at interpreter exit after a glTF export


# ------------------------------------------------------------------------------------------------------------
# the tests (pytest side)
# ------------------------------------------------------------------------------------------------------------

if __name__ != "__main__":
    import pytest

    @pytest.fixture(scope="module")
    def report(tmp_path_factory):
        pytest.importorskip("bpy")
        if not (DEMO / "target.ply").exists():
            pytest.skip("the bundled demo data is missing")
        from test_blender_extension import bpy_report
        return bpy_report(Path(__file__), tmp_path_factory.mktemp("behaviour"))[0]

    from test_blender_extension import scenario

    def one_line(msg):
        return msg and "\n" not in msg and "Traceback" not in msg

    def test_rerun_leaves_one_rig_one_action(report):
        r = scenario(report, "rerun")
        assert r["armature_objects"] == ["target_rig"] and r["armatures"] == ["target_rig"]
        assert r["actions"] == ["target_rig_action"]
        assert len(r["glb_animations"]) == 1
        # keep the previous take: a named action with a fake user, still one animation in the GLB
        assert r["kept_actions"] == {"target_rig_action": False, "target_rig_take_1": True}
        assert r["kept_armatures"] == ["target_rig"] and r["kept_glb_animations"] == 1
        assert r["take_assignable"]

    def test_edit_mode_refused_before_any_work(report):
        r = scenario(report, "edit_mode")
        for op in ("retarget", "export"):
            assert r[op]["result"] == "RuntimeError" and "Object Mode" in r[op]["message"], r[op]
            assert r[op]["changed"] == {}, r[op]["changed"]
        assert r["mode_after"] == "EDIT_MESH" and r["active_after"] == "target"
        # a re-run failing half way keeps the previous rig, its action and the target's groups and modifier
        assert r["half_built"]["result"] == "RuntimeError" and r["half_built"]["changed"] == {}, r["half_built"]

    def test_targets_and_scans_from_other_tools(report):
        r = scenario(report, "other_tools")
        assert r["glb"] == [["FINISHED"], ""], r["glb"]
        w, d, h = r["glb_dims"]
        assert 1.5 < h < 2.2 and d < 0.6   # Z up again, standing
        assert r["stl"] == [["FINISHED"], ""] and r["stl_vertices"] == 13718   # welded by Blender's STL importer
        assert r["mm"] == [["FINISHED"], ""] and 1.5 < r["mm_dims"][2] < 2.2
        assert r["ply_order_kept"]
        assert r["glb_scans"] == [["FINISHED"], ""] and r["glb_scans_up"] == "Y"
        assert r["glb_scans_error_m"] < 1e-5
        assert r["rigged_glb"] == [["FINISHED"], ""], r["rigged_glb"]
        assert r["rigged_glb_left"] == {"objects": ["MESH"], "armatures": 0, "actions": 0, "meshes": 1,
                                        "scene": [250, 24]}, r["rigged_glb_left"]

    def test_findable_and_drivable(report):
        r = scenario(report, "find_and_drive")
        assert r["menus"]["TOPBAR_MT_file_import"] and r["menus"]["TOPBAR_MT_file_export"]
        assert r["menus"]["VIEW3D_MT_object_animation"]
        assert r["file_handlers"]["SCAN_RETARGET_FH_scans"][0] == "scan_retarget.import_scans"
        assert r["file_handlers"]["SCAN_RETARGET_FH_target"][0] == "scan_retarget.import_target"
        assert sorted(r["import_helpers"]) == ["import_scans", "import_target"] and r["export_helpers"] == ["export"]
        assert "*.ply" in r["filter_globs"]["import_scans"] and "*.npz" in r["filter_globs"]["import_scans"]
        assert "*.glb" in r["filter_globs"]["import_target"] and "*.fbx" in r["filter_globs"]["export"]
        assert all(r["descriptions"].values())
        assert r["range_kept"] == [250, 24] and r["range_set"] == [FRAMES, 30]
        assert r["export_noext"] == [["FINISHED"], ""] and r["noext_written"]
        assert r["selection_after_export"] == [r["source_name"]] and r["active_after_export"] == r["source_name"]
        assert r["check_existing"]
        for k in ("fbx_unreal", "glb_in_place", "glb_root_bone"):
            assert r[k] == [["FINISHED"], ""], (k, r[k])
        assert r["scene_after_options"] == {}, r["scene_after_options"]
        assert "root" in r["root_glb_joints"] and "mixamorig:Hips" in r["root_glb_joints"]
        assert r["root_glb_animations"] == 1
        fbx = r["reimport unreal.fbx"]
        assert "mixamorig:Hips" in fbx["bones"] and "root" in fbx["bones"]
        assert all(1.4 < h < 2.3 for h in fbx["height"])   # centimetres in the file, metres after import
        inplace = r["reimport inplace.glb"]["centre"]
        moving = r["reimport root.glb"]["centre"]
        assert abs(inplace[0][1] - inplace[1][1]) < 0.1   # the walk stays in place
        assert abs(moving[0][1] - moving[1][1]) > 0.1     # with a root bone the body still travels
        plain = r["reimport noext.glb"]["centre"]
        assert max(abs(a - b) for f in range(2) for a, b in zip(plain[f], moving[f])) < 0.01   # exactly as before

    def test_poll_with_messages(report):
        r = scenario(report, "poll")
        assert r["empty"]["retarget"][0] is False and "Import Scan Sequence" in r["empty"]["retarget"][1]
        assert r["empty"]["export"][0] is False and "Retarget first" in r["empty"]["export"][1]
        assert all(r["empty_imports"].values())
        for op, (ok, msg) in r["edit_mode"].items():
            assert ok is False and "Object Mode" in msg, (op, msg)
        assert r["ready"]

    def test_long_run_steps_and_cancels(report):
        r = scenario(report, "cancel")
        assert r["progress"] == sorted(r["progress"]) and 0 < r["progress"][0] < r["progress"][-1] < FRAMES
        assert r["results"][:4] == [["RUNNING_MODAL"]] * 4 and r["results"][4] == ["CANCELLED"]
        assert r["panel_progress"] and not r["running_after"]
        assert any("cancelled" in m and "unchanged" in m for m in r["reports"])
        assert r["changed"] == {}, r["changed"]

    def test_references_and_active_collection(report):
        r = scenario(report, "references")
        assert r["retarget_renamed"] == [["FINISHED"], ""]
        assert r["settings"] == ["walker", "hero", "hero_rig"]
        for name in ("walker", "hero", "hero_rig"):
            assert r["objects"][name] == ["Characters"], (name, r["objects"])
        assert r["retarget_hidden"] == [["FINISHED"], ""] and r["export_hidden"] == [["FINISHED"], ""]
        assert r["hidden_glb"] == {"meshes": 1, "skins": 1, "animations": 1}
        assert r["hidden_after"]
        assert r["shared_mesh"]["result"] == "RuntimeError" and "Make Single User" in r["shared_mesh"]["message"]
        assert r["shared_mesh"]["changed"] == {}

    def test_reimport_reads_changed_files(report):
        r = scenario(report, "stale")
        assert r["first"] == FRAMES and r["second"] == 5 and r["frame_end"] == 5
        assert r["shown_matches_file"]

    def test_source_up_axes_as_the_command(report):
        """The scan importer's Up Axis has the command's --source-up choices (built from the same table, a target the
        first three); a head-down (y-down) demo comes in upright with Y Down, also when read again from its files
        (read as Y up it stands on its head); in Automatic the report says it may be upside down and names Y Down.
        save_npz keeps the permissions of a file it replaces."""
        r = scenario(report, "up_axes")
        assert r["items"] == [u.upper().replace("-", "_") for u in r["ups"]] == ["AUTO", "Z", "Y", "Z_DOWN", "Y_DOWN"]
        assert r["target_items"] == r["items"][:3]
        assert r["import"] == [["FINISHED"], ""] and r["up"] == "Y_DOWN"
        assert r["error_m"] < 1e-5 and r["reloaded_error_m"] is not None and r["reloaded_error_m"] < 1e-5
        upright, head_down = r["height"]
        assert upright > 0.5 > head_down, r["height"]
        assert "may be upside down" in r["auto_note"] and "Up Axis Y Down" in r["auto_note"], r["auto_note"]
        assert "upside down" not in r["upright_note"], r["upright_note"]
        assert r["retarget"] == [["FINISHED"], ""] and r["kept_mode"] == "0o640" and r["kept_frames"] == FRAMES

    def test_export_writes_the_rigs_frames(report):
        """A workflow probe: the exporters wrote the scene's frame range. A scene longer than the take gave an FBX of
        250 frames (the last pose held), and a range beside the take's frames a GLB without animation, reported as
        exported; now the rig's frames within the scene's range, or a refusal that names both."""
        r = scenario(report, "export_frames")
        assert r["long_fbx"] == [["FINISHED"], ""] and r["long_glb"] == [["FINISHED"], ""]
        assert r["long_fbx_frames"] == FRAMES, r["long_fbx_frames"]
        assert r["long_glb_times"][0] == FRAMES
        assert r["scene_after"] == [1, 250]
        f = r["beside"]
        assert f["result"] == "RuntimeError" and "101-112" in f["message"] and "1-12" in f["message"], f
        assert f["changed"] == {} and not r["beside_written"], f

    def test_glb_animation_starts_at_zero(report):
        """A workflow probe: the glTF animation started at frame_start / fps, 1/30 s, and 33.4 s in a scene numbered
        from frame 1001 (an engine held the first pose until then)."""
        r = scenario(report, "export_frames")
        assert r["long_glb_times"][1] == 0.0, r["long_glb_times"]
        assert abs(r["long_glb_times"][2] - (FRAMES - 1) / 30) < 1e-4, r["long_glb_times"]
        assert r["vfx_glb"] == [["FINISHED"], ""] and r["vfx_glb_times"][0] == 0.0, r["vfx_glb_times"]
        assert abs(r["vfx_glb_times"][1] - (FRAMES - 1) / 30) < 1e-4, r["vfx_glb_times"]

    def test_scene_frame_rate_other_than_the_scans(report):
        """A workflow probe: 30 fps scans in a scene kept at 24 fps were keyed one scan a frame, so the rig (and the
        files exported from it) played 25 % slow; now resampled on the scene's whole frames, with a note."""
        r = scenario(report, "scene_rate")
        assert r["retarget"][0] == ["FINISHED"]
        assert r["keys"] == [float(k) for k in range(1, 11)], r["keys"]   # 11 scan frames = 8.8 scene frames
        assert max(r["joint_err_m"]) < 1e-4, r["joint_err_m"]
        assert r["shown"] == 5   # the scans play at the same rate
        assert r["export"] == [["FINISHED"], ""]
        assert abs(r["glb_seconds"] - (FRAMES - 1) / 30) <= 1 / 24 + 1e-6, r["glb_seconds"]

    def test_shape_keys_move_with_the_baked_transform(report):
        """A workflow probe: a target with shape keys and an unapplied transform: the bake moved the vertices but
        not the Basis key, which is what Blender shows and deforms (0.5 m off the result)."""
        r = scenario(report, "target_in_a_scene")
        assert r["retarget"] == [["FINISHED"], ""]
        assert r["basis_err_m"] < 1e-5, r["basis_err_m"]
        assert r["frame5_err_m"] < 1e-4, r["frame5_err_m"]

    def test_children_of_the_target_keep_their_place(report):
        """A workflow probe: a child of the target (a hat parented to it) jumped by the target's transform when it
        was baked, and one parented to three vertices (a badge) lost the transform's scale and moved; one parented
        to a vertex stays with it."""
        r = scenario(report, "target_in_a_scene")
        moved = r["children_moved_m"]
        # the badge's frame comes from three float32 vertices 1 to 2 cm apart: 0.1 mm of rounding (0.8 m before)
        assert moved["hat"] < 1e-5 and moved["eye"] < 1e-5 and moved["badge"] < 1e-4, moved

    def test_armature_modifier_first_and_in_its_place(report):
        """A workflow probe: the Armature modifier was appended after a Subdivision Surface (deforming the subdivided
        mesh), and a re-run put it after a Corrective Smooth arranged after it, under another name."""
        r = scenario(report, "target_in_a_scene")
        assert r["stack"] == ["ARMATURE", "SUBSURF"], r["stack"]
        assert r["rerun"] == [["FINISHED"], ""] and r["rerun_stack"]

    def test_failed_rerun_on_a_moved_rig_restores_everything(report):
        """A failure after the bake of a moved rig's transform: the shape keys, the children's parent inverse and the
        target's world matrix (read at once, not when the depsgraph next runs) are as they were."""
        r = scenario(report, "target_in_a_scene")
        f = r["failed"]
        assert f["result"] == "RuntimeError" and f["changed"] == {}, json.dumps(f)[:3000]
        assert r["failed_keys_kept"] and r["failed_inverses_kept"]

    def test_fbx_in_a_centimetre_scene(report):
        """A workflow probe: in a scene with Unit Scale 0.01 the FBX (1 m = 1 unit) held a body 2 cm tall: the exporter
        applied the scene's unit scale to a rig built in metres, as the glTF does not. The files hold metres: read
        back at one metre a unit the body is its 1.7 m; Blender's glTF importer puts it at 170 units in a centimetre
        scene, as its FBX importer does."""
        r = scenario(report, "units_and_shading")
        assert r["fbx"] == [["FINISHED"], ""] and r["glb"] == [["FINISHED"], ""], r
        h = r["heights"]
        for f in ("cm_scene.fbx", "cm_scene.glb"):
            assert 1.5 < h[f"{f} at 1.0"] < 2.3, h
            assert abs(h[f"{f} at 0.01"] / h[f"{f} at 1.0"] - 100) < 1e-3, h

    def test_a_centimetre_scene_holds_the_body_in_its_units(report):
        """A workflow probe: the importers and the rig ignored the scene's Unit Scale, so in a scene at 0.01 (Unreal's
        centimetres) the scans, the target and the rig came in at one metre a unit and showed as 1.7 cm tall, and a
        .glb target given as Metres came in 100 times too tall (Blender's glTF importer scales to the scene's units).
        Now every length in the scene is 100 units a metre, and the arrays saved are still metres."""
        r = scenario(report, "units_and_shading")
        assert r["retarget"] == [["FINISHED"], ""], r
        assert abs(r["scan_units_per_file_metre"] - 100) < 1e-3 and abs(r["target_units_per_file_metre"] - 100) < 1e-3, r
        assert abs(r["scan_units_per_file_metre_at_1.0"] - 1) < 1e-5, r          # redrawn when the Unit Scale changes
        assert abs(r["scan_units_per_file_metre_at_0.01"] - 100) < 1e-3, r
        assert r["bone_heads_err"] < 1e-3 and r["posed_err"] < 1e-2, r        # units: 1e-2 units = 0.1 mm
        assert r["after_export_err"] < 1e-2, r                                 # the export left the scene as it was
        assert 1.0 < r["npz_height_m"] < 2.3, r
        assert r["glb_target"] == [["FINISHED"], ""] and abs(r["glb_target_units_per_metre"] - 100) < 0.01, r
        for ext in ("glb", "fbx"):          # the files from the two scenes, the rig moved and turned, read back alike
            for root in ("PELVIS", "ROOT_BONE"):
                assert r[f"moved_1.0_{ext}_{root}"] == r[f"moved_0.01_{ext}_{root}"] == [["FINISHED"], ""], r
                assert r[f"moved_{ext}_{root}_err_m"] < 1e-4 < 0.01 < r[f"moved_{ext}_{root}_travel_m"], r
        assert r["active_target"] == [["FINISHED"], ""], r

    def test_objects_and_strays_in_the_scans_are_dropped(report):
        """A probe of studio input: the Blender path ran none of the command's checks on the scans, so a ball beside
        the body and stray points were read as the body. Now the importer drops them (with a note), as the command
        does, and the result is the clean scans'."""
        r = scenario(report, "objects_in_the_scans")
        assert r["clean_import"] == r["ball_import"] == r["clean_retarget"] == r["ball_retarget"] == [["FINISHED"], ""], r
        assert r["clean_notes"] == [] and r["ball_shown"] == r["clean_shown"] == r["points_per_frame"], r
        notes = " ".join(r["ball_notes"])
        assert "point(s) lie apart from the body" in notes and "parts apart from the body" in notes, notes
        assert r["joints_diff_m"] < 1e-5, r

    def test_misread_frames_are_named(report):
        """Retarget says which scene frames its source skeleton does not fit (the body upside down there), in the
        scene's frame numbers; the demo as it is gets no such warning."""
        r = scenario(report, "misread_frames")
        assert r["plain_notes"] == [] and r["plain_last_misread"] == "", r
        assert not any(l.startswith("Check frames") for l in r["plain_labels"]), r
        assert len(r["turned_notes"]) == 1 and "far from every bone" in r["turned_notes"][0], r
        # the sidebar keeps the frames to check after the report is gone
        assert r["turned_last_misread"] and r["turned_notes"][0].startswith(f"Frames {r['turned_last_misread']} ("), r
        assert f"Check frames {r['turned_last_misread']}" in r["turned_labels"], r
        runs = r["turned_notes"][0].split("rames ", 1)[1].split(" (")[0].split(", ")
        named = {f for run in runs for f in range(int(run.split("-")[0]), int(run.split("-")[-1]) + 1)}
        first = r["turned_start"] + 24
        assert named and named <= set(range(first, first + 10)), r
        # in a scene at 24 fps from frame 1001, scan i is frame round(1001 + 0.8 i)
        runs = r["turned_24fps_from_1001_notes"][0].split("rames ", 1)[1].split(" (")[0].split(", ")
        named = {f for run in runs for f in range(int(run.split("-")[0]), int(run.split("-")[-1]) + 1)}
        assert r["turned_24fps_from_1001_start"] == 1001 and named, r
        assert named <= {round(1001 + 0.8 * i) for i in range(24, 34)}, r

    def test_a_moved_project_keeps_its_scans(report):
        """The scan sequence's path is stored relative to the .blend as well when the preferences ask for relative
        paths (the default), so a project moved with its scans shows them and retargets; Save Copy (also into a
        subfolder, where the copy's relative path named another folder from the session's file), a failed save, an
        appended object, a save while the scans cannot be reached, and a file of the first version keep reading them
        (two reviews found each lost them)."""
        r = scenario(report, "relative_paths")
        proj = r["stored"][0]
        assert os.path.isabs(proj) and proj.rstrip("/\\").endswith("scans"), r
        assert r["stored"][1] in ("//scans", "//scans/", "//scans\\"), r
        assert r["failed_save"] == "refused" and r["after_failed_save"] == [proj, True], r
        assert r["after_copy"] == [proj, True] and r["after_resave"] == r["stored"][1], r
        assert r["stored_off"] == [proj, ""], r
        assert r["cached_after_open"] == 0 and r["moved_shows"] and r["retarget"] == [["FINISHED"], ""], r
        assert os.path.isabs(r["moved_stored"]) and "moved" in r["moved_stored"], r
        assert r["appended_shows"], r
        assert r["copy_in_subfolder"][0].endswith(os.path.join("take1", "scans")), r
        assert r["copy_in_subfolder"][1] in ("//scans", "//scans/"), r
        assert r["saved_unreachable"] in ("//scans", "//scans/") and r["found_later"], r
        assert os.path.isabs(r["first_version_path"]), r
        assert r["first_version_path"].endswith(os.path.join("shoot2", "take1", "scans")), r

    def test_export_does_not_redraw_the_scans(report):
        r = scenario(report, "export_skips_scans")
        assert r["glb"] == r["fbx"] == [["FINISHED"], ""], r
        assert r["glb_redraws"] == 0 and r["fbx_redraws"] == 0, r
        assert r["frame"] == 3 and r["shown_err"] < 1e-5, r

    def test_import_reads_in_a_thread_and_esc_cancels(report):
        """In the UI the files are read in a thread under a modal operator (a long take's progress in the status bar,
        Esc to cancel): a probe found a 3,000-frame take of meshes would block Blender for minutes with no way out."""
        r = scenario(report, "import_modal")
        assert r["done_results"][-1] == ["FINISHED"] and r["same_as_headless"], r
        assert any(m.startswith(f"{FRAMES} frames") for m in r["reports"]), r
        assert r["cancel_result"] == ["CANCELLED"] and not r["thread_alive"], r
        assert r["total"] == FRAMES and 1 <= r["cancel_at"] < FRAMES, r
        assert any("cancelled" in m and "unchanged" in m for m in r["cancel_reports"]), r
        assert r["cancel_changed"] == {} and r["cached_after_cancel"] == 0, r
        assert r["clean_cancel_result"] == ["CANCELLED"] and r["clean_cancel_s"] < 0.5, r     # Esc did not wait
        assert r["clean_cancel_cached"] == 0 and r["clean_cancel_changed"] == {}, r

    def test_target_without_normals_shaded_smooth(report):
        """A workflow probe: a PLY target without normals came in with every face flat (faceted), so the GLB split its
        13,718 vertices into 82,242."""
        r = scenario(report, "units_and_shading")
        assert r["flat_faces"] == 0 and r["glb_vertices"] == r["mesh_vertices"], r

    def test_retarget_holds_no_posed_vertices(report):
        """A workflow probe: a run kept every frame's posed vertices (12 bytes a vertex a frame: 2.6 MB a frame on a
        219k-vertex target) though the rig deforms the mesh; save_npz poses them in chunks as it writes."""
        r = scenario(report, "memory")
        assert r["finished"]
        assert r["bytes_per_frame"] < 0.1 * r["vertex_bytes"], r

    def test_every_failure_leaves_the_scene_as_it_was(report):
        r = scenario(report, "failures")
        assert len(r) >= 25
        assert "cut short" in r["target_cut_ply"]["message"], r["target_cut_ply"]
        held = r["retarget_npz_commit_fails"]      # the rig was left in the scene when the .npz could not be moved
        assert "open in another program" in held["message"] and held.pop("left") == [], held
        for case, f in r.items():
            assert f["result"] == "RuntimeError", (case, f)
            assert one_line(f["message"]), (case, f["message"])
            assert f["changed"] == {}, (case, f["changed"])

    HEADLESS_BAD = {
        "missing source": ["--source", "{w}/nowhere", "--target", "{t}"],
        "empty source folder": ["--source", "{w}/empty", "--target", "{t}"],
        "corrupt frame": ["--source", "{w}/corrupt", "--target", "{t}"],
        "one frame": ["--source", "{w}/one.npz", "--target", "{t}"],
        "three-point target": ["--source", "{s}", "--target", "{w}/three.ply"],
        "missing target": ["--source", "{s}", "--target", "{w}/nowhere.ply"],
        "bad export format": ["--source", "{s}", "--target", "{t}", "--export", "{w}/out.xyz"],
        "fps nan": ["--source", "{s}", "--target", "{t}", "--fps", "nan"],
        "save-npz is the target": ["--source", "{s}", "--target", "{t}", "--save-npz", "{t}"],
        "save-npz not .npz": ["--source", "{s}", "--target", "{t}", "--save-npz", "{w}/x.bin"],
    }

    @pytest.fixture(scope="module")
    def bad_inputs(tmp_path_factory):
        import numpy as np
        import trimesh
        w = tmp_path_factory.mktemp("headless_bad")
        (w / "empty").mkdir()
        (w / "corrupt").mkdir()
        (w / "corrupt" / "0000.ply").write_text("ply\nformat nonsense\n")
        (w / "corrupt" / "0001.ply").write_text("nonsense")
        np.savez(w / "one.npz", points=np.zeros((1, 500, 3), np.float32))
        trimesh.PointCloud(np.eye(3)).export(w / "three.ply")
        (w / "t").mkdir()
        (w / "t" / "target.ply").write_bytes((DEMO / "target.ply").read_bytes())
        (w / "s").mkdir()
        for i, f in enumerate(sorted((DEMO / "source").glob("*.ply"))[:4]):
            (w / "s" / f.name).write_bytes(f.read_bytes())
        return w

    @pytest.mark.parametrize("case", sorted(HEADLESS_BAD))
    def test_headless_bad_input_exit_2_one_line(case, bad_inputs, tmp_path):
        pytest.importorskip("bpy")
        w = bad_inputs
        args = [a.format(w=w, t=w / "t" / "target.ply", s=w / "s") for a in HEADLESS_BAD[case]]
        if "--export" not in args:
            args += ["--export", str(tmp_path / "out.glb")]
        before = (w / "t" / "target.ply").read_bytes()
        env = {**os.environ, "BLENDER_USER_CONFIG": str(tmp_path / "cfg"), "BLENDER_USER_SCRIPTS": str(tmp_path / "s"),
               "BLENDER_USER_RESOURCES": str(tmp_path / "r")}
        p = subprocess.run([sys.executable, str(ROOT / "ops" / "headless.py"), *args], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=300)
        errors = [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]
        assert p.returncode == 2, (case, p.returncode, p.stderr[-2000:])
        assert "Traceback" not in p.stderr + p.stdout, (case, p.stderr[-2000:])
        assert len(errors) == 1 and len(errors[0]) > len("error: ") + 10, (case, p.stderr[-2000:])
        assert (w / "t" / "target.ply").read_bytes() == before   # an input is never overwritten
        assert not (tmp_path / "out.glb").exists()


if __name__ == "__main__":
    _bpy_main(*(Path(a) for a in sys.argv[sys.argv.index("--") + 1:][:2]))
