"""Armature, vertex groups and keyframes from numpy arrays (the Blender side of a retarget).

Rotation mapping: SPEC rotations are local relative to world-aligned rest
frames (G_j = G_parent q_j). A pose bone's ``rotation_quaternion`` Q_j is in its
own rest frame B_j (``bone.matrix_local``), and Blender poses W_j = W_p B_p^-1 B_j Q_j.
With W_j = G_j B_j this gives Q_j = B_j^-1 q_j B_j; the root bone's location is
L = B_0^-1 (root - R_0) (armature object at the identity).
"""
from __future__ import annotations

import numpy as np

from ..nets.core.quat import apply as _qrot, multiply as _qmul
from .animation import continuous_quaternions, write_action

RIG_KEY = "scan_retarget_rig"   # custom property on the armature objects built here (addon.properties)


def _qconj(q):
    return q * np.array([1, -1, -1, -1])

# which child a bone's tail points to (others: their only child, or along the parent)
TAIL_CHILD = {"pelvis": "spine1", "spine3": "neck"}
MIN_BONE = 0.01


def bone_tails(rest_joints: np.ndarray, names, parents, unit: float = 1.0) -> np.ndarray:
    """The bones' tails for heads at ``rest_joints``, in Blender units (``unit`` a metre: the fixed lengths below
    are metres)."""
    tails = np.zeros_like(rest_joints)
    for j, name in enumerate(names):
        kids = [c for c, p in enumerate(parents) if p == j]
        if name in TAIL_CHILD:
            kids = [names.index(TAIL_CHILD[name])]
        if len(kids) == 1:
            tails[j] = rest_joints[kids[0]]
        else:  # a leaf: continue the parent segment, or point up
            p = parents[j]
            d = rest_joints[j] - rest_joints[p] if p >= 0 else np.array([0, 0, 0.1 * unit])
            if name == "head":
                d = np.array([0.0, 0.0, 0.12 * rest_joints[0, 2]])
            tails[j] = rest_joints[j] + 0.5 * d
        if np.linalg.norm(tails[j] - rest_joints[j]) < MIN_BONE * unit:
            tails[j] = rest_joints[j] + np.array([0.0, 0.0, 0.05 * unit])
    return tails


def build_armature(context, name: str, rest_joints: np.ndarray, names, parents, collection=None, unit: float = 1.0):
    """An armature object with one bone per joint (heads at the rest joints, the hierarchy of SPEC 3), in Blender
    units (``unit`` a metre, :func:`addon.scan_io.unit`; ``rest_joints`` already in them).

    Linked to ``collection`` (default: the scene's collection), made the active and only selected
    object. Runs in OBJECT mode on entry and exit (enters EDIT mode on the new object in between; a
    collection hidden in the view layer gets the object only after that, Edit Mode needs it visible).
    """
    import bpy

    from .state import deselect_all
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    obj[RIG_KEY] = True
    scene_coll = context.scene.collection
    coll = collection or scene_coll
    coll.objects.link(obj)
    vl = context.view_layer
    shown_by_master = False
    if coll != scene_coll and (vl.objects.get(obj.name) is None or not obj.visible_get(view_layer=vl)):
        scene_coll.objects.link(obj)
        shown_by_master = True
    deselect_all(vl)
    vl.objects.active = obj
    obj.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        tails = bone_tails(np.asarray(rest_joints, np.float64), list(names), list(parents), unit)
        ebs = []
        for j, n in enumerate(names):
            eb = arm.edit_bones.new(n)
            eb.head = tuple(float(x) for x in rest_joints[j])
            eb.tail = tuple(float(x) for x in tails[j])
            eb.roll = 0.0
            ebs.append(eb)
        for j, p in enumerate(parents):
            if p >= 0:
                ebs[j].parent = ebs[p]
                ebs[j].use_connect = False
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        if shown_by_master:
            scene_coll.objects.unlink(obj)
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    return obj


def bone_rest_quaternions(arm_obj, names) -> np.ndarray:
    """(22, 4) wxyz rotations B_j of the bones' rest frames (``matrix_local``)."""
    out = np.zeros((len(names), 4), np.float64)
    for j, n in enumerate(names):
        q = arm_obj.data.bones[n].matrix_local.to_quaternion()
        out[j] = (q.w, q.x, q.y, q.z)
    return out


