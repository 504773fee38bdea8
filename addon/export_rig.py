"""What an export writes when the user asks for other bone names or root motion than the scene's.

:func:`export_copies` makes temporary copies of the rig (armature data and action copied) and of the
skinned mesh (sharing its mesh data), linked to a temporary collection, under the originals' names
(the originals are renamed meanwhile); :func:`remove_copies` removes them and gives the names back.
On the copies:

* :func:`ground_root_bone` adds a bone ``root`` at the origin, parent of the pelvis, carrying the
  pelvis's ground-plane motion (what game engines call root motion); the pelvis keeps the rest.
* :func:`in_place` removes the horizontal root motion.
* :func:`to_metres` scales them from the scene's units to metres (a scene whose Unit Scale is not 1).
* :func:`rename_bones` renames the bones (Blender renames the vertex groups and the F-curves with them),
  e.g. to Mixamo's names.
"""
from __future__ import annotations

import numpy as np

from ..nets.core.quat import apply as _qrot
from .animation import assign, fcurves, read_channels, write_action

MIXAMO = {"pelvis": "Hips", "left_hip": "LeftUpLeg", "right_hip": "RightUpLeg", "spine1": "Spine",
          "left_knee": "LeftLeg", "right_knee": "RightLeg", "spine2": "Spine1", "left_ankle": "LeftFoot",
          "right_ankle": "RightFoot", "spine3": "Spine2", "left_foot": "LeftToeBase", "right_foot": "RightToeBase",
          "neck": "Neck", "left_collar": "LeftShoulder", "right_collar": "RightShoulder", "head": "Head",
          "left_shoulder": "LeftArm", "right_shoulder": "RightArm", "left_elbow": "LeftForeArm",
          "right_elbow": "RightForeArm", "left_wrist": "LeftHand", "right_wrist": "RightHand"}
MIXAMO_PREFIX = "mixamorig:"
ROOT_BONE = "root"


def _qconj(q):
    return q * np.array([1, -1, -1, -1])


def export_copies(context, rig, mesh):
    """(rig copy, mesh copy, collection, renamed pairs) under the originals' names (armature, mesh and action
    copied too); :func:`remove_copies` undoes it."""
    import bpy
    coll = bpy.data.collections.new("scan_retarget_export")
    context.scene.collection.children.link(coll)
    r, m = rig.copy(), mesh.copy()
    r.data, m.data = rig.data.copy(), mesh.data.copy()
    coll.objects.link(r)
    coll.objects.link(m)
    act = rig.animation_data.action if rig.animation_data else None
    pairs = [(rig, r), (rig.data, r.data), (mesh, m), (mesh.data, m.data)]
    if act is not None:
        r.animation_data.action = None
        assign(r, act.copy())
        pairs.append((act, r.animation_data.action))
    m.parent = r
    for mod in m.modifiers:
        if mod.type == "ARMATURE":
            mod.object = r
    names = [o.name for o, _ in pairs]
    for o, _ in pairs:
        o.name = o.name + ".exporting"
    for (_, c), n in zip(pairs, names):
        c.name = n
    return r, m, coll, list(zip([o for o, _ in pairs], names))


def to_metres(rig, mesh, metres: float) -> None:
    """Scale the export copies ``rig`` and ``mesh`` from the scene's units to metres (``metres`` a unit, the
    scene's Unit Scale): the armature's bones, the mesh and its shape keys, every location key, and the objects'
    own and parent-inverse translations, so that each world position is ``metres`` times what it was and nothing
    turns. Blender's glTF exporter writes Blender units as metres whatever the scene's Unit Scale (a body in a
    centimetre scene came out 170 m tall), and its FBX exporter is called so too (``apply_unit_scale`` off)."""
    from mathutils import Matrix
    S = Matrix.Scale(metres, 4)
    rig.data.transform(S)
    mesh.data.transform(S, shape_keys=True)
    for o in (rig, mesh):
        o.matrix_basis.translation *= metres
        o.matrix_parent_inverse.translation *= metres
    act = rig.animation_data.action if rig.animation_data else None
    for fc in fcurves(act) if act is not None else ():
        if fc.data_path.endswith("location"):
            for kp in fc.keyframe_points:
                kp.co[1] *= metres
                kp.handle_left[1] *= metres
                kp.handle_right[1] *= metres
            fc.update()


