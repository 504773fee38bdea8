"""Leaving the scene as it was: what an operator restores when it fails or is cancelled.

* :class:`Rollback` records which data blocks exist, the selection and the
  active object; :meth:`Rollback.undo` removes every data block created since
  (objects, meshes, armatures, actions, materials, images, collections ...) and
  restores the selection.
* :class:`ObjectState` records what a retarget changes on an existing mesh
  object (vertex groups and their weights, modifiers, parent, transform,
  vertex positions, shape keys, its children's parent inverse) and puts it back.
"""
from __future__ import annotations

import numpy as np

_SKIP = {"window_managers", "screens", "workspaces"}


def id_collections():
    """(name, collection) of every ``bpy.data`` collection of data blocks."""
    import bpy
    out = []
    for p in bpy.data.bl_rna.properties:
        if p.type != "COLLECTION" or p.identifier in _SKIP:
            continue
        t = getattr(bpy.types, p.fixed_type.identifier, None)
        if t is not None and issubclass(t, bpy.types.ID):
            out.append((p.identifier, getattr(bpy.data, p.identifier)))
    return out


def layer_objects(view_layer) -> list:
    """The view layer's objects (skipping bases of objects removed since: the view layer resyncs lazily)."""
    return [o for o in view_layer.objects if o is not None]


def deselect_all(view_layer) -> None:
    for o in layer_objects(view_layer):
        if o.select_get():
            o.select_set(False)


def selection_state(context):
    vl = context.view_layer
    return {"selected": [o for o in layer_objects(vl) if o.select_get()], "active": vl.objects.active}


def restore_selection(context, sel) -> None:
    vl = context.view_layer
    keep = set()
    for o in sel["selected"]:
        try:
            keep.add(o.as_pointer())
        except ReferenceError:
            pass
    for o in layer_objects(vl):
        want = o.as_pointer() in keep
        if o.select_get() != want:
            try:
                o.select_set(want)
            except RuntimeError:   # not selectable in this view layer
                pass
    try:
        vl.objects.active = sel["active"]
    except (ReferenceError, RuntimeError):
        vl.objects.active = None


class Rollback:
    """Remove what was created after this point and restore the selection."""

    def __init__(self, context):
        self.context = context
        self.before = {name: {i.as_pointer() for i in coll} for name, coll in id_collections()}
        self.selection = selection_state(context)

    def new_ids(self) -> list:
        out = []
        for name, coll in id_collections():
            old = self.before.get(name, set())
            out += [i for i in coll if i.as_pointer() not in old]
        return out

    def undo(self) -> None:
        import bpy
        new = self.new_ids()
        if new:
            bpy.data.batch_remove(new)
        restore_selection(self.context, self.selection)


def read_vertex_groups(obj):
    """[(name, lock_weight, vertex indices (K,), weights (K,))] of a mesh object's vertex groups."""
    rows = [[] for _ in obj.vertex_groups]
    for v in obj.data.vertices:
        for g in v.groups:
            rows[g.group].append((v.index, g.weight))
    out = []
    for vg, r in zip(obj.vertex_groups, rows):
        a = np.array(r, np.float64).reshape(-1, 2)
        out.append((vg.name, vg.lock_weight, a[:, 0].astype(np.int64), a[:, 1].astype(np.float32)))
    return out


def write_weights(vg, idx: np.ndarray, vals: np.ndarray) -> int:
    """Add (idx, vals) to a vertex group, one ``vg.add`` per run of equal weights; returns the call count."""
    if len(idx) == 0:
        return 0
    add = vg.add
    order = np.argsort(vals, kind="stable")
    idx, vals = idx[order], vals[order]
    cuts = np.nonzero(np.diff(vals))[0] + 1
    calls = 0
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(vals)]):
        add(idx[a:b].tolist(), float(vals[a]), "REPLACE")
        calls += 1
    return calls


class ObjectState:
    """What a retarget may change on a mesh object, recorded so that :meth:`restore` puts it back."""

    def __init__(self, obj):
        self.obj = obj
        me = obj.data
        self.co = np.zeros(3 * len(me.vertices), np.float32)
        me.vertices.foreach_get("co", self.co)
        self.groups = read_vertex_groups(obj)
        self.active_group = obj.vertex_groups.active_index
        self.modifiers = [m for m in obj.modifiers]
        self.mod_names = [m.name for m in obj.modifiers]
        self.parent = obj.parent
        self.parent_type, self.parent_bone = obj.parent_type, obj.parent_bone
        self.parent_inverse = obj.matrix_parent_inverse.copy()
        self.basis = obj.matrix_basis.copy()
        self.world = obj.matrix_world.copy()
        keys = me.shape_keys.key_blocks if me.shape_keys else ()   # moved with the mesh by the transform's bake
        self.keys = []
        for kb in keys:
            co = np.zeros(3 * len(kb.data), np.float32)
            kb.data.foreach_get("co", co)
            self.keys.append((kb, co))
        self.children = [(c, c.matrix_parent_inverse.copy()) for c in obj.children]   # the bake's compensation

    def restore(self) -> None:
        obj, me = self.obj, self.obj.data
        keep = {m.as_pointer() for m in self.modifiers}
        for m in [m for m in obj.modifiers if m.as_pointer() not in keep]:
            obj.modifiers.remove(m)
        for m, name in zip(obj.modifiers, self.mod_names):
            m.name = name
        now = np.zeros(3 * len(me.vertices), np.float32)
        me.vertices.foreach_get("co", now)
        if len(now) == len(self.co) and not np.array_equal(now, self.co):
            me.vertices.foreach_set("co", self.co)
            me.update()
        if [(g.name, g.lock_weight) for g in obj.vertex_groups] != [(g[0], g[1]) for g in self.groups] or \
                self._weights_changed():
            obj.vertex_groups.clear()
            for name, lock, idx, vals in self.groups:
                vg = obj.vertex_groups.new(name=name)
                write_weights(vg, idx, vals)
                vg.lock_weight = lock
        if len(obj.vertex_groups):
            obj.vertex_groups.active_index = self.active_group
        for kb, co in self.keys:
            kb.data.foreach_set("co", co)
        if self.keys:
            me.update()
        for c, inverse in self.children:
            c.matrix_parent_inverse = inverse
        obj.parent = self.parent
        obj.parent_type, obj.parent_bone = self.parent_type, self.parent_bone
        obj.matrix_parent_inverse = self.parent_inverse
        obj.matrix_world = self.world   # read at once, not stale until the depsgraph runs (a moved rig's offset)
        obj.matrix_basis = self.basis

    def _weights_changed(self) -> bool:
        now = read_vertex_groups(self.obj)
        return any(not (np.array_equal(a[2], b[2]) and np.array_equal(a[3], b[3])) for a, b in zip(now, self.groups))
