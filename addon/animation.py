"""Bulk keyframe writing behind one helper that works on both sides of the Action API change.

Blender 4.4 introduced slotted (layered) actions whose F-curves live in a
channelbag of a keyframe strip; 5.0 removed ``Action.fcurves``; 4.2/4.3 have
no slots. :func:`write_action` takes whole channels as numpy arrays and writes
them with ``keyframe_points.add`` + ``foreach_set`` (one interleaved float32
buffer per curve), never ``keyframe_insert`` in a loop.
"""
from __future__ import annotations

import numpy as np


def _curve_container(action, obj):
    """(new_fcurve(data_path, index, group) callable) for this Blender's Action API."""
    if getattr(action, "is_action_layered", None) is not None and hasattr(action, "slots"):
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
