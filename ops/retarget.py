"""``scan_retarget.retarget``: run SKR / SMRM / SKIN on the imported source and target, build the rig.

A :class:`RetargetJob` runs in stages:
1. checks, before any work: Object Mode, source and target in the scene and editable, weights,
   the ``save_npz`` path (folder created, never an input file);
2. the networks (``nets.runtime.Retargeter``), one online step per frame: from the sidebar a
   modal operator runs them a slice at a time on a timer, with a progress bar in the sidebar and the
   status bar, Esc cancels; from a script or in the background they run at once;
3. the scene, all or nothing (OBJECT mode throughout, EDIT mode only inside ``build_armature``): the
   armature ``<target>_rig`` in the active collection, its action, the vertex groups, the Armature
   modifier and parenting. The previous rig of the target, its armature and action are removed only
   once the new one is complete (or its action is kept as ``<rig>_take_N``), so one rig and one
   action per target remain after any number of runs. A failure or a cancel leaves the scene as it was.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import bpy
import numpy as np
from bpy.props import StringProperty

from ..addon import armature, scan_io
from ..addon.preferences import missing_modules, preferences
from ..addon.state import ObjectState, Rollback
from .base import ReportingOperator, RetargetError, editable_message, in_scene, object_mode_message, settings

WEIGHTS = Path(__file__).resolve().parent.parent / "nets" / "weights"
_RUNNING: list["RetargetJob"] = []   # the job a modal Retarget is running (drawn by the panel and status bar)


def running_job():
    return _RUNNING[0] if _RUNNING else None


def target_arrays(obj, unit: float = 1.0):
    """World-space vertices (V, 3) in metres (the scene's ``unit`` Blender units a metre, :func:`scan_io.unit`), in
    the mesh's own order, and triangles (T, 3) (or None)."""
    V, F = scan_io.mesh_arrays(obj.data, obj.matrix_world)
    return (V if unit == 1.0 else (V / np.float32(unit)).astype(np.float32)), F


def bake_transform(obj) -> None:
    """Move the object's transform into its mesh so that it sits at the identity (the rig's space).

    The shape keys move with the mesh (``Mesh.transform`` leaves them by default, and the Basis key, which is
    what Blender shows, stayed where the transform had been). The object's children keep their place: those
    parented to the object get the transform in their parent inverse (they jumped by it); those parented to
    vertices get in theirs what their parent's new frame changed, measured: one vertex gives a position alone,
    which does not move, but three give a frame that carried the object's scale (a child moved 0.8 m under a
    target scaled 2, turned and moved; a scratch run, not recorded).
    """
    M = obj.matrix_world.copy()
    obj.parent = None
    vertex_children = []
    if M != M.Identity(4):
        vertex_children = [(c, c.matrix_world.copy()) for c in obj.children if c.parent_type != "OBJECT"]
        obj.data.transform(M, shape_keys=True)
        for child in obj.children:
            if child.parent_type == "OBJECT":
                child.matrix_parent_inverse = M @ child.matrix_parent_inverse
    obj.matrix_world = M.Identity(4)
    if vertex_children:
        bpy.context.view_layer.update()     # the vertices' frames as they are now
        for c, W in vertex_children:        # world = parent frame @ parent inverse @ basis, kept at W
            B = c.matrix_basis.copy()
            c.matrix_parent_inverse = (c.matrix_parent_inverse @ B @ c.matrix_world.inverted_safe() @ W
                                       @ B.inverted_safe())


def unit_message(name: str, V, unit: float) -> None:
    """Refuses a target whose height in metres (``V`` read at the scene's ``unit``) is no body's while a factor of
    10, 100 or 1000 would make it one: its data was made at another Unit Scale (changed since Import Target), and
    the networks' check would speak of metres and of the command's options."""
    from ..nets.core.checks import HEIGHT_M
    lo, hi = HEIGHT_M
    h = float(np.ptp(V[:, 2])) if len(V) else 0.0
    if lo <= h <= hi or not any(lo <= h * f <= hi for f in (1e-3, 1e-2, 1e-1, 10, 100, 1000)):
        return
    raise RetargetError(f"{name} is {h:.3g} m tall in this scene ({h * unit:.4g} units at its Unit Scale "
                        f"{1 / unit:g}): a body is {lo}-{hi} m. If the Unit Scale changed since Import Target, set it "
                        "back, or import the target again")


def previous_rigs(tgt, name: str) -> list:
    """The armature objects earlier runs built for this target (its parent, its modifiers' objects, ``name``)."""
    found = []
    cands = [tgt.parent] + [m.object for m in tgt.modifiers if m.type == "ARMATURE"] + [bpy.data.objects.get(name)]
    for o in cands:
        if o is not None and o.type == "ARMATURE" and o.get(armature.RIG_KEY) and o not in found:
            found.append(o)
    return found


def source_message(context) -> str:
    s = settings(context)
    if not in_scene(context, s.source) or scan_io.SOURCE_KEY not in s.source:
        return "no scan sequence: run Import Scan Sequence first"
    if not in_scene(context, s.target) or s.target.type != "MESH":
        return "no target: run Import Target first (a file, or the active mesh)"
    return ""


def npz_path(save_npz: str, inputs) -> str:
    """The checked absolute path of ``save_npz`` (its folder created); '' when not asked."""
    if not save_npz:
        return ""
    path = os.path.abspath(bpy.path.abspath(save_npz))
    if not path.lower().endswith(".npz"):
        raise RetargetError(f"save_npz {path}: the file name must end in .npz")
    if os.path.isdir(path):
        raise RetargetError(f"save_npz {path} is a folder, not a file name")
    real = os.path.realpath(path)
    for p in inputs:
        if os.path.exists(p) and os.path.realpath(p) == real:
            raise RetargetError(f"save_npz {path} is an input file: choose another name")
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
    except OSError as e:
        raise RetargetError(f"cannot create the folder of save_npz {path}: {e.strerror}") from None
    if not os.access(os.path.dirname(path), os.W_OK):
        raise RetargetError(f"save_npz {path}: the folder is not writable")
    return path


class RetargetJob:
    """One retarget run: :meth:`step` the networks until done, then :meth:`finish` the scene."""

    def __init__(self, context, save_npz: str = ""):
        msg = object_mode_message(context) or source_message(context)
        if msg:
            raise RetargetError(msg)
        missing = missing_modules()
        if missing:
            raise RetargetError(f"this Blender's Python lacks {', '.join(missing)}: see the add-on preferences")
        s = settings(context)
        self.src, self.tgt = s.source, s.target
        msg = editable_message(self.tgt, "target")
        if msg:
            raise RetargetError(msg)
        if self.tgt == self.src or scan_io.SOURCE_KEY in self.tgt:
            raise RetargetError(f"{self.tgt.name} is the scan sequence: choose the target body (Import Target)")
        source = scan_io.object_source(self.src)
        inputs = [source["path"]]   # the result never overwrites the source's files
        if os.path.isdir(source["path"]):
            try:
                inputs += scan_io.frame_files(source["path"], source["files"])
            except OSError:
                pass
        self.save_path = npz_path(save_npz, inputs)
        prefs = preferences(context)
        self.weights_dir = (Path(bpy.path.abspath(prefs.weights_path)) if prefs and prefs.weights_path
                            else WEIGHTS / s.preset)
        if not (self.weights_dir / "skr.safetensors").exists():
            raise RetargetError(f"no trained weights in {self.weights_dir}: choose the weights folder in the "
                                "preferences")
        self.seq = scan_io.load_sequence(**source, wm=context.window_manager)   # a reopened file reads it here
        if len(self.seq) < 2:
            raise RetargetError(f"the sequence has {len(self.seq)} frame(s): a motion needs at least 2")
        self.preset, self.points = s.preset, s.points
        if 0 < self.points < 64:
            raise RetargetError(f"Points per frame is {self.points}: give 0 (the weights' setting) or 64 to 8192")
        self.fps = float(self.src.get(scan_io.FPS_KEY, s.fps))   # the rate the sequence was imported at
        self.in_place, self.keep_previous = s.in_place, s.keep_previous
        self.start = int(self.src.get(scan_io.START_KEY, context.scene.frame_start))
        self.t0 = time.time()
        from ..nets.runtime import Retargeter as NumpyRetargeter
        self.unit = scan_io.unit(context.scene)     # the networks read metres, the scene holds its units
        V, F = target_arrays(self.tgt, self.unit)
        unit_message(self.tgt.name, V, self.unit)
        self.n_vertices = len(V)
        self.net = NumpyRetargeter(V, F, self.weights_dir, self.preset, self.points or None)
        self.frames, self.t_net, self.fed = [], 0.0, 0
        self.notes: list[str] = []      # said after the result, once it is built (finish)

    def __len__(self) -> int:
        return len(self.seq)

    @property
    def done(self) -> int:
        """Scans fed to the network (its outputs lag by the latency, collected at the end)."""
        return self.fed

    @property
    def fraction(self) -> float:
        return self.done / max(len(self), 1)

    def step(self, budget_s: float = float("inf"), max_frames: int | None = None) -> bool:
        """Run frames for about ``budget_s`` seconds (at most ``max_frames``); True when every frame is done."""
        t0 = time.perf_counter()
        stop = len(self) if max_frames is None else min(len(self), self.done + max_frames)
        while self.done < stop and time.perf_counter() - t0 < budget_s:
            # without the posed vertices: the rig deforms the mesh, and F x V x 3 floats held for the whole run
            # grew by 2.6 MB a frame on a 219k-vertex target; save_npz poses them in chunks (write_npz_temp)
            self.frames.append(self.net.push([self.seq.frame(self.done)]))
            self.fed += 1
            if self.fed == len(self):
                self.frames.append(self.net.finish(vertices=False))     # the frames the latency still held
        self.t_net += time.perf_counter() - t0
        return self.done == len(self)

    def outputs(self) -> dict:
        """The per-frame arrays (``_G``, the bones' transforms, in place of the vertices) and the static ones."""
        out = {k: np.concatenate([f[k] for f in self.frames]) for k in self.frames[0]}
        out.update(self.net.static_outputs())
        return out

    def finish(self, context) -> str:
        """Build the result in the scene, all or nothing; returns the summary line."""
        try:
            tgt, src = self.tgt, self.src
            ok = in_scene(context, tgt) and in_scene(context, src) and len(tgt.data.vertices) == self.n_vertices
        except ReferenceError:
            ok = False
        if not ok:
            raise RetargetError("the source or target changed during the run: run Retarget again")
        if scan_io.unit(context.scene) != self.unit:
            raise RetargetError("the scene's Unit Scale changed during the run: run Retarget again")
        msg = object_mode_message(context) or editable_message(tgt, "target")
        if msg:
            raise RetargetError(msg)
        out = self.outputs()
        pending = self.write_npz_temp(out) if self.save_path else None
        step = scan_io.frame_step(context.scene, self.fps)
        def commit():   # inside build_scene's rollback: a file that cannot be moved in place leaves no rig
            try:
                pending.commit()
            except OSError as e:
                raise RetargetError(f"cannot replace save_npz {self.save_path} ({e.strerror}): is it open in "
                                    "another program?") from None
        try:
            rig = build_scene(context, tgt, out, self.start, self.in_place, self.keep_previous, step, self.unit,
                              commit if pending is not None else None)
            pending = None
        finally:
            if pending is not None:
                pending.discard()
        s = settings(context)
        s.rig = rig
        n = len(self)
        # the frames whose source skeleton leaves part of the scan far from every bone (upside down, a pose SKR
        # does not read), named in the scene's frames as the command names them in its output's
        from ..nets.core.checks import frame_runs, misread_note, misread_scene_frames, reading_fit
        fits = [reading_fit(self.seq.frame(i), j) for i, j in enumerate(out["source_joints"])]
        note = misread_note(fits, self.start, step)
        self.notes = [note[0].upper() + note[1:]] if note else []
        s.last_misread = frame_runs(misread_scene_frames(fits, self.start, step))
        dt = time.time() - self.t0
        s.last_frames, s.last_seconds, s.last_fps = n, dt, n / max(self.t_net, 1e-6)
        msg = f"retargeted {n} frames in {dt:.1f} s (online steps at {s.last_fps:.0f} frames/s): {rig.name}"
        if step != 1.0:
            scene = context.scene
            msg += (f"; resampled from the scans' {self.fps:g} fps to the scene's "
                    f"{scene.render.fps / scene.render.fps_base:g} fps")
        return msg

    def write_npz_temp(self, out):
        """The arrays in a temporary file beside ``save_path``, as the command writes its ``--out``
        (``nets.runtime.cli.Output``): ``commit()`` moves it in place once the scene is built, a file it replaces
        keeping its permissions; ``discard()`` leaves nothing."""
        from ..nets.core.inputs import InputError
        from ..nets.runtime.cli import Output
        try:
            pending = Output(Path(self.save_path))
        except InputError as e:     # its message names the folder and the system's reason
            raise RetargetError(f"save_npz: {str(e).removeprefix('--out ')}") from None
        try:
            self.write_npz(pending.file, out)
        except OSError as e:
            pending.discard()
            raise RetargetError(f"cannot write save_npz {self.save_path}: {e.strerror}") from None
        except Exception:
            pending.discard()
            raise
        return pending

    def write_npz(self, file, out) -> None:
        """SPEC 7's arrays into ``file``, the vertices posed POSE frames at a time as they are written."""
        from ..nets.runtime.cli import POSE, NpzWriter
        w = NpzWriter(file)
        for k in ("joints", "rotations", "root", "source_joints"):
            w.array(k, out[k])
        n = len(out["joints"])
        with w.open_stream("vertices", (n, self.n_vertices, 3)) as f:
            for c in range(0, n, POSE):
                f.write(np.ascontiguousarray(self.net.pose_vertices(out, c, c + POSE), np.float32).tobytes())
        for k in ("rest_joints", "weights"):
            w.array(k, out[k])
        w.array("fps", np.float32(self.fps))
        w.close()


def build_scene(context, tgt, out: dict, start: int, in_place: bool, keep_previous: bool, frame_step: float = 1.0,
                unit: float = 1.0, before_commit=None):
    """Stage 3, all or nothing: returns the new rig; on any error the scene is as it was and the error raised.
    ``frame_step``: scene frames per result frame (:func:`addon.scan_io.frame_step`, :func:`armature.animate`);
    ``unit``: the scene's Blender units a metre (:func:`addon.scan_io.unit`), the rig's lengths are ``out``'s
    metres times it (the rotations and weights have no unit); ``before_commit``: called once the rig is built and
    bound, before the old rigs go (``save_npz``'s move into place): if it raises, the scene is rolled back too."""
    from ..nets.core.skeleton import JOINT_NAMES, PARENTS
    name = f"{tgt.name}_rig"
    old = previous_rigs(tgt, name)
    rollback, state = Rollback(context), ObjectState(tgt)
    renamed = []

    def rename(idb, new):
        renamed.append((idb, idb.name))
        idb.name = new
    coll = context.collection
    if coll.library is not None or coll.override_library is not None:
        coll = context.scene.collection
    try:
        for k, o in enumerate(old):   # free the names for the new rig
            rename(o, f"{name}.previous{k}")
            rename(o.data, f"{name}.previous{k}")
            act = o.animation_data.action if o.animation_data else None
            if act is not None:
                rename(act, f"{name}_action.previous{k}")
        keep = list(tgt.modifiers)
        bake_transform(tgt)
        rest = np.asarray(out["rest_joints"], np.float64) * unit
        rig = armature.build_armature(context, name, rest, JOINT_NAMES, PARENTS, collection=coll, unit=unit)
        armature.animate(rig, JOINT_NAMES, out["rotations"], np.asarray(out["root"], np.float64) * unit, rest, start,
                         in_place, frame_step)
        armature.write_vertex_groups(tgt, out["weights"], JOINT_NAMES)
        armature.bind(tgt, rig, keep=keep)
        if before_commit is not None:
            before_commit()
    except Exception:
        rollback.undo()
        state.restore()
        for idb, n in reversed(renamed):
            idb.name = n
        raise
    # commit: nothing below can fail on valid data
    replaced = [m for m in tgt.modifiers if m.type == "ARMATURE" and m.object != rig]
    name_kept = replaced[0].name if replaced else ""
    for m in replaced:
        tgt.modifiers.remove(m)
    if name_kept and tgt.modifiers.get(name_kept) is None:   # the modifier the user may have renamed keeps its name
        next(m for m in tgt.modifiers if m.type == "ARMATURE" and m.object == rig).name = name_kept
    for o in old:
        act = o.animation_data.action if o.animation_data else None
        data = o.data
        bpy.data.objects.remove(o, do_unlink=True)
        if data.users == 0:
            bpy.data.armatures.remove(data)
        if act is not None:
            if keep_previous:
                n = 1 + sum(a.name.startswith(f"{name}_take_") for a in bpy.data.actions)
                act.name = f"{name}_take_{n}"
                act.use_fake_user = True
            elif act.users == 0:
                bpy.data.actions.remove(act)
    return rig


def redraw(context) -> None:
    for win in context.window_manager.windows:
        for area in win.screen.areas:
            area.tag_redraw()


class SCAN_RETARGET_OT_retarget(ReportingOperator, bpy.types.Operator):
    """Retarget the scan sequence's motion onto the target: build an armature, skin weights (vertex groups) \
and keyframes on every frame. Esc cancels"""
    bl_idname = "scan_retarget.retarget"
    bl_label = "Retarget"
    bl_options = {"REGISTER", "UNDO"}

    save_npz: StringProperty(name="Save arrays", subtype="FILE_PATH", options={"SKIP_SAVE"},
                             description="Also write the result arrays (SPEC 7 keys) to this .npz")

    @classmethod
    def poll(cls, context):
        msg = ("a Retarget is running: Esc cancels it" if running_job() else
               object_mode_message(context) or source_message(context))
        if msg:
            cls.poll_message_set(msg)
        return not msg

    def run(self, context):
        job = RetargetJob(context, self.save_npz)
        wm = context.window_manager
        wm.progress_begin(0, len(job))
        try:
            while not job.step(0.25):
                wm.progress_update(job.done)
        finally:
            wm.progress_end()
        self.finished(context, job)
        return {"FINISHED"}

    def finished(self, context, job) -> None:
        """Build the result (:meth:`RetargetJob.finish`) and say so, with its warnings."""
        self.report({"INFO"}, job.finish(context))
        for n in job.notes:
            self.report({"WARNING"}, n)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            self.job = RetargetJob(context, self.save_npz)
        except Exception as e:  # noqa: BLE001
            return self.fail(e)
        wm = context.window_manager
        self.timer = wm.event_timer_add(0.01, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, len(self.job))
        _RUNNING[:] = [self.job]
        self.show(context)
        return {"RUNNING_MODAL"}

    def show(self, context) -> None:
        job = self.job
        if context.workspace:
            context.workspace.status_text_set(f"Retargeting frame {job.done}/{len(job)}: Esc to cancel")
        context.window_manager.progress_update(job.done)
        redraw(context)

    def stop(self, context) -> None:
        _RUNNING.clear()
        if getattr(self, "timer", None) is not None:
            context.window_manager.event_timer_remove(self.timer)
            context.window_manager.progress_end()
            self.timer = None
        if context.workspace:
            context.workspace.status_text_set(None)
        redraw(context)

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            self.stop(context)
            self.report({"WARNING"}, f"Retarget cancelled at frame {self.job.done}/{len(self.job)}: "
                                     "the scene is unchanged")
            return {"CANCELLED"}
        if event.type != "TIMER" or event.timer != self.timer:
            return {"PASS_THROUGH"}
        try:
            if not self.job.step(0.1):
                self.show(context)
                return {"RUNNING_MODAL"}
            self.stop(context)
            self.finished(context, self.job)
        except Exception as e:  # noqa: BLE001
            self.stop(context)
            return self.fail(e)
        return {"FINISHED"}

    def cancel(self, context):
        self.stop(context)


def unregister():
    _RUNNING.clear()
