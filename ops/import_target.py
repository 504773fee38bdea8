"""``scan_retarget.import_target``: a T-pose mesh or point cloud file, or the active mesh object."""
from __future__ import annotations

import os

import bpy
from bpy.props import StringProperty

from ..addon import scan_io
from .base import ReportingOperator, RetargetError, settings


class SCAN_RETARGET_OT_import_target(ReportingOperator, bpy.types.Operator):
    """Use a T-pose body as the target: a mesh / point-cloud file, or the active mesh object"""
    bl_idname = "scan_retarget.import_target"
    bl_label = "Import Target"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(name="File", subtype="FILE_PATH")

    def run(self, context):
        from ..nets.scanfiles import check_points, load_points_file
        if self.filepath:
            path = os.path.abspath(bpy.path.abspath(self.filepath))
            if not os.path.isfile(path):
                raise RetargetError(f"target file {path} does not exist")
            V, F = load_points_file(__import__("pathlib").Path(path))
            check_points(V, "target")
            name = os.path.splitext(os.path.basename(path))[0]
            obj = bpy.data.objects.new(name, scan_io.mesh_from_arrays(name, V, F))
            context.scene.collection.objects.link(obj)
        else:
            obj = context.active_object
            if obj is None or obj.type != "MESH":
                raise RetargetError("no file given and the active object is not a mesh: select a T-pose mesh")
            check_points([v.co[:] for v in obj.data.vertices], f"target {obj.name}")
        settings(context).target_object = obj.name
        self.report({"INFO"}, f"target {obj.name}: {len(obj.data.vertices)} vertices")
        return {"FINISHED"}
