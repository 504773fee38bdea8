"""Scene settings of Scan Retarget and the summary of the last run."""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty


class ScanRetargetSettings(bpy.types.PropertyGroup):
    source_object: StringProperty(name="Source", description="Scan sequence object (from Import Scans)")
    target_object: StringProperty(name="Target", description="Target mesh in T-pose")
    preset: EnumProperty(name="Model", items=[("compact", "Compact", "Small networks, fast on a CPU"),
                                              ("paper", "Paper", "The paper's widths (if its weights are installed)")],
                         default="compact")
    points: IntProperty(name="Points per frame", default=0, min=0, max=16384,
                        description="Scan points given to the skeleton regressor each frame (0: the model's own)")
    fps: FloatProperty(name="FPS", default=30.0, min=1.0, max=240.0)
    in_place: BoolProperty(name="In place", default=False, description="Remove the horizontal root motion")
    last_frames: IntProperty(name="Frames")
    last_seconds: FloatProperty(name="Seconds")
    last_fps: FloatProperty(name="Frames per second")
    last_runtime: StringProperty(name="Runtime")


classes = (ScanRetargetSettings,)


def register_props():
    bpy.types.Scene.scan_retarget = bpy.props.PointerProperty(type=ScanRetargetSettings)


def unregister_props():
    del bpy.types.Scene.scan_retarget
