"""Bulk keyframe writing and reading behind one helper that works on both sides of the Action API change.

Blender 4.4 made actions slotted (layered): F-curves live in a channelbag of
a keyframe strip, one slot per animated ID, and 5.0 removed ``Action.fcurves``.
Blender 4.2 / 4.3 have legacy actions (4.3 has an experimental slot API with
other arguments, so slots are used from 4.4 on only). :func:`write_action`
takes whole channels as numpy arrays and writes them with
``keyframe_points.add`` + ``foreach_set`` (one interleaved float32 buffer per
curve), never ``keyframe_insert`` in a loop; :func:`read_channels` reads them
back the same way.
"""
from __future__ import annotations

import numpy as np


def uses_slots() -> bool:
    """Whether this Blender writes slotted actions (4.4 and newer)."""
    import bpy
    return bpy.app.version >= (4, 4, 0)


def _curve_container(action, obj):
    """(new_fcurve(data_path, index, group) callable) for this Blender's Action API."""
    if uses_slots():
        slot = action.slots.new(id_type="OBJECT", name=obj.name)
        layer = action.layers.new("Layer") if len(action.layers) == 0 else action.layers[0]
        strip = layer.strips.new(type="KEYFRAME") if len(layer.strips) == 0 else layer.strips[0]
        bag = strip.channelbag(slot, ensure=True)
        obj.animation_data.action = action
        obj.animation_data.action_slot = slot
        groups = {}

        def new(data_path, index, group):
            fc = bag.fcurves.new(data_path, index=index)
            if group:
                if group not in groups:
                    groups[group] = bag.groups.new(group)
                fc.group = groups[group]
            return fc
        return new
    obj.animation_data.action = action   # Blender 4.2 / 4.3: legacy actions

    def new_legacy(data_path, index, group):
        return action.fcurves.new(data_path, index=index, action_group=group or "")
    return new_legacy


def assign(obj, action) -> None:
    """Make ``action`` the active action of ``obj`` (on its first slot where actions have slots)."""
    if obj.animation_data is None:
        obj.animation_data_create()
    obj.animation_data.action = action
    if uses_slots() and len(action.slots) and obj.animation_data.action_slot is None:
        obj.animation_data.action_slot = action.slots[0]


def fcurves(action) -> list:
    """Every F-curve of an action, slotted or legacy."""
    if uses_slots():
        return [fc for layer in action.layers for strip in layer.strips for bag in strip.channelbags
                for fc in bag.fcurves]
    return list(action.fcurves)


def read_channels(action):
    """[(data_path, index, group_name, frames (K,), values (K,))] of every F-curve's keyframes."""
    out = []
    for fc in fcurves(action):
        kp = fc.keyframe_points
        co = np.zeros(2 * len(kp), np.float32)
        kp.foreach_get("co", co)
        out.append((fc.data_path, fc.array_index, fc.group.name if fc.group else "", co[0::2], co[1::2]))
    return out


def write_action(obj, name: str, channels, frame_start: int = 1):
    """Create an action on ``obj`` with one keyframe per frame for each channel.

    Args:
        channels: iterable of (data_path, index, group_name, values (F,)) tuples.
        frame_start: scene frame of values[0].
    Returns:
        the new action.
    """
    import bpy
    action = bpy.data.actions.new(name)
    if obj.animation_data is None:
        obj.animation_data_create()
    new = _curve_container(action, obj)
    for data_path, index, group, values in channels:
        values = np.asarray(values, np.float32)
        n = len(values)
        fc = new(data_path, index, group)
        kp = fc.keyframe_points
        kp.add(n)
        co = np.empty(2 * n, np.float32)
        co[0::2] = frame_start + np.arange(n, dtype=np.float32)
        co[1::2] = values
        kp.foreach_set("co", co)
        kp.foreach_set("interpolation", np.full(n, 1, np.int32))  # LINEAR: exact at every frame
        fc.update()
    return action


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """(F, ..., 4): flip signs so consecutive quaternions have a positive dot (no interpolation flips)."""
    q = np.array(q, np.float32, copy=True)
    for t in range(1, len(q)):
        flip = (q[t] * q[t - 1]).sum(-1) < 0
        q[t][flip] *= -1
    return q
