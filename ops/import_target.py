"""``scan_retarget.import_target``: a T-pose mesh or point cloud file, or the active mesh object.

Files go through Blender's own importers (PLY, OBJ, STL, glTF) so that axes, units and welding are
theirs: PLY / OBJ / STL without axis conversion and without merging (vertex order kept; the STL
importer welds the triangle soup), glTF converted from its Y up by the importer. ``.off`` has no
Blender importer and is read with trimesh. Then the up axis and units are chosen (automatic: the
first of Z / Y up and metres / centimetres / millimetres that gives a standing human) and baked
into the mesh, which sits at the identity transform, in the scene's units (``addon.scan_io.unit``). Without a
file, the active mesh object is used.
"""
from __future__ import annotations

import os
from pathlib import Path

import bpy
import numpy as np
from bpy.props import EnumProperty, StringProperty
from bpy_extras.io_utils import ImportHelper
from mathutils import Matrix

from ..addon import scan_io
from ..addon.state import Rollback, deselect_all
from .base import ObjectModePoll, ReportingOperator, RetargetError, editable_message, in_scene, settings
from .import_scans import TARGET_UP_ITEMS, UNIT_ITEMS

TARGET_GLOB = "*.ply;*.obj;*.stl;*.off;*.glb;*.gltf"
TARGET_FORMATS = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf")


def blender_import(context, path: str) -> None:
    """Import ``path`` with Blender's importer for its format (objects land in the active collection)."""
    ext = os.path.splitext(path)[1].lower()
    axes = {"forward_axis": "Y", "up_axis": "Z"}   # no conversion: the file's own axes
    try:
        if ext == ".ply":
            r = bpy.ops.wm.ply_import(filepath=path, merge_verts=False, **axes)
        elif ext == ".obj":
            r = bpy.ops.wm.obj_import(filepath=path, use_split_objects=False, use_split_groups=False,
                                      validate_meshes=False, **axes)
        elif ext == ".stl":
            r = bpy.ops.wm.stl_import(filepath=path, **axes)
        elif ext in (".glb", ".gltf"):
            r = bpy.ops.import_scene.gltf(filepath=path, merge_vertices=False)
        else:   # .off: trimesh, vertex order kept
            from ..nets.core.inputs import load_points_file
            V, F = load_points_file(Path(path))
            name = os.path.splitext(os.path.basename(path))[0]
            context.collection.objects.link(bpy.data.objects.new(name, scan_io.mesh_from_arrays(name, V, F)))
            return
    except RuntimeError as e:
        msg = str(e).strip().splitlines()[0].removeprefix("Error: ") if str(e).strip() else "unreadable"
        raise RetargetError(f"{path}: Blender's {ext} importer failed ({msg}); is it a valid {ext} file?") from None
    if "FINISHED" not in r:
        raise RetargetError(f"{path}: Blender's {ext} importer could not read it; is it a valid {ext} file?")


def one_mesh_object(context, new_objects, name: str):
    """The imported meshes as one object at the identity transform, other imported objects removed."""
    meshes = [o for o in new_objects if o.type == "MESH"]
    if not meshes:
        raise RetargetError(f"{name}: the file holds no mesh or point cloud")
    for o in meshes:
        o.data = o.data.copy() if o.data.users > 1 else o.data
        M = o.matrix_world.copy()
        o.parent = None
        o.data.transform(M)
        o.matrix_world = Matrix.Identity(4)
        for m in list(o.modifiers):
            o.modifiers.remove(m)
    obj = meshes[0]
    if len(meshes) > 1:
        with context.temp_override(active_object=obj, object=obj, selected_objects=meshes,
                                   selected_editable_objects=meshes):
            bpy.ops.object.join()
    for o in new_objects:
        try:
            if o != obj:
                bpy.data.objects.remove(o, do_unlink=True)
        except ReferenceError:   # joined away
            pass
    obj.name = name
    obj.data.name = name
    return obj


def shade_smooth_if_flat(me) -> None:
    """A body whose file has no normals (PLY without them, STL) comes in with every face flat: shown faceted, and
    the glTF exporter split its vertices per face (82,242 for the demo's 13,718). A body is a smooth surface; a
    file's own normals or smooth faces are kept."""
    if len(me.polygons) == 0 or me.has_custom_normals:
        return
    smooth = np.zeros(len(me.polygons), bool)
    me.polygons.foreach_get("use_smooth", smooth)
    if not smooth.any():
        me.shade_smooth()


def remove_unused(ids) -> None:
    """Remove those of ``ids`` (imported with the target) that nothing uses: armatures, actions, bone shapes."""
    while True:
        unused = []
        for i in ids:
            try:
                if i.users == 0 and not i.use_fake_user:
                    unused.append(i)
            except ReferenceError:
                pass
        if not unused:
            return
        bpy.data.batch_remove(unused)
        ids = [i for i in ids if all(i is not u for u in unused)]


