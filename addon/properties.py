"""Scene settings of Scan Retarget and the summary of the last run.

Source, target and rig are object references (``PointerProperty``): renaming an
object keeps them, deleting it clears them.
"""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

RIG_KEY = "scan_retarget_rig"   # custom property on the armature objects Retarget builds


def is_source(self, obj) -> bool:
    from .scan_io import SOURCE_KEY
    return obj.type == "MESH" and SOURCE_KEY in obj


def is_target(self, obj) -> bool:
    from .scan_io import SOURCE_KEY
    return obj.type == "MESH" and SOURCE_KEY not in obj


def is_rig(self, obj) -> bool:
    return obj.type == "ARMATURE"


class ScanRetargetSettings(bpy.types.PropertyGroup):
    source: PointerProperty(name="Source", type=bpy.types.Object, poll=is_source,
                            description="Scan sequence object (from Import Scan Sequence)")
    target: PointerProperty(name="Target", type=bpy.types.Object, poll=is_target,
                            description="Target mesh or point cloud in T-pose (from Import Target)")
    rig: PointerProperty(name="Rig", type=bpy.types.Object, poll=is_rig,
                         description="The armature of the last retarget (what Export writes)")
    preset: EnumProperty(name="Model", items=[("compact", "Compact", "Small networks, fast on a CPU"),
                                              ("paper", "Paper", "The paper's widths (if its weights are installed)")],
                         default="compact")
    points: IntProperty(name="Points per frame", default=0, min=0, max=8192,
                        description="Scan points given to the skeleton regressor each frame, 64 or more (0: the "
                                    "weights' own setting; more is slower)")
    fps: FloatProperty(name="FPS", default=30.0, min=1.0, max=240.0,
                       description="Frame rate of the scan sequence (written with the result arrays)")
    in_place: BoolProperty(name="In place", default=False, description="Remove the horizontal root motion")
    keep_previous: BoolProperty(name="Keep previous take", default=False,
                                description="Keep the previous run's animation as a named action "
                                            "(<rig>_take_N, with a fake user) instead of replacing it")
    last_frames: IntProperty(name="Frames")
    last_seconds: FloatProperty(name="Seconds")
    last_fps: FloatProperty(name="Frames per second")
    last_misread: StringProperty(name="Frames to check",
                                 description="The last run's frames whose source skeleton leaves part of the scan "
                                             "far from every bone (upside down, a pose the networks do not read)")


classes = (ScanRetargetSettings,)


def register_props():
    bpy.types.Scene.scan_retarget = bpy.props.PointerProperty(type=ScanRetargetSettings)


def unregister_props():
    del bpy.types.Scene.scan_retarget
