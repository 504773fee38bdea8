"""The "Retarget" tab of the 3D viewport sidebar (drawing only)."""
from __future__ import annotations

import bpy

from ..addon.preferences import active_runtime, missing_modules


class VIEW3D_PT_scan_retarget(bpy.types.Panel):
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Retarget"
    bl_label = "Scan Retarget"

    def draw(self, context):
        layout = self.layout
        s = context.scene.scan_retarget
        missing = missing_modules()
        if missing:
            box = layout.box()
            box.label(text=f"Missing: {', '.join(missing)}", icon="ERROR")
            box.label(text="See Preferences > Add-ons > Scan Retarget")
        col = layout.column(align=True)
        col.operator("scan_retarget.import_scans", icon="IMPORT")
        col.prop_search(s, "source_object", context.scene, "objects", text="Source")
        col.operator("scan_retarget.import_target", icon="OUTLINER_OB_MESH")
        col.prop_search(s, "target_object", context.scene, "objects", text="Target")
        box = layout.box()
        box.prop(s, "preset")
        box.prop(s, "points")
        box.prop(s, "fps")
        box.prop(s, "in_place")
        box.label(text=f"Runtime: {active_runtime(context)}", icon="SETTINGS")
        row = layout.row()
        row.scale_y = 1.5
        row.operator("scan_retarget.retarget", icon="ARMATURE_DATA")
        row = layout.row(align=True)
        row.operator("scan_retarget.export", text="Export GLB").filepath = "//retarget.glb"
        row.operator("scan_retarget.export", text="Export FBX").filepath = "//retarget.fbx"
        if s.last_frames:
            box = layout.box()
            box.label(text=f"Last run: {s.last_frames} frames in {s.last_seconds:.1f} s")
            box.label(text=f"Online steps: {s.last_fps:.0f} frames/s ({s.last_runtime})")


classes = (VIEW3D_PT_scan_retarget,)