class SCAN_RETARGET_OT_import_target(ObjectModePoll, ReportingOperator, bpy.types.Operator, ImportHelper):
    """Use a body in T-pose as the retarget target: a mesh or point-cloud file (.ply/.obj/.stl/.off/.glb/.gltf) \
through Blender's importers, or, without a file, the active mesh object"""
    bl_idname = "scan_retarget.import_target"
    bl_label = "Import Target"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default=TARGET_GLOB, options={"HIDDEN"})
    filepath: StringProperty(name="File", subtype="FILE_PATH", options={"SKIP_SAVE", "HIDDEN"})
    up_axis: EnumProperty(name="Up Axis", items=TARGET_UP_ITEMS, default="AUTO")
    units: EnumProperty(name="Units", items=UNIT_ITEMS, default="AUTO")

    def invoke(self, context, event):
        return self.invoke_popup(context)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(self, "up_axis")
        layout.prop(self, "units")

    def run(self, context):
        from ..nets.core.checks import heading_fix
        from ..nets.core.inputs import check_target
        if not self.filepath:
            return self.use_active(context, check_target)
        path = os.path.abspath(bpy.path.abspath(self.filepath))
        ext = os.path.splitext(path)[1].lower()
        if os.path.isdir(path):
            raise RetargetError(f"target {path} is a folder: choose one {'/'.join(TARGET_FORMATS)} file")
        if not os.path.isfile(path):
            raise RetargetError(f"target file {path} does not exist")
        if ext not in TARGET_FORMATS:
            raise RetargetError(f"target {os.path.basename(path)}: use a {'/'.join(TARGET_FORMATS)} file")
        if ext == ".ply":   # Blender's importer read a binary PLY cut just after its vertices as a point cloud
            from ..nets.core.inputs import check_ply
            check_ply(Path(path), os.path.basename(path))
        rollback = Rollback(context)
        scene = context.scene
        timing = (scene.frame_start, scene.frame_end, scene.frame_current, scene.render.fps, scene.render.fps_base)
        try:
            blender_import(context, path)
            new = [i for i in rollback.new_ids() if isinstance(i, bpy.types.Object)]
            obj = one_mesh_object(context, new, os.path.splitext(os.path.basename(path))[0])
            remove_unused(rollback.new_ids())
            shade_smooth_if_flat(obj.data)
            V, tris = scan_io.mesh_arrays(obj.data)
            u = scan_io.unit(scene)
            # the file's own units: Blender's glTF importer has already scaled the file's metres to the scene's
            # units (a .glb in metres came in 100 times too tall for Units: Metres in a centimetre scene)
            g = 1.0 / u if ext in scan_io.Y_UP_FORMATS else 1.0
            V = V * np.float32(g) if g != 1.0 else V
            up, scale, note = scan_io.choose_axes([V], "Z", self.up_axis, self.units)
            M = scan_io.conversion_matrix(up, scale)
            M[:3, :3] *= u * g                  # file units -> metres -> the scene's units
            if not np.array_equal(M, np.eye(4)):
                obj.data.transform(Matrix(M.tolist()))
            V = scan_io.convert(V, up, scale)   # metres, for the checks
            turn, turned = heading_fix(V, tris, obj.name)      # a body not facing -Y (SPEC 4): turned about Z
            if turn is not None:
                obj.data.transform(Matrix(turn.tolist()).to_4x4())
                V = (np.asarray(V, np.float32) @ turn.T).astype(np.float32)
                note = ", ".join(n for n in (note, f"turned {turned.split('turned ', 1)[1]}") if n)
            check_target(V)
            deselect_all(context.view_layer)
            if context.view_layer.objects.get(obj.name) is not None:
                obj.select_set(True)
                context.view_layer.objects.active = obj
        except Exception:
            rollback.undo()
            raise
        finally:   # an importer may set the scene's frame range or rate (glTF animations): a target has none
            (scene.frame_start, scene.frame_end, scene.frame_current, scene.render.fps,
             scene.render.fps_base) = timing
        settings(context).target = obj
        extra = f"; {note}" if note else ""
        self.report({"INFO"}, f"target {obj.name}: {len(obj.data.vertices)} vertices{extra}")
        return {"FINISHED"}

    def use_active(self, context, check_target):
        obj = context.active_object
        if obj is None or obj.type != "MESH":
            raise RetargetError("no file given and the active object is not a mesh: select a T-pose mesh")
        if scan_io.SOURCE_KEY in obj:
            raise RetargetError(f"{obj.name} is the scan sequence: choose the target body")
        if not in_scene(context, obj):
            raise RetargetError(f"{obj.name} is not in this scene")
        msg = editable_message(obj, "target")
        if msg:
            raise RetargetError(msg)
        V, _ = scan_io.mesh_arrays(obj.data, obj.matrix_world)
        check_target(np.asarray(V) / scan_io.unit(context.scene))   # metres
        settings(context).target = obj
        self.report({"INFO"}, f"target {obj.name}: {len(obj.data.vertices)} vertices")
        return {"FINISHED"}
