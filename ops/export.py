"""``scan_retarget.export``: the rigged, animated target as FBX, GLB or glTF (Blender's own exporters)."""
from __future__ import annotations

import os

import bpy
from bpy.props import StringProperty

from .base import ReportingOperator, RetargetError, settings


class SCAN_RETARGET_OT_export(ReportingOperator, bpy.types.Operator):
    """Export the retargeted target (armature + skinned mesh + animation) as .glb, .gltf or .fbx"""
    bl_idname = "scan_retarget.export"
    bl_label = "Export Rigged Target"
    bl_options = {"REGISTER"}

    filepath: StringProperty(name="File", subtype="FILE_PATH")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def run(self, context):
        s = settings(context)
        tgt = bpy.data.objects.get(s.target_object)
        rig = bpy.data.objects.get(f"{s.target_object}_rig")
        if tgt is None or rig is None:
            raise RetargetError("nothing to export: run Retarget first")
        path = os.path.abspath(bpy.path.abspath(self.filepath))
        ext = os.path.splitext(path)[1].lower()
        if ext not in (".glb", ".gltf", ".fbx"):
            raise RetargetError(f"unknown export format {ext!r}: use .glb, .gltf or .fbx")
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        if context.object and context.object.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        for o in context.view_layer.objects:
            o.select_set(False)
        tgt.select_set(True)
        rig.select_set(True)
        context.view_layer.objects.active = rig
        scene = context.scene
        if ext == ".fbx":
            r = bpy.ops.export_scene.fbx(filepath=path, use_selection=True, object_types={"ARMATURE", "MESH"},
                                         apply_unit_scale=True, apply_scale_options="FBX_SCALE_UNITS",
                                         add_leaf_bones=False, bake_anim=True, bake_anim_use_all_actions=False,
                                         bake_anim_use_nla_strips=False, bake_anim_simplify_factor=0.0,
                                         axis_forward="-Z", axis_up="Y")
        else:
            r = bpy.ops.export_scene.gltf(filepath=path, export_format="GLB" if ext == ".glb" else "GLTF_SEPARATE",
                                          use_selection=True, export_skins=True, export_animations=True,
                                          export_influence_nb=4, export_frame_range=True,
                                          export_force_sampling=True, export_anim_single_armature=True)
        if "FINISHED" not in r:
            raise RetargetError(f"the {ext} exporter failed")
        self.report({"INFO"}, f"exported {path} (frames {scene.frame_start}-{scene.frame_end})")
        return {"FINISHED"}
