"""``scan_retarget.import_scans``: a folder of per-frame files (or an .npz) as a sequence object.

File > Import > Scan Sequence (Scan Retarget), the sidebar, or frame files dropped on the viewport.
In the file browser: open the folder and press Import (every frame in it), or select some frames,
or pick an ``.npz`` with ``points`` (F, N, 3).
"""
from __future__ import annotations

import math
import os

import bpy
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..addon import scan_io
from ..addon.state import Rollback, deselect_all
from ..nets.core.checks import UPS
from .base import ObjectModePoll, ReportingOperator, RetargetError, object_mode_message, settings

FRAME_GLOB = "*.ply;*.obj;*.stl;*.off;*.glb;*.npz"
UP_HELP = {"auto": "The format's convention (glTF: Y up, others: Z up), or whichever axis gives a standing body",
           "z": "Z is up (Blender, SPEC)",
           "y": "Y is up (glTF, many scanners and game tools)",
           "z-down": "Z points down: the body stands on its head in the file (turned half a turn about X)",
           "y-down": "Y points down (a camera's frame, as OpenCV's)"}
# the Up Axis choices are the command's --source-up ones (nets.core.checks.UPS, turned by the same table), so
# that the two cannot drift: 'y-down' is 'Y_DOWN' here; a target takes the first three (no down axes)
UP_ITEMS = [(u.upper().replace("-", "_"), "Automatic" if u == "auto" else f"{u[0].upper()} "
             f"{'Down' if u.endswith('-down') else 'Up'}", UP_HELP.get(u, "")) for u in UPS]
TARGET_UP_ITEMS = UP_ITEMS[:3]
UNIT_ITEMS = [("AUTO", "Automatic", "Metres, centimetres or millimetres: whichever gives a human height"),
              ("METERS", "Metres", "One unit is one metre"),
              ("CENTIMETERS", "Centimetres", "One unit is one centimetre"),
              ("MILLIMETERS", "Millimetres", "One unit is one millimetre")]


def chosen_source(directory: str, filepath: str, files) -> tuple[str, tuple]:
    """(folder or .npz path, chosen frame names or ()) from the file browser's or a script's arguments."""
    names = tuple(f.name for f in files if f.name) if files is not None else ()
    if filepath.lower().endswith(".npz") and os.path.isfile(bpy.path.abspath(filepath)):
        return os.path.abspath(bpy.path.abspath(filepath)), ()
    folder = directory or (filepath if filepath and os.path.isdir(bpy.path.abspath(filepath)) else
                           os.path.dirname(filepath) if filepath else "")
    if not folder:
        return "", ()
    folder = os.path.abspath(bpy.path.abspath(folder))
    if len(names) == 1 and names[0].lower().endswith(".npz"):
        return os.path.join(folder, names[0]), ()
    if len(names) >= 2:
        return folder, tuple(n for n in names if not n.lower().endswith(".npz"))
    return folder, ()   # no file or one frame clicked: the whole folder


