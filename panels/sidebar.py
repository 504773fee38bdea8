"""The "Retarget" tab of the 3D viewport sidebar and the status-bar progress (drawing only)."""
from __future__ import annotations

import bpy

from ..addon.preferences import missing_modules


def _job():
    from ..ops.retarget import running_job
    return running_job()


def draw_progress(layout, job) -> None:
    layout.progress(factor=job.fraction, type="BAR", text=f"Retargeting {job.done}/{len(job)} (Esc cancels)")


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
        col.operator("scan_retarget.import_scans", text="Import Scan Sequence...", icon="IMPORT")
        col.prop(s, "source", text="Source")
        col = layout.column(align=True)
        row = col.row(align=True)
        row.operator("scan_retarget.import_target", text="Import Target...", icon="OUTLINER_OB_MESH")
        row.operator_context = "EXEC_DEFAULT"
        row.operator("scan_retarget.import_target", text="Active Mesh", icon="RESTRICT_SELECT_OFF")
        col.prop(s, "target", text="Target")
        box = layout.box()
        box.prop(s, "preset")
        box.prop(s, "points")
        box.prop(s, "in_place")
        box.prop(s, "keep_previous")
        job = _job()
        if job is not None:
            draw_progress(layout, job)
        else:
            row = layout.row()
            row.scale_y = 1.5
            row.operator("scan_retarget.retarget", icon="ARMATURE_DATA")
        col = layout.column(align=True)
        col.prop(s, "rig", text="Rig")
        row = col.row(align=True)
        row.operator("scan_retarget.export", text="Export GLB...", icon="EXPORT").export_format = "GLB"
        row.operator("scan_retarget.export", text="Export FBX...", icon="EXPORT").export_format = "FBX"
        if s.last_frames:
            box = layout.box()
            box.label(text=f"Last run: {s.last_frames} frames in {s.last_seconds:.1f} s")
            box.label(text=f"Online steps: {s.last_fps:.0f} frames/s")
            if s.last_misread:
                box.label(text=f"Check frames {s.last_misread}", icon="ERROR")
                box.label(text="(skeleton far from the scan there)")


def draw_status(self, context):
    job = _job()
    if job is not None:
        draw_progress(self.layout, job)


def register():
    bpy.types.STATUSBAR_HT_header.append(draw_status)


def unregister():
    bpy.types.STATUSBAR_HT_header.remove(draw_status)


classes = (VIEW3D_PT_scan_retarget,)
