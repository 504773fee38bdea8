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

    def _handlers():
        """(Blender's handler list, ours) pairs: the scans follow the frame and the Unit Scale, their paths are stored
        relative at a save (and put back after a copy or a failed one), the cache is emptied at a file's opening."""
        h = bpy.app.handlers
        pairs = [(h.frame_change_post, scan_io.frame_change_handler),
                 (h.depsgraph_update_post, scan_io.unit_change_handler), (h.save_pre, scan_io.save_handler),
                 (h.load_post, scan_io.load_handler), (h.save_post, scan_io.saved_handler)]
        if hasattr(h, "save_post_fail"):        # (where Blender tells a failed save)
            pairs.append((h.save_post_fail, scan_io.saved_handler))
        return pairs

    def register():
        properties.register_props()
        for handlers, fn in _handlers():
            if fn not in handlers:
                handlers.append(fn)

    def unregister():
        for handlers, fn in _handlers():
            if fn in handlers:
                handlers.remove(fn)
        scan_io.forget_sequences()
        properties.unregister_props()
else:
    classes = ()
