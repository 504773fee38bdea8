"""Menu entries (drawing only): File > Import / Export, and Object > Animation. They also make the
operators findable by F3 menu search ("Scan Sequence", "Retarget Target", "Retargeted Rig")."""
from __future__ import annotations

import bpy


def draw_import(self, context):
    self.layout.operator("scan_retarget.import_scans", text="Scan Sequence (Scan Retarget)")
    self.layout.operator("scan_retarget.import_target", text="Retarget Target")


def draw_export(self, context):
    self.layout.operator("scan_retarget.export", text="Retargeted Rig (Scan Retarget) (.glb/.fbx)")


def draw_animation(self, context):
    self.layout.separator()
    self.layout.operator("scan_retarget.retarget", text="Retarget Scan Motion", icon="ARMATURE_DATA")


MENUS = (("TOPBAR_MT_file_import", draw_import), ("TOPBAR_MT_file_export", draw_export),
         ("VIEW3D_MT_object_animation", draw_animation))


def register():
    for menu, fn in MENUS:
        getattr(bpy.types, menu).append(fn)


def unregister():
    for menu, fn in reversed(MENUS):
        getattr(bpy.types, menu).remove(fn)
