"""Add-on preferences: weights, device, and what is missing from this Blender's Python."""
from __future__ import annotations

import importlib.util

import bpy
from bpy.props import EnumProperty, StringProperty

PACKAGE = __package__.rsplit(".", 1)[0]   # the extension's package (addon/ is one level below)


def missing_modules() -> list[str]:
    """Required modules this Blender's Python lacks (torch is optional: numpy runs the networks)."""
    return [m for m in ("numpy", "trimesh") if importlib.util.find_spec(m) is None]


def active_runtime(context) -> str:
    """'torch' or 'numpy': what Retarget will use with the current preferences."""
    from ..nets.runtime import resolve, torch_available
    prefs = preferences(context)
    want = prefs.runtime if prefs else "auto"
    return resolve("numpy" if want == "torch" and not torch_available() else want)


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
    runtime: EnumProperty(name="Runtime", default="auto", items=[
        ("auto", "Automatic", "PyTorch when this Blender's Python has it, else numpy"),
        ("torch", "PyTorch", "The training framework (needs torch in Blender's Python)"),
        ("numpy", "numpy", "Built-in numpy runtime: no extra install")])

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "weights_path")
        layout.prop(self, "runtime")
        layout.prop(self, "device")
        layout.label(text=f"Active runtime: {active_runtime(context)}")
        missing = missing_modules()
        if missing:
            box = layout.box()
            box.label(text=f"Missing in this Blender's Python: {', '.join(missing)}", icon="ERROR")
            box.label(text="Reinstall the extension: its bundled wheels provide them.")


def preferences(context):
    addon = context.preferences.addons.get(PACKAGE)
    return addon.preferences if addon else None


classes = (ScanRetargetPreferences,)
