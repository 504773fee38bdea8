"""Drag and drop on the 3D viewport (``FileHandler``, Blender 4.1+): frame files or an ``.npz`` dropped
become a scan sequence, a mesh file a target. Blender asks which one when several handlers (its own
importers too) take the same extension."""
from __future__ import annotations

import bpy


class _ViewportDrop:
    """Drops are taken on the 3D viewport only."""

    @classmethod
    def poll_drop(cls, context):
        return context.area is not None and context.area.type == "VIEW_3D"


class SCAN_RETARGET_FH_scans(_ViewportDrop, bpy.types.FileHandler):
    bl_idname = "SCAN_RETARGET_FH_scans"
    bl_label = "Scan Sequence (Scan Retarget)"
    bl_import_operator = "scan_retarget.import_scans"
    bl_file_extensions = ".ply;.obj;.stl;.off;.glb;.npz"


class SCAN_RETARGET_FH_target(_ViewportDrop, bpy.types.FileHandler):
    bl_idname = "SCAN_RETARGET_FH_target"
    bl_label = "Retarget Target (Scan Retarget)"
    bl_import_operator = "scan_retarget.import_target"
    bl_file_extensions = ".ply;.obj;.stl;.off;.glb;.gltf"


classes = (SCAN_RETARGET_FH_scans, SCAN_RETARGET_FH_target)