def to_bone_space(rotations: np.ndarray, root: np.ndarray, rest_joints: np.ndarray, bone_rest: np.ndarray):
    """SPEC (F, 22, 4) local rotations and (F, 3) root -> pose-bone quaternions (F, 22, 4) and root location (F, 3)."""
    B = bone_rest[None]
    Q = _qmul(_qmul(_qconj(B), rotations.astype(np.float64)), B)
    loc = _qrot(np.broadcast_to(_qconj(bone_rest[0]), root.shape[:-1] + (4,)), root - rest_joints[0])
    return continuous_quaternions(Q), loc.astype(np.float32)


def animate(arm_obj, names, rotations, root, rest_joints, frame_start: int, in_place: bool = False,
            frame_step: float = 1.0):
    """Keyframes on every frame: each bone's rotation_quaternion and the root bone's location.

    ``frame_step`` is scene frames per result frame (the scene's frame rate over the scans'): other than 1, the
    motion is resampled at the scene's frames (:func:`resample`) so that it plays in real time there and in what
    the exporters write, still one key per frame on whole frames.
    """
    if in_place:
        root = root.copy()
        root[:, :2] = rest_joints[0, :2]
    Q, loc = to_bone_space(rotations, root, rest_joints, bone_rest_quaternions(arm_obj, names))
    if frame_step != 1.0:
        Q, loc = resample(Q, loc, frame_step)
    channels = []
    for j, n in enumerate(names):
        path = f'pose.bones["{n}"].rotation_quaternion'
        channels += [(path, i, n, Q[:, j, i]) for i in range(4)]
    channels += [(f'pose.bones["{names[0]}"].location', i, names[0], loc[:, i]) for i in range(3)]
    return write_action(arm_obj, f"{arm_obj.name}_action", channels, frame_start)


def resample(Q: np.ndarray, loc: np.ndarray, frame_step: float):
    """(F >= 2, 22, 4) continuous quaternions and (F, 3) locations at result frames 0, 1/step, 2/step, ...:
    the quaternions normalised-lerped, the locations lerped; the last key (the first whole frame at or past
    the end) holds the last result frame."""
    n = int(np.ceil((len(Q) - 1) * frame_step - 1e-6)) + 1
    t = np.minimum(np.arange(n) / frame_step, len(Q) - 1)
    i = np.minimum(np.floor(t).astype(np.int64), len(Q) - 2)
    a = (t - i)[:, None]
    q = Q[i] * (1 - a[:, :, None]) + Q[i + 1] * a[:, :, None]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q.astype(np.float32), (loc[i] * (1 - a) + loc[i + 1] * a).astype(np.float32)


def write_vertex_groups(mesh_obj, weights: np.ndarray, names) -> int:
    """One vertex group per joint with the non-zero weights; returns the number of ``vg.add`` calls.

    Weights come pruned (at most 4 per vertex, renormalised) from the Retargeter.
    Vertices sharing exactly one weight value in a group go in with one call.
    """
    from .state import write_weights
    for n in names:
        old = mesh_obj.vertex_groups.get(n)
        if old is not None:
            mesh_obj.vertex_groups.remove(old)
    calls = 0
    for j, n in enumerate(names):
        vg = mesh_obj.vertex_groups.new(name=n)
        col = weights[:, j]
        idx = np.nonzero(col > 0)[0]
        calls += write_weights(vg, idx, col[idx])
    return calls


def bind(mesh_obj, arm_obj, keep=()) -> None:
    """Armature modifier on the mesh and the mesh parented to the armature (no offset).

    Other Armature modifiers are removed, except those in ``keep`` (a caller that removes them later). The
    new one takes the place of the first Armature modifier in the stack, else the top: appended, it came
    after the user's modifiers (a Subdivision Surface deformed six times the vertices, a Corrective Smooth
    arranged after the first run's Armature ran before the next run's).
    """
    for m in [m for m in mesh_obj.modifiers if m.type == "ARMATURE" and m not in keep]:
        mesh_obj.modifiers.remove(m)
    mods = list(mesh_obj.modifiers)
    at = next((i for i, m in enumerate(mods) if m.type == "ARMATURE"), 0)
    mod = mesh_obj.modifiers.new("Armature", "ARMATURE")
    mod.object = arm_obj
    mod.use_vertex_groups = True
    if at != len(mods):
        mesh_obj.modifiers.move(len(mods), at)
    mesh_obj.parent = arm_obj
    mesh_obj.parent_type = "OBJECT"
    mesh_obj.matrix_parent_inverse.identity()
