"""``scan_retarget.export``: the rigged, animated target as FBX, GLB or glTF (Blender's own exporters).

File > Export > Retargeted Rig (Scan Retarget), or the sidebar. A file browser with an overwrite
warning; the extension follows the format. Exactly the rig, its skinned mesh and its active action are
written (one animation, whatever other actions or takes the file holds); the user's selection and
active object are restored. Options: FBX scale (1 m = 1 unit for Unity / Godot, 100 units for
Unreal), leaf bones, bone names (SPEC 3 or Mixamo), and root motion (on the pelvis as in the scene,
on a ground ``root`` bone for game engines, or in place); names and root motion other than the
scene's are written from temporary copies (``addon.export_rig``), the scene itself is not changed.
"""
from __future__ import annotations

import math
import os

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from ..addon import export_rig, scan_io
from ..addon.state import deselect_all, restore_selection, selection_state
from .base import ReportingOperator, RetargetError, in_scene, object_mode_message, settings
from .retarget import previous_rigs

FORMATS = {"GLB": ".glb", "GLTF_SEPARATE": ".gltf", "FBX": ".fbx"}
BY_EXT = {v: k for k, v in FORMATS.items()}


def rig_and_target(context):
    """(rig, target) of the last retarget in this scene, or raises RetargetError."""
    s = settings(context)
    tgt = s.target
    rig = s.rig
    if in_scene(context, tgt) and not (in_scene(context, rig) and tgt.parent == rig):
        rigs = previous_rigs(tgt, f"{tgt.name}_rig")
        rig = rigs[0] if rigs else None
    if not in_scene(context, tgt) or not in_scene(context, rig):
        raise RetargetError("nothing to export: run Retarget first")
    if not (rig.animation_data and rig.animation_data.action):
        raise RetargetError(f"{rig.name} has no action: run Retarget again")
    return rig, tgt


def export_frames(scene, rig) -> tuple[int, int]:
    """(first, last) scene frames to export: those of the rig's action within the scene's frame range (a range
    trimmed on purpose is kept), or raises RetargetError when the two do not meet."""
    a0, a1 = rig.animation_data.action.frame_range
    a0, a1 = math.floor(a0 + 1e-4), math.ceil(a1 - 1e-4)   # whole frames (an action keyed by hand may not be)
    first, last = max(a0, scene.frame_start), min(a1, scene.frame_end)
    if first > last:
        raise RetargetError(f"the scene's frame range {scene.frame_start}-{scene.frame_end} holds none of "
                            f"{rig.name}'s frames {a0}-{a1}: set the frame range to cover them")
    return first, last