def remove_copies(copies) -> None:
    """Remove the export copies and their data; give the originals their names back."""
    import bpy
    r, m, coll, renamed = copies
    act = r.animation_data.action if r.animation_data else None
    arm, me = r.data, m.data
    bpy.data.objects.remove(m, do_unlink=True)
    bpy.data.objects.remove(r, do_unlink=True)
    bpy.data.armatures.remove(arm)
    bpy.data.meshes.remove(me)
    if act is not None and act.users == 0:
        bpy.data.actions.remove(act)
    bpy.data.collections.remove(coll)
    for o, n in renamed:
        o.name = n


def _pelvis_world(rig, pelvis: str):
    """(frames (F,), pelvis rest head R0 (3,), rest rotation B0 (4,), pelvis head in world (F, 3)) from the action."""
    chans = read_channels(rig.animation_data.action)
    path = f'pose.bones["{pelvis}"].location'
    loc = {i: (f, v) for p, i, _, f, v in chans if p == path}
    if len(loc) != 3:
        raise ValueError(f"the rig's action has no location keys on {pelvis}")
    frames = loc[0][0]
    L = np.stack([loc[i][1] for i in range(3)], -1).astype(np.float64)
    bone = rig.data.bones[pelvis]
    q = bone.matrix_local.to_quaternion()
    B0 = np.array([q.w, q.x, q.y, q.z])
    R0 = np.array(bone.head_local, np.float64)
    P = R0 + _qrot(np.broadcast_to(B0, L.shape[:-1] + (4,)), L)
    return frames, R0, B0, P, chans


def _rewrite(rig, chans, replace: dict, extra=()):
    """A new action on ``rig``: ``chans`` with the (data_path, index) in ``replace`` given new values, plus ``extra``."""
    import bpy
    old = rig.animation_data.action
    start = int(round(chans[0][3][0])) if chans and len(chans[0][3]) else 1
    channels = [(p, i, g, replace.get((p, i), v)) for p, i, g, _, v in chans] + list(extra)
    name = old.name
    rig.animation_data.action = None
    bpy.data.actions.remove(old)
    return write_action(rig, name, channels, start)


def in_place(context, rig, pelvis: str = "pelvis") -> None:
    """Keep the pelvis over its rest position in the ground plane (height and rotations kept)."""
    frames, R0, B0, P, chans = _pelvis_world(rig, pelvis)
    P = P.copy()
    P[:, :2] = R0[:2]
    L = _qrot(np.broadcast_to(_qconj(B0), P.shape[:-1] + (4,)), P - R0)
    path = f'pose.bones["{pelvis}"].location'
    _rewrite(rig, chans, {(path, i): L[:, i] for i in range(3)})


def ground_root_bone(context, rig, pelvis: str = "pelvis") -> None:
    """Add ``root`` at the origin (identity rest frame), parent of the pelvis, keyed with the pelvis's
    ground-plane position; the pelvis keys the rest, so the mesh moves exactly as before."""
    import bpy
    frames, R0, B0, P, chans = _pelvis_world(rig, pelvis)
    vl = context.view_layer
    active = vl.objects.active
    vl.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        eb = rig.data.edit_bones.new(ROOT_BONE)
        eb.head, eb.tail, eb.roll = (0.0, 0.0, 0.0), (0.0, 0.2, 0.0), 0.0   # along +Y: identity rest frame
        rig.data.edit_bones[pelvis].parent = eb
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        vl.objects.active = active
    rig.pose.bones[ROOT_BONE].rotation_mode = "QUATERNION"
    T = P.copy()
    T[:, 2] = 0.0
    L = _qrot(np.broadcast_to(_qconj(B0), P.shape[:-1] + (4,)), P - T - R0)
    path = f'pose.bones["{pelvis}"].location'
    root_path = f'pose.bones["{ROOT_BONE}"].location'
    _rewrite(rig, chans, {(path, i): L[:, i] for i in range(3)},
             [(root_path, i, ROOT_BONE, T[:, i]) for i in range(3)])


def rename_bones(rig, mapping: dict, prefix: str = "") -> None:
    """Rename the rig's bones in ``mapping`` to ``prefix`` + their new name (others, like ``root``, keep theirs)."""
    for b in rig.data.bones:
        if b.name in mapping:
            b.name = prefix + mapping[b.name]
