"""``scan_retarget.retarget``: run SKR / SMRM / SKIN on the imported source and target, build the rig.

Stages (OBJECT mode throughout, EDIT mode only inside ``build_armature``):
1. read the source sequence and the target mesh (world coordinates);
2. the networks through ``nets.retarget.Retargeter``, one step per frame, with progress;
3. the armature ``<target>_rig``, vertex groups, Armature modifier, parenting, action.
A failure in any stage removes what stage 3 had built and cancels.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import bpy
import numpy as np
from bpy.props import StringProperty

from ..addon import armature, scan_io
from ..addon.preferences import active_runtime, missing_modules, preferences
from .base import ReportingOperator, RetargetError, settings

WEIGHTS = Path(__file__).resolve().parent.parent / "nets" / "weights"


def target_arrays(obj):
    """World-space vertices (V, 3) in the mesh's own order and triangles (T, 3) (or None)."""
    me = obj.data
    V = np.zeros(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", V)
    V = V.reshape(-1, 3)
    M = np.array(obj.matrix_world, np.float64)
    V = (V @ M[:3, :3].T + M[:3, 3]).astype(np.float32)
    me.calc_loop_triangles()
    F = np.zeros(len(me.loop_triangles) * 3, np.int32)
    me.loop_triangles.foreach_get("vertices", F)
    return V, (F.reshape(-1, 3) if len(F) else None)


def bake_transform(obj) -> None:
    """Move the object's transform into its mesh so that it sits at the identity (the rig's space)."""
    M = obj.matrix_world.copy()
    if M != M.Identity(4):
        obj.data.transform(M)
        obj.matrix_world = M.Identity(4)


def run_networks(context, seq, V, F, preset, weights_dir, report, runtime="auto", n_points=0):
    from ..nets.runtime import create_retargeter
    r = create_retargeter(V, F, weights_dir, preset, runtime, n_points or None)
    wm = context.window_manager
    n = len(seq)
    wm.progress_begin(0, n)
    frames = []
    t0 = time.time()
    try:
        for i in range(n):
            frames.append(r.step(seq.frame(i)))
            wm.progress_update(i + 1)
            if report and (i % 25 == 0 or i == n - 1):
                report(f"Retargeting frame {i + 1}/{n}")
    finally:
        wm.progress_end()
    loop_s = time.time() - t0
    out = {k: np.concatenate([f[k] for f in frames]) for k in frames[0]}
    out.update(r.static_outputs())
    return out, loop_s


class SCAN_RETARGET_OT_retarget(ReportingOperator, bpy.types.Operator):
    """Retarget the imported scan sequence onto the target: armature, skin weights and keyframes"""
    bl_idname = "scan_retarget.retarget"
    bl_label = "Retarget"
    bl_options = {"REGISTER", "UNDO"}

    save_npz: StringProperty(name="Save arrays", subtype="FILE_PATH",
                             description="Also write the result arrays (SPEC 7 keys) to this .npz")

    def run(self, context):
        missing = missing_modules()
        if missing:
            raise RetargetError(f"this Blender's Python lacks {', '.join(missing)}: see the add-on preferences")
        from ..nets.skeleton import JOINT_NAMES, PARENTS
        s = settings(context)
        src = bpy.data.objects.get(s.source_object)
        tgt = bpy.data.objects.get(s.target_object)
        if src is None or scan_io.SOURCE_KEY not in src:
            raise RetargetError("no scan sequence: run Import Scan Sequence first")
        if tgt is None or tgt.type != "MESH":
            raise RetargetError("no target mesh: run Import Target first")
        seq = scan_io.load_sequence(src[scan_io.SOURCE_KEY])
        if len(seq) < 2:
            raise RetargetError(f"the sequence has {len(seq)} frame(s): a motion needs at least 2")
        prefs = preferences(context)
        weights_dir = Path(bpy.path.abspath(prefs.weights_path)) if prefs and prefs.weights_path else WEIGHTS / s.preset
        if not (weights_dir / "skr.safetensors").exists():
            raise RetargetError(f"no trained weights in {weights_dir}: choose the weights folder in the preferences")
        t0 = time.time()
        V, F = target_arrays(tgt)
        status = getattr(context.workspace, "status_text_set", None) if context.workspace else None
        runtime = active_runtime(context)
        out, t_net = run_networks(context, seq, V, F, s.preset, weights_dir, status, runtime, s.points)
        if status:
            status(None)
        name = f"{tgt.name}_rig"
        old = bpy.data.objects.get(name)
        built = []
        try:
            if old is not None:
                bpy.data.objects.remove(old, do_unlink=True)
            bake_transform(tgt)
            rig = armature.build_armature(context, name, out["rest_joints"], JOINT_NAMES, PARENTS)
            built.append(rig)
            armature.write_vertex_groups(tgt, out["weights"], JOINT_NAMES)
            armature.bind(tgt, rig)
            start = int(src.get(scan_io.START_KEY, context.scene.frame_start))
            armature.animate(rig, JOINT_NAMES, out["rotations"], out["root"], out["rest_joints"], start, s.in_place)
        except Exception:
            for o in built:
                if o.animation_data and o.animation_data.action:
                    bpy.data.actions.remove(o.animation_data.action)
                bpy.data.objects.remove(o, do_unlink=True)
            for m in [m for m in tgt.modifiers if m.type == "ARMATURE"]:
                tgt.modifiers.remove(m)
            tgt.parent = None
            raise
        if self.save_npz:
            path = os.path.abspath(bpy.path.abspath(self.save_npz))
            os.makedirs(os.path.dirname(path), exist_ok=True)
            np.savez(path, **out, fps=np.float32(s.fps))
        dt = time.time() - t0
        n = len(seq)
        s.last_frames, s.last_seconds, s.last_fps = n, dt, n / max(t_net, 1e-6)
        s.last_runtime = runtime
        self.report({"INFO"}, f"retargeted {n} frames in {dt:.1f} s (online steps at {n / max(t_net, 1e-6):.0f} "
                               f"frames/s, {runtime})")
        return {"FINISHED"}