class SCAN_RETARGET_OT_export(ReportingOperator, bpy.types.Operator, ExportHelper):
    """Export the retargeted target (armature, skinned mesh and its animation) as .glb, .gltf or .fbx"""
    bl_idname = "scan_retarget.export"
    bl_label = "Export Rigged Target"
    bl_options = {"REGISTER"}

    filename_ext = ".glb"
    filter_glob: StringProperty(default="*.glb;*.gltf;*.fbx", options={"HIDDEN"})
    filepath: StringProperty(name="File Path", subtype="FILE_PATH", options={"SKIP_SAVE"})
    export_format: EnumProperty(name="Format", default="GLB", items=[
        ("GLB", "glTF Binary (.glb)", "One file: mesh, skin, animation"),
        ("GLTF_SEPARATE", "glTF Separate (.gltf + .bin)", "JSON, binary buffer beside it"),
        ("FBX", "FBX (.fbx)", "Autodesk FBX, for Unity, Unreal and other tools")])
    fbx_scale: EnumProperty(name="FBX Scale", default="METERS", items=[
        ("METERS", "1 m = 1 unit (Unity, Godot)", "Metres with the FBX unit scale (Apply Scalings: FBX Units Scale)"),
        ("CENTIMETERS", "1 m = 100 units (Unreal)", "Centimetres, FBX unit scale 1 (Blender's FBX default)")])
    add_leaf_bones: BoolProperty(name="Add Leaf Bones", default=False,
                                 description="Append an end bone to each bone chain (FBX)")
    bone_names: EnumProperty(name="Bone Names", default="SPEC", items=[
        ("SPEC", "Scan Retarget (SPEC)", "pelvis, left_hip, ... as in the scene"),
        ("MIXAMO", "Mixamo", "mixamorig:Hips, mixamorig:LeftUpLeg, ... for tools that expect Mixamo rigs")])
    root_motion: EnumProperty(name="Root Motion", default="PELVIS", items=[
        ("PELVIS", "On the Pelvis", "As in the scene: the pelvis carries the translation"),
        ("ROOT_BONE", "Ground Root Bone", "A bone 'root' at the ground carries the horizontal motion "
                                          "(root motion in game engines)"),
        ("IN_PLACE", "In Place", "No horizontal motion")])

    @classmethod
    def poll(cls, context):
        msg = object_mode_message(context)
        if not msg:
            try:
                rig_and_target(context)
            except RetargetError as e:
                msg = str(e)
        if msg:
            cls.poll_message_set(msg)
        return not msg

    def invoke(self, context, event):
        if not self.filepath:
            base = os.path.splitext(bpy.data.filepath)[0] if bpy.data.filepath else ""
            name = settings(context).target.name if settings(context).target else "retarget"
            self.filepath = os.path.join(os.path.dirname(base), name) if base else name
        self.check(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def check(self, context):
        """Keep the file name's extension that of the format (the file browser calls this on changes)."""
        old = self.filepath
        base, ext = os.path.splitext(old)
        want = FORMATS[self.export_format]
        if ext.lower() in BY_EXT:
            self.filepath = base + want
        elif os.path.basename(old):
            self.filepath = old + want
        return self.filepath != old

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(self, "export_format")
        layout.prop(self, "bone_names")
        layout.prop(self, "root_motion")
        col = layout.column()
        col.active = self.export_format == "FBX"
        col.prop(self, "fbx_scale")
        col.prop(self, "add_leaf_bones")

    def resolve_path(self) -> str:
        path = os.path.abspath(bpy.path.abspath(self.filepath))
        ext = os.path.splitext(path)[1].lower()
        if ext in BY_EXT:
            self.export_format = BY_EXT[ext]
        elif ext:
            raise RetargetError(f"unknown export format {ext!r}: use .glb, .gltf or .fbx")
        else:
            path += FORMATS[self.export_format]
        if os.path.isdir(path):
            raise RetargetError(f"{path} is a folder: give a file name")
        return path

    def run(self, context):
        if not self.filepath:
            raise RetargetError("give the file to write (.glb, .gltf or .fbx)")
        rig, tgt = rig_and_target(context)
        path = self.resolve_path()
        try:
            os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        except OSError as e:
            raise RetargetError(f"cannot create the folder of {path}: {e.strerror}") from None
        if not os.access(os.path.dirname(path) or ".", os.W_OK):
            raise RetargetError(f"cannot write {path}: the folder is not writable")
        scene = context.scene
        first, last = export_frames(scene, rig)
        sel = selection_state(context)
        copies = None
        kept_range = scene.frame_start, scene.frame_end
        try:
            # the exporters write the scene's frame range: the FBX take held the last pose over the frames past
            # the rig's, and a range beside the rig's frames gave a file without animation, without a word
            scene.frame_start, scene.frame_end = first, last
            unit = scan_io.unit(scene)
            if self.bone_names != "SPEC" or self.root_motion != "PELVIS" or unit != 1.0:
                copies = export_rig.export_copies(context, rig, tgt)
                rig, tgt = copies[0], copies[1]
                if unit != 1.0:   # the files hold metres (glTF's unit; the FBX's as in a scene at one metre a unit)
                    export_rig.to_metres(rig, tgt, 1.0 / unit)
                if self.root_motion == "ROOT_BONE":
                    export_rig.ground_root_bone(context, rig)
                elif self.root_motion == "IN_PLACE":
                    export_rig.in_place(context, rig)
                if self.bone_names == "MIXAMO":
                    export_rig.rename_bones(rig, export_rig.MIXAMO, export_rig.MIXAMO_PREFIX)
            with scan_io.paused():      # the exporter steps through the take's frames; the scans are not written
                self.write(context, rig, tgt, path)
        finally:
            scene.frame_start, scene.frame_end = kept_range
            if copies is not None:
                export_rig.remove_copies(copies)
            restore_selection(context, sel)
        self.report({"INFO"}, f"exported {path} (frames {first}-{last})")
        return {"FINISHED"}

    def write(self, context, rig, tgt, path: str) -> None:
        vl = context.view_layer
        hidden = [o for o in (rig, tgt) if o.hide_get()]
        take = rig.animation_data.action.name if rig.animation_data and rig.animation_data.action else ""
        deselect_all(vl)
        for o in hidden:
            o.hide_set(False)
        try:
            tgt.select_set(True)
            rig.select_set(True)
            vl.objects.active = rig
            if self.export_format == "FBX":
                scale = "FBX_SCALE_UNITS" if self.fbx_scale == "METERS" else "FBX_SCALE_NONE"
                # apply_unit_scale off: the rig handed over is in metres (``run`` scales copies in a scene whose
                # Unit Scale is not 1), one unit a metre as in the glTF
                # the exporter names the one take after the scene ("Scene": a Unity clip, an Unreal animation of
                # that name in every file): the scene goes under the take's name while it writes (where no other
                # scene has that name), and back
                scene = context.scene
                kept_name = scene.name
                if take and take not in bpy.data.scenes:
                    scene.name = take
                try:
                    r = bpy.ops.export_scene.fbx(filepath=path, use_selection=True, object_types={"ARMATURE", "MESH"},
                                                 apply_unit_scale=False, apply_scale_options=scale,
                                                 add_leaf_bones=self.add_leaf_bones, bake_anim=True,
                                                 bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False,
                                                 bake_anim_simplify_factor=0.0, axis_forward="-Z", axis_up="Y")
                finally:
                    if scene.name != kept_name:
                        scene.name = kept_name
            else:
                # slide to zero: the animation starts at 0 s (it started at frame_start / fps: 1/30 s, or 33.4 s
                # in a scene that starts at frame 1001, held still until then in an engine).
                # use_mesh_vertices: a point-cloud target (vertices, no faces) was left out of the file ("Mesh has no
                # primitives and will be omitted"), a GLB with a skeleton and no body, reported as exported; now a
                # skinned POINTS primitive (and the loose vertices of a mesh are kept, not dropped).
                # The animation is named after the rig's action (the take), not "Animation" in every file.
                r = bpy.ops.export_scene.gltf(filepath=path, export_format=self.export_format, use_selection=True,
                                              export_skins=True, export_animations=True,
                                              export_animation_mode="ACTIVE_ACTIONS", export_influence_nb=4,
                                              export_frame_range=True, export_force_sampling=True,
                                              export_anim_single_armature=True, export_anim_slide_to_zero=True,
                                              use_mesh_vertices=True,
                                              export_nla_strips_merged_animation_name=take or "Animation")
        except RuntimeError as e:
            msg = str(e).strip().splitlines()[0].removeprefix("Error: ") if str(e).strip() else ""
            raise RetargetError(f"the {os.path.splitext(path)[1]} exporter failed: {msg}") from None
        finally:
            for o in hidden:
                o.hide_set(True)
        if "FINISHED" not in r:
            raise RetargetError(f"the {os.path.splitext(path)[1]} exporter failed")
