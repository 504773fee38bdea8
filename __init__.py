# SPDX-License-Identifier: GPL-3.0-or-later
"""Scan Retarget: animate any body shape with the motion of an untracked 4D scan sequence.

Blender extension entry point. Registration runs addon -> ops -> panels from
their ``classes`` tuples and unregisters in reverse. Heavy modules (torch,
the networks) are imported lazily inside operators, never at enable time.
"""
from . import addon, ops, panels

_MODULES = (addon, ops, panels)


def register():
    import bpy
    for module in _MODULES:
        for cls in getattr(module, "classes", ()):
            bpy.utils.register_class(cls)


def unregister():
    import bpy
    for module in reversed(_MODULES):
        for cls in reversed(getattr(module, "classes", ())):
            bpy.utils.unregister_class(cls)
