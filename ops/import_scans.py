"""``scan_retarget.import_scans``: a folder of per-frame files (or an .npz) as a sequence object."""
from __future__ import annotations

import os

import bpy
from bpy.props import FloatProperty, StringProperty

from ..addon import scan_io
from .base import ReportingOperator, RetargetError, settings


class SCAN_RETARGET_OT_import_scans(ReportingOperator, bpy.types.Operator):
    """Import an untracked scan sequence: a folder of .ply/.obj/.stl/.off/.glb frames or an .npz"""
    bl_idname = "scan_retarget.import_scans"
    bl_label = "Import Scan Sequence"
    bl_options = {"REGISTER", "UNDO"}

    directory: StringProperty(name="Folder", subtype="DIR_PATH")
    filepath: StringProperty(name="File (.npz)", subtype="FILE_PATH")
    fps: FloatProperty(name="FPS", default=30.0, min=1.0, max=240.0)

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def run(self, context):
        path = self.filepath if self.filepath.lower().endswith(".npz") else (self.directory or self.filepath)
        if not path:
            raise RetargetError("choose a folder of scans or an .npz file")
        path = os.path.abspath(bpy.path.abspath(path))
        seq = scan_io.load_sequence(path, context.window_manager)
        if len(seq) < 2:
            raise RetargetError(f"{path} holds {len(seq)} frame(s): a motion needs at least 2")
        scene = context.scene
        name = (os.path.basename(path.rstrip("/\\")) or "scans") + "_scans"
        obj = bpy.data.objects.new(name, scan_io.mesh_from_arrays(name, seq.frame(0)))
        obj[scan_io.SOURCE_KEY] = path
        obj[scan_io.START_KEY] = scene.frame_start
        scene.collection.objects.link(obj)
        scene.frame_end = scene.frame_start + len(seq) - 1
        scene.render.fps = int(round(self.fps))
        scene.render.fps_base = scene.render.fps / self.fps
        s = settings(context)
        s.source_object, s.fps = obj.name, self.fps
        scan_io.show_frame(obj, scene)
        self.report({"INFO"}, f"{len(seq)} frames, {len(seq.points)} points in all")
        return {"FINISHED"}