class SCAN_RETARGET_OT_import_scans(ObjectModePoll, ReportingOperator, bpy.types.Operator, ImportHelper):
    """Import an untracked 4D scan sequence (one point cloud or mesh per frame, no correspondence): a folder \
of .ply/.obj/.stl/.off/.glb frames, some selected frames, or an .npz"""
    bl_idname = "scan_retarget.import_scans"
    bl_label = "Import Scan Sequence"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default=FRAME_GLOB, options={"HIDDEN"})
    directory: StringProperty(name="Folder", subtype="DIR_PATH", options={"SKIP_SAVE", "HIDDEN"})
    filepath: StringProperty(name="File (.npz)", subtype="FILE_PATH", options={"SKIP_SAVE", "HIDDEN"})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={"SKIP_SAVE", "HIDDEN"})
    fps: FloatProperty(name="Frame Rate", default=30.0, min=1.0, max=240.0,
                       description="Frames per second of the scan sequence")
    up_axis: EnumProperty(name="Up Axis", items=UP_ITEMS, default="AUTO")
    units: EnumProperty(name="Units", items=UNIT_ITEMS, default="AUTO")
    set_scene_range: BoolProperty(name="Set Frame Range and Frame Rate", default=True,
                                  description="Make the scene's frame range and frame rate those of the sequence")

    def invoke(self, context, event):
        return self.invoke_popup(context)   # dropped files: a confirmation popup; else the file browser

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(self, "fps")
        layout.prop(self, "up_axis")
        layout.prop(self, "units")
        layout.prop(self, "set_scene_range")
        col = layout.box().column(align=True)
        col.label(text="Open the folder of frames and Import,", icon="INFO")
        col.label(text="or select some frames, or one .npz")

    def run(self, context):
        path, names, ext = self.chosen()
        o = self.options
        if bpy.app.background or context.window is None or not o.is_invoke or o.is_repeat or o.is_repeat_last:
            # a script (bpy.ops from the Text Editor, the console, another add-on: the call returns with the object
            # made), headless, or the redo panel and Repeat Last, which must finish in the call (Blender repeats an
            # operator through execute and cannot repeat a modal one): read here, then build
            return self.build(context, read_sequence(path, names, ext, self.up_axis, self.units,
                                                     wm=context.window_manager))
        # in the UI: the files are read in a thread (no Blender data touched there), the operator modal over it, so
        # that a long take (a 200-frame folder of 219k-vertex meshes took 9 to 12 s, 3,000 such frames would take
        # minutes: a probe's runs, not recorded) shows its progress in the status bar and Esc cancels it
        scan_io.prune_sequences()
        self.job = ImportJob(path, names, ext, self.up_axis, self.units)
        self.job.start()
        wm = context.window_manager
        self.timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        return {"RUNNING_MODAL"}

    def stop(self, context) -> None:
        wm = context.window_manager
        if getattr(self, "timer", None) is not None:
            wm.event_timer_remove(self.timer)
            wm.progress_end()
            self.timer = None
        if context.workspace:
            context.workspace.status_text_set(None)

    def modal(self, context, event):
        job = self.job
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel()
            self.stop(context)
            self.report({"WARNING"}, f"Import cancelled at frame {job.done}/{job.total or '?'}: the scene is unchanged")
            return {"CANCELLED"}
        if event.type != "TIMER" or event.timer != self.timer:
            return {"PASS_THROUGH"}
        if job.thread.is_alive():
            what = f"Reading scan {job.done}/{job.total}" if job.done < job.total or not job.total else \
                "Looking for stray points, a floor and objects in the scans"
            if context.workspace:
                context.workspace.status_text_set(f"{what}: Esc to cancel")
            context.window_manager.progress_update(100 * job.done // max(job.total, 1))
            return {"RUNNING_MODAL"}
        self.stop(context)
        try:
            if job.error is not None:
                raise job.error
            msg = object_mode_message(context)     # (the user may have gone into Edit Mode meanwhile)
            if msg:
                raise RetargetError(f"{msg}; the scans were read but not imported: import them again there")
            return self.build(context, job.result)
        except Exception as e:  # noqa: BLE001
            return self.fail(e)

    def cancel(self, context):
        if getattr(self, "job", None) is not None:
            self.job.cancel()
        self.stop(context)

    def chosen(self) -> tuple[str, tuple, str]:
        """(folder or .npz path, chosen frame names, the frames' extension), checked."""
        from ..nets.core.inputs import FORMATS
        path, names = chosen_source(self.directory, self.filepath, self.files)
        if not path:
            raise RetargetError("choose a folder of scans or an .npz file")
        if not (math.isfinite(self.fps) and self.fps >= 1):
            raise RetargetError(f"frame rate {self.fps}: give the scans' frames per second (1 to 240)")
        if not os.path.exists(path):
            raise RetargetError(f"source {path} does not exist")
        bad = [n for n in names if os.path.splitext(n)[1].lower() not in FORMATS]
        if bad:
            raise RetargetError(f"{bad[0]} is not a scan frame: use {'/'.join(FORMATS)} files")
        ext = os.path.splitext(names[0] if names else path)[1].lower()
        if not ext and os.path.isdir(path):
            first = scan_io.frame_files(path)[:1]
            ext = os.path.splitext(first[0])[1].lower() if first else ""
        return path, names, ext

    def build(self, context, read: tuple):
        """The sequence object from :func:`read_sequence`'s result, all or nothing."""
        path, names, seq, up, scale, note = read
        scan_io.remember(seq, path, names, up, scale)
        scene = context.scene
        stem = os.path.basename(path.rstrip("/\\"))
        name = (os.path.splitext(stem)[0] if path.lower().endswith(".npz") else stem or "scans") + "_scans"
        rollback = Rollback(context)
        try:
            obj = bpy.data.objects.new(name, scan_io.mesh_from_arrays(name, seq.frame(0)))
            scan_io.tag_source(obj, path, names, up, scale, scene.frame_start, self.fps)
            context.collection.objects.link(obj)
            deselect_all(context.view_layer)
            if context.view_layer.objects.get(obj.name) is not None:
                obj.select_set(True)
                context.view_layer.objects.active = obj
            scan_io.show_frame(obj, scene)
        except Exception:
            rollback.undo()
            raise
        if self.set_scene_range:
            scene.frame_end = scene.frame_start + len(seq) - 1
            scene.render.fps = max(1, int(round(self.fps)))
            scene.render.fps_base = scene.render.fps / self.fps
        s = settings(context)
        s.source, s.fps = obj, self.fps
        extra = f"; {note}" if note else ""
        self.report({"INFO"}, f"{len(seq)} frames, {len(seq.points)} points in all{extra}")
        return {"FINISHED"}


class Cancelled(Exception):
    """Raised in the reader's progress callback once the import is cancelled."""


class ImportJob:
    """:func:`read_sequence` in a thread: ``done`` / ``total`` files read so far; ``result`` or ``error`` once the
    thread ends; :meth:`cancel` stops it at the next file (without waiting for it)."""

    def __init__(self, path: str, names, ext: str, up_axis: str, units: str):
        import threading
        self.args = (path, names, ext, up_axis, units)
        self.done = self.total = 0
        self.result = self.error = None
        self.cancelled = threading.Event()
        self.thread = threading.Thread(target=self._run, name="scan_retarget_import", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _progress(self, i: int, n: int) -> None:
        self.done, self.total = i, n
        if self.cancelled.is_set():
            raise Cancelled()

    def _run(self) -> None:
        try:
            self.result = read_sequence(*self.args, progress=self._progress, prune=False)
        except BaseException as e:  # noqa: BLE001 - handed to the main thread, which reports it
            self.error = e
        if self.cancelled.is_set() and self.result is not None:    # cancelled after the last file (while the
            path, names, seq, up, scale, _ = self.result             # scans were cleaned): not kept either
            scan_io.forget(path, names, up, scale)
            self.result = None

    def cancel(self) -> None:
        """Stop at the next file; the main thread does not wait (the cleaning after the last file, a second or
        more on a long take, is not stopped: the thread ends by itself and drops what it read)."""
        self.cancelled.set()


def read_sequence(path: str, names, ext: str, up_axis: str, units: str, wm=None, progress=None,
                  prune: bool = True) -> tuple:
    """The files read, their axes and units chosen, what the command drops dropped (no Blender data touched unless
    ``wm`` or ``prune``): (path, names, sequence, up, scale, note)."""
    raw = scan_io.load_sequence(path, names, "Z", 1.0, wm, clean=False, progress=progress, prune=prune)
    if len(raw) < 2:
        raise RetargetError(f"{path} holds {len(raw)} frame(s): a motion needs at least 2")
    sample = [raw.frame(i) for i in sorted({0, len(raw) // 2, len(raw) - 1})]
    up, scale, note = scan_io.choose_axes(sample, "Y" if ext in scan_io.Y_UP_FORMATS else "Z",
                                          up_axis, units, upside_down_hint=True)
    seq = scan_io.converted(raw, path, names, up, scale)
    if os.path.isdir(path):   # dropped frames (0041 then 0043): said, as the command says it
        from ..nets.core.inputs import frame_gaps
        gaps = frame_gaps([os.path.basename(f) for f in scan_io.frame_files(path, names)])
        note = "; ".join(n for n in (note, gaps.removeprefix("source: ")) if n)
    note = "; ".join(n for n in [note] + seq.notes if n)   # stray points, a floor, objects apart: dropped
    return path, names, seq, up, scale, note
