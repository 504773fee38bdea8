"""Add-on preferences: weights, device, and what is missing from this Blender's Python."""
from __future__ import annotations

import importlib.util

import bpy
from bpy.props import EnumProperty, StringProperty

PACKAGE = __package__.rsplit(".", 1)[0]   # the extension's package (addon/ is one level below)


def missing_modules() -> list[str]:
    return [m for m in ("torch", "trimesh") if importlib.util.find_spec(m) is None]


def _devices(self, context):
    items = [("cpu", "CPU", "Run the networks on the CPU")]
    try:
        import torch
        if torch.cuda.is_available():
            items.append(("cuda", "CUDA", torch.cuda.get_device_name(0)))
    except ImportError:
        pass
    return items


class ScanRetargetPreferences(bpy.types.AddonPreferences):
    bl_idname = PACKAGE

    weights_path: StringProperty(name="Weights folder", subtype="DIR_PATH",
                                 description="Folder with skr/smrm/skin .safetensors; empty: the shipped preset")
    device: EnumProperty(name="Device", items=_devices)

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "weights_path")
        layout.prop(self, "device")
        missing = missing_modules()
        if missing:
            box = layout.box()
            box.label(text=f"Missing in this Blender's Python: {', '.join(missing)}", icon="ERROR")
            box.label(text="Install them into Blender's Python (python -m pip install torch trimesh).")


def preferences(context):
    addon = context.preferences.addons.get(PACKAGE)
    return addon.preferences if addon else None


classes = (ScanRetargetPreferences,)
