# SPDX-License-Identifier: GPL-3.0-or-later
"""Scan Retarget: animate any body shape with the motion of an untracked 4D scan sequence.

Blender extension entry point. Registration runs addon -> ops -> panels: each
module's ``classes`` tuple, then its ``register()``; unregistration runs in
reverse. Heavy modules (torch, the networks) are imported inside operators,
never when the extension is enabled.
"""
from . import addon, ops, panels

_MODULES = (addon, ops, panels)


def register():
    import bpy
    for module in _MODULES:
        for cls in getattr(module, "classes", ()):
            bpy.utils.register_class(cls)
        if hasattr(module, "register"):
            module.register()


def unregister():
    import bpy
    for module in reversed(_MODULES):
        if hasattr(module, "unregister"):
            module.unregister()
        for cls in reversed(getattr(module, "classes", ())):
            bpy.utils.unregister_class(cls)
