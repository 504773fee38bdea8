"""Add-on preferences: the weights folder, and what is missing from this Blender's Python."""
from __future__ import annotations

import importlib.util

import bpy
from bpy.props import StringProperty

PACKAGE = __package__.rsplit(".", 1)[0]   # the extension's package (addon/ is one level below)


def missing_modules() -> list[str]:
    """Required modules this Blender's Python lacks (the networks run in numpy)."""
    return [m for m in ("numpy", "trimesh") if importlib.util.find_spec(m) is None]


class ScanRetargetPreferences(bpy.types.AddonPreferences):
    bl_idname = PACKAGE

    weights_path: StringProperty(name="Weights folder", subtype="DIR_PATH",
                                 description="Folder with skr/smrm/skin .safetensors; empty: the shipped preset")

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "weights_path")
        missing = missing_modules()
        if missing:
            box = layout.box()
            box.label(text=f"Missing in this Blender's Python: {', '.join(missing)}", icon="ERROR")
            box.label(text="Reinstall the extension: its bundled wheels provide them.")


def preferences(context):
    addon = context.preferences.addons.get(PACKAGE)
    return addon.preferences if addon else None


classes = (ScanRetargetPreferences,)
