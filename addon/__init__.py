"""Blender side of Scan Retarget: scene settings, preferences, the writers that turn
``nets`` arrays into Blender data (meshes, armature, vertex groups, actions), what an export
writes (``export_rig``) and what a failure restores (``state``).

Without bpy (plain Python) only the bpy-free helpers are importable.
"""
from __future__ import annotations

try:
    import bpy  # noqa: F401
except ImportError:  # plain Python: only the bpy-free helpers are usable
    bpy = None

if bpy is not None and __package__ != "addon":
    from . import preferences, properties, scan_io

    classes = properties.classes + preferences.classes

    def register():
        properties.register_props()
        if scan_io.frame_change_handler not in bpy.app.handlers.frame_change_post:
            bpy.app.handlers.frame_change_post.append(scan_io.frame_change_handler)
        if scan_io.unit_change_handler not in bpy.app.handlers.depsgraph_update_post:
            bpy.app.handlers.depsgraph_update_post.append(scan_io.unit_change_handler)
        if scan_io.save_handler not in bpy.app.handlers.save_pre:
            bpy.app.handlers.save_pre.append(scan_io.save_handler)
        if scan_io.load_handler not in bpy.app.handlers.load_post:
            bpy.app.handlers.load_post.append(scan_io.load_handler)
        for h in (bpy.app.handlers.save_post, getattr(bpy.app.handlers, "save_post_fail", None)):
            if h is not None and scan_io.saved_handler not in h:     # (a failed save, where Blender tells it)
                h.append(scan_io.saved_handler)

    def unregister():
        if scan_io.frame_change_handler in bpy.app.handlers.frame_change_post:
            bpy.app.handlers.frame_change_post.remove(scan_io.frame_change_handler)
        if scan_io.unit_change_handler in bpy.app.handlers.depsgraph_update_post:
            bpy.app.handlers.depsgraph_update_post.remove(scan_io.unit_change_handler)
        if scan_io.save_handler in bpy.app.handlers.save_pre:
            bpy.app.handlers.save_pre.remove(scan_io.save_handler)
        if scan_io.load_handler in bpy.app.handlers.load_post:
            bpy.app.handlers.load_post.remove(scan_io.load_handler)
        for h in (bpy.app.handlers.save_post, getattr(bpy.app.handlers, "save_post_fail", None)):
            if h is not None and scan_io.saved_handler in h:
                h.remove(scan_io.saved_handler)
        scan_io.forget_sequences()
        properties.unregister_props()
else:
    classes = ()
