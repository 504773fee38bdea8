"""Scan sequences and targets as Blender data, from the numpy arrays of ``nets.core.inputs``.

A source sequence is kept compact: all frames packed in one float32 array
(sum of N_t, 3) with frame offsets, held in memory once per source (folder or
``.npz``, the chosen files, the up axis and unit scale), and shown by one
point-cloud mesh object whose vertices follow the current frame
(``frame_change_post``). The object stores where its frames come from, so a
reopened file reloads the sequence on demand; a cached copy is used only
while the files on disk are unchanged (size and modification time of each).

Up axis and units: SPEC 2 is Z up, metres. The networks read metres; Blender data is in the scene's units
(:func:`unit`: a scene whose Unit Scale is 0.01 holds a 1.7 m body as 170 units, shown as 1.7 m), so what is
shown or built in the scene is scaled by it, and what is read from the scene divided by it. glTF files are Y up by their own
standard, and scans or meshes in millimetres or centimetres are common;
:func:`choose_axes` picks the conversion (the format's convention first, then
the unit that makes a plausible human height), and :func:`convert` applies it.
"""
from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

try:
    from bpy.app.handlers import persistent
except ImportError:  # outside Blender
    def persistent(f):
        return f

SOURCE_KEY = "scan_retarget_source"
RELATIVE_KEY = "scan_retarget_source_relative"   # the source path relative to the .blend, where it was saved so
FILES_KEY = "scan_retarget_files"
UP_KEY = "scan_retarget_up"
SCALE_KEY = "scan_retarget_scale"
START_KEY = "scan_retarget_frame_start"
FPS_KEY = "scan_retarget_fps"
SHOWN_KEY = "scan_retarget_shown"
SHOWN_UNIT_KEY = "scan_retarget_shown_unit"
_SEQUENCES: dict[str, "PackedSequence"] = {}
_KEYS: dict[tuple, str] = {}        # an object's stored (path, files, up, scale) -> its source_key
_FAILED: dict[str, list] = {}       # source_key -> [signature, time checked] of a source that could not be read
RETRY_S = 2.0                       # how often a source that failed is looked at again for a change of its files

Y_UP_FORMATS = (".glb", ".gltf")
UNIT_SCALES = {"METERS": 1.0, "CENTIMETERS": 0.01, "MILLIMETERS": 0.001}
HUMAN_HEIGHT = (0.5, 2.6)


class PackedSequence:
    """All scans of a sequence in one (sum N_t, 3) float32 array with offsets (F+1,)."""

    def __init__(self, scans, signature=None):
        self.offsets = np.cumsum([0] + [len(s) for s in scans]).astype(np.int64)
        self.points = np.concatenate([np.asarray(s, np.float32) for s in scans]) if scans else np.zeros((0, 3), np.float32)
        self.signature = signature
        self.notes: list = []       # what :func:`cleaned` dropped from the frames, in words

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def frame(self, i: int) -> np.ndarray:
        return self.points[self.offsets[i]:self.offsets[i + 1]]

    def frames(self) -> list[np.ndarray]:
        return [self.frame(i) for i in range(len(self))]


# -- up axis and units ---------------------------------------------------------------------------------------

def unit(scene) -> float:
    """Blender units per metre in ``scene``: 1 / its Unit Scale (Scene > Units; 1 in a new scene, 0.01 in one set
    up in centimetres for Unreal). Blender's own glTF importer, its FBX exporter and the scene's rulers count
    lengths so; a body built at one metre a unit in a scene at 0.01 showed as 1.7 cm."""
    s = float(scene.unit_settings.scale_length)
    return 1.0 / s if s > 0 and np.isfinite(s) else 1.0


def up_turn(up: str):
    """The turn to Z up (3 x 3, applied as ``p @ turn.T``; None for Z up) of a file whose up axis is ``up``, an
    Up Axis identifier ('Z', 'Y', 'Z_DOWN', 'Y_DOWN'): the command's --source-up table
    (``nets.core.checks.UP_TURNS``), so that the importer and the command turn a file the same way."""
    from ..nets.core.checks import UP_TURNS
    return UP_TURNS[up.lower().replace("_", "-")]


def convert(points: np.ndarray, up: str, scale: float) -> np.ndarray:
    """(..., 3) points to Z up, metres: ``up`` is the file's up axis (:func:`up_turn`; 'Y' is glTF's convention,
    +Y up and +Z front, turned to Blender's +Z up and -Y front), ``scale`` metres per unit."""
    p = np.asarray(points, np.float32)
    turn = up_turn(up)
    if turn is not None:
        p = p @ turn.T
    if scale != 1.0:
        p = p * np.float32(scale)
    return np.ascontiguousarray(p, np.float32)


def conversion_matrix(up: str, scale: float) -> np.ndarray:
    """The 4 x 4 matrix of :func:`convert`."""
    M = np.eye(4)
    turn = up_turn(up)
    if turn is not None:
        M[:3, :3] = turn
    M[:3, :3] *= scale
    return M


def standing_height(points: np.ndarray):
    """(height, is_upright) of one frame already in Z up: upright when the Z extent is a human height and
    at least half the larger horizontal extent."""
    ext = points.max(0) - points.min(0)
    h = float(ext[2])
    return h, HUMAN_HEIGHT[0] < h < HUMAN_HEIGHT[1] and h >= 0.5 * float(max(ext[0], ext[1]))


def choose_axes(samples, default_up: str, up: str = "AUTO", units: str = "AUTO", upside_down_hint: bool = False):
    """(up, scale, note): the conversion for these frames (a few (N, 3) arrays of the raw file).

    ``up`` / ``units`` other than 'AUTO' are the user's choice and kept (``up`` also 'Z_DOWN' or 'Y_DOWN',
    a camera's frame). In AUTO, the format's own convention is tried first, then the other axis (never a down
    one: a head-down body has a human height too); the unit is the first of metres, centimetres,
    millimetres that gives a standing human height. ``note`` says what was converted ('' if nothing), and with
    ``upside_down_hint`` (a source), in AUTO, that the frames may be upside down.
    """
    ups = [up] if up != "AUTO" else [default_up] + [u for u in ("Z", "Y") if u != default_up]
    scales = [UNIT_SCALES[units]] if units != "AUTO" else list(UNIT_SCALES.values())
    pick = None
    for u in ups:
        for s in scales:
            ok = [standing_height(convert(p, u, s))[1] for p in samples if len(p)]
            if ok and np.mean(ok) >= 0.5:
                pick = (u, s)
                break
        if pick:
            break
    if pick is None:   # nothing plausible: keep the format's convention, the checks will say what is wrong
        pick = (ups[0], scales[0])
    u, s = pick
    notes = []
    if u == "Y":
        notes.append("converted from Y up")
    elif u != "Z":
        notes.append(f"turned head up from {u[0]} down")
    if s != 1.0:
        notes.append("scaled from " + {0.01: "centimetres", 0.001: "millimetres"}.get(s, f"x{s:g}"))
    if upside_down_hint and up == "AUTO":   # head down, it came in without a word (the command's check_upright)
        from ..nets.core.checks import UPSIDE_DOWN, median_height
        low = median_height([convert(p, u, s) for p in samples if len(p)])
        if low < UPSIDE_DOWN:   # the down axis to give: the file's axis the body is longer along (Y or Z)
            E = np.median([np.ptp(p, 0) for p in samples if len(p)], 0)
            notes.append(f"may be upside down (its median point at {100 * low:.0f} % of its height, a standing "
                         f"body's at 51 to 61 %): if so, import it again with Up Axis {'Y' if E[1] > E[2] else 'Z'}"
                         " Down")
    return u, s, ", ".join(notes)


# -- where a sequence comes from, and its cache --------------------------------------------------------------

def source_key(path: str, files=(), up: str = "Z", scale: float = 1.0, clean: bool = True) -> str:
    return json.dumps([path, list(files), up, float(scale), bool(clean)])


def frame_names(path: str, files, n: int) -> list[str]:
    """The frames' names for messages: the files' of a folder, else 'frame i' of an .npz."""
    if os.path.isdir(path):
        names = [os.path.basename(f) for f in frame_files(path, files)]
        if len(names) == n:
            return names
    return [f"frame {i}" for i in range(n)]


def cleaned(seq: PackedSequence, names) -> PackedSequence:
    """The sequence (metres, Z up) less what the command drops from a source's frames: stray points, a floor, and
    objects apart from the body (``nets.core.checks.detect_cleaning``, the same rule; the command drops those only
    with --keep-largest-island, an importer shows what it drops and says so in ``notes``). Raises InputError for a
    second person in the scans. The Blender path read the scans as they were: a ball beside the body moved the
    joints 54 cm (a probe of studio input, scratch runs)."""
    from ..nets.core.checks import FLOOR_FRAMES, Fix, detect_cleaning, tell_frames
    frames = seq.frames()
    told = tell_frames(frames)
    fix = Fix()
    head = frames[:FLOOR_FRAMES]
    detect_cleaning(fix, [t[1] for t in told], [t[2] for t in told], [t[3] for t in told], names, head,
                    names[:len(head)], True, option="")
    if fix.identity:
        return seq
    out = PackedSequence([fix.apply(f) for f in frames], seq.signature)
    out.notes = [n.removeprefix("source: ") for n in fix.notes]
    return out


def frame_files(path: str, files=()) -> list[str]:
    """The frame files of a folder source (the chosen ``files``, else every supported file), natural order."""
    from ..nets.core.inputs import FORMATS, natural_key
    if files:
        names = list(files)
    else:
        names = [n for n in os.listdir(path) if os.path.splitext(n)[1].lower() in FORMATS]
    return [os.path.join(path, n) for n in sorted(names, key=natural_key)]


def signature(path: str, files=()):
    """What identifies the files' current content: (name, size, mtime) of each file (None if unreadable)."""
    try:
        if os.path.isdir(path):
            paths = frame_files(path, files)
        else:
            paths = [path]
        return tuple((os.path.basename(p), st.st_size, st.st_mtime_ns) for p in paths for st in [os.stat(p)])
    except OSError:
        return None


def read_frames(path: str, files=(), progress=None) -> list[np.ndarray]:
    """The raw frames of a source: a folder (all its frames or the chosen ``files``) or an ``.npz``.

    Raises ``nets.core.inputs.InputError`` on bad input.
    """
    from pathlib import Path

    from ..nets.core.inputs import InputError, load_scan_file, load_source
    if not files:
        return load_source(path, progress)
    paths = frame_files(path, files)
    out = []
    for i, p in enumerate(paths):
        if not os.path.isfile(p):
            raise InputError(f"source file {p} does not exist")
        out.append(load_scan_file(Path(p), None, i))   # as the command reads a frame (a mesh by its surface)
        if progress:
            progress(i + 1, len(paths))
    return out


def load_sequence(path: str, files=(), up: str = "Z", scale: float = 1.0, wm=None, clean: bool = True,
                  progress=None, prune: bool = True) -> PackedSequence:
    """The converted source sequence (with ``clean``, less what :func:`cleaned` drops), read again when its files
    changed since it was cached.

    Shows progress on the window manager ``wm`` if given, and calls ``progress(i, n)`` after each file (which may
    raise to stop the reading); raises ``nets.core.inputs.InputError`` on bad input. Off the main thread (the
    import's reader), ``wm`` must be None and ``prune`` False: neither may touch Blender's data there.
    """
    key = source_key(path, files, up, scale, clean)
    sig = signature(path, files)
    seq = _SEQUENCES.get(key)
    if seq is not None and (sig is None or seq.signature == sig):   # unchanged, or the files are gone
        return seq
    if prune:
        prune_sequences(keep=key)
    if wm is not None:
        wm.progress_begin(0, 100)

    def told(i, n):
        if wm is not None:
            wm.progress_update(100 * i // n)
        if progress is not None:
            progress(i, n)
    try:
        frames = read_frames(path, files, told if (wm is not None or progress is not None) else None)
    finally:
        if wm is not None:
            wm.progress_end()
    seq = PackedSequence([convert(f, up, scale) for f in frames], sig)
    if clean:
        seq = cleaned(seq, frame_names(path, files, len(seq)))
    _SEQUENCES[key] = seq
    return seq


def forget(path: str, files, up: str, scale: float) -> None:
    """Drop a converted sequence from the cache (a cancelled import's)."""
    _SEQUENCES.pop(source_key(path, files, up, scale), None)


def remember(seq: PackedSequence, path: str, files, up: str, scale: float) -> None:
    """Put a sequence read elsewhere (the import's reader thread) in the cache, where a prune may have taken it
    before its object was made."""
    _SEQUENCES[source_key(path, files, up, scale)] = seq


def converted(raw: PackedSequence, path: str, files, up: str, scale: float) -> PackedSequence:
    """``raw`` (read with ``clean=False``, cached in the file's own axes and units) converted and
    :func:`cleaned`, cached in its place."""
    seq = PackedSequence([], raw.signature)
    seq.offsets, seq.points = raw.offsets, (raw.points if (up, scale) == ("Z", 1.0) else convert(raw.points, up, scale))
    seq = cleaned(seq, frame_names(path, files, len(seq)))
    _SEQUENCES.pop(source_key(path, files, "Z", 1.0, False), None)
    _SEQUENCES[source_key(path, files, up, scale)] = seq
    return seq


def source_path(obj) -> str:
    """The absolute path of a sequence object's source. :func:`save_handler` stores it relative to the .blend too
    (``RELATIVE_KEY``, '//scans'); that one is taken where it names a file or folder that exists from where the
    object's .blend (or library) is now, as Blender resolves its images' relative paths (a project moved with its
    scans, a copy of a project), else the absolute one (an object appended into a file elsewhere, a session after
    Save Copy to another folder, whose relative path is the copy's, or a file never saved)."""
    rel = obj.get(RELATIVE_KEY)
    if rel:
        import bpy
        base = obj.library.filepath if obj.library else bpy.data.filepath
        if base:
            path = os.path.normpath(bpy.path.abspath(rel, library=obj.library))
            if os.path.isabs(path) and os.path.exists(path):
                return path
    path = str(obj[SOURCE_KEY])
    if path.startswith("//"):       # (a file saved by a first version stored the relative path here)
        import bpy
        path = os.path.normpath(bpy.path.abspath(path, library=obj.library))
    return path


def object_source(obj) -> dict:
    """Where a sequence object's frames come from (keyword arguments of :func:`load_sequence`)."""
    files = obj.get(FILES_KEY, "")
    return {"path": source_path(obj), "files": tuple(f for f in files.split("\n") if f),
            "up": obj.get(UP_KEY, "Z"), "scale": float(obj.get(SCALE_KEY, 1.0))}


_BEFORE_SAVE: dict = {}     # object (its pointer) -> (SOURCE_KEY, RELATIVE_KEY) before the save under way


@persistent
def save_handler(filepath="", *_) -> None:
    """Before a .blend is saved: each sequence object's source path is stored relative to the file as well
    (``RELATIVE_KEY``, '//scans') where the preferences ask for relative paths (*File Paths > Default Relative
    Paths*, on by default), as Blender stores its images' paths; the absolute path (``SOURCE_KEY``) is kept beside
    it, what the session goes on reading (see :func:`source_path`). Only the absolute one was stored, so a project
    moved with its scans (another disk, another machine) lost them. A path that cannot be relative (another drive on
    Windows) is stored absolute only; a linked object is the library's to store."""
    import bpy
    relative = bool(filepath) and bpy.context.preferences.filepaths.use_relative_paths
    _BEFORE_SAVE.clear()
    for obj in bpy.data.objects:
        if SOURCE_KEY not in obj or obj.library is not None:
            continue
        _BEFORE_SAVE[obj.as_pointer()] = (obj[SOURCE_KEY], obj.get(RELATIVE_KEY))
        path = source_path(obj)
        if not os.path.exists(path):    # neither path names anything now (the scans not copied yet, a drive not
            continue                    # mounted): both are kept as they are, as Blender keeps an image's
        if path != obj[SOURCE_KEY]:     # a moved project: its relative path, found, is the absolute one now
            obj[SOURCE_KEY] = path
        rel = ""
        if relative:
            try:    # with '/', which Blender reads on every system (Windows' '\\' is read on Windows only)
                rel = bpy.path.relpath(path, start=os.path.dirname(os.path.abspath(filepath))).replace("\\", "/")
            except ValueError:      # another drive
                rel = ""
        if obj.get(RELATIVE_KEY, "") != rel:
            obj[RELATIVE_KEY] = rel


@persistent
def saved_handler(filepath="", *_) -> None:
    """After a save (or a failed one): a copy (Save Copy, the session's file unchanged) or a save that failed got
    relative paths for another folder, which the session's objects must not keep (read from the session's file, they
    could name another folder of scans): they are put back as they were before the save."""
    import bpy
    if os.path.normpath(os.path.abspath(filepath or "")) != os.path.normpath(os.path.abspath(bpy.data.filepath or "")):
        for obj in bpy.data.objects:        # the paths as they were before the save
            kept = _BEFORE_SAVE.get(obj.as_pointer()) if SOURCE_KEY in obj and obj.library is None else None
            if kept is not None:
                obj[SOURCE_KEY] = kept[0]
                if kept[1] is None:
                    obj.pop(RELATIVE_KEY, None)
                else:
                    obj[RELATIVE_KEY] = kept[1]
    _BEFORE_SAVE.clear()


@persistent
def load_handler(*_) -> None:
    """After a .blend is opened: the sequences no object of it shows leave the cache, and the per-file tables are
    emptied (an object's key, the scenes' units: pointers and stored paths of the file before)."""
    _KEYS.clear()
    _SHOWN_UNITS.clear()
    _FAILED.clear()
    prune_sequences()


def tag_source(obj, path: str, files, up: str, scale: float, frame_start: int, fps: float) -> None:
    obj[SOURCE_KEY] = path
    obj[FILES_KEY] = "\n".join(files)
    obj[UP_KEY] = up
    obj[SCALE_KEY] = float(scale)
    obj[START_KEY] = int(frame_start)
    obj[FPS_KEY] = float(fps)


def object_key(obj) -> str:
    """The :func:`source_key` of a sequence object, remembered for its stored properties: rebuilt on every frame
    change, a sequence of 3,000 chosen files (Select All in the file browser) split and encoded its 30 kB of names
    twice a frame (1.3 ms a frame change against 0.24 for a folder, growing with the sequence: a probe's runs, not
    recorded)."""
    raw = (source_path(obj), obj.get(FILES_KEY, ""), obj.get(UP_KEY, "Z"), float(obj.get(SCALE_KEY, 1.0)))
    key = _KEYS.get(raw)
    if key is None:
        if len(_KEYS) > 256:
            _KEYS.clear()
        key = _KEYS[raw] = source_key(**object_source(obj))
    return key


def cached_sequence(obj):
    """The cached sequence of a sequence object, or None."""
    return _SEQUENCES.get(object_key(obj))


def prune_sequences(keep: str = "") -> None:
    """Drop the cached sequences that no object in the open file shows (but ``keep``): the cache held every
    sequence read since Blender started, through deleted objects, re-imports with other settings and other
    files opened (96 kB a frame of mesh scans: 288 MB for a 3,000-frame take). An object whose sequence was
    dropped (an undone delete) reads its files again at the next frame change."""
    try:
        import bpy
        used = {object_key(o) for o in bpy.data.objects if SOURCE_KEY in o}
    except Exception:   # outside Blender, or no data to look at: keep everything
        return
    for k in [k for k in list(_SEQUENCES) if k != keep and k not in used]:    # (the import's reader may add one)
        _SEQUENCES.pop(k, None)


def forget_sequences() -> None:
    _SEQUENCES.clear()
    _FAILED.clear()
    _KEYS.clear()
    _SHOWN_UNITS.clear()


def reload_failed(obj) -> bool:
    """Whether the sequence of ``obj`` failed to load and its files have not changed since (looked at again every
    :data:`RETRY_S` seconds). A frame change read such a source again every time: one bad file among 3,000
    froze each frame change for 2.7 to 3.9 s (the whole folder read up to it), without a word."""
    key = object_key(obj)
    failed = _FAILED.get(key)
    if failed is None:
        return False
    now = time.monotonic()
    if now - failed[1] < RETRY_S:
        return True
    failed[1] = now
    src = object_source(obj)
    return signature(src["path"], src["files"]) == failed[0]


def load_failed(obj, error: BaseException) -> None:
    """Remember that the sequence of ``obj`` could not be read (until its files change) and say so once."""
    key = object_key(obj)
    src = object_source(obj)
    _FAILED[key] = [signature(src["path"], src["files"]), time.monotonic()]
    msg = str(error).splitlines()[0] if str(error) else type(error).__name__
    print(f"Scan Retarget: {obj.name} cannot show its scans ({msg}); it keeps the frame it shows. Put the files "
          "back where they were, or import the sequence again", file=sys.stderr)


# -- meshes --------------------------------------------------------------------------------------------------

def mesh_from_arrays(name: str, vertices: np.ndarray, faces: np.ndarray | None = None):
    """A mesh datablock from numpy arrays through ``foreach_set``, vertex order kept."""
    import bpy
    me = bpy.data.meshes.new(name)
    set_vertices(me, vertices)
    if faces is not None and len(faces):
        faces = np.asarray(faces, np.int32)
        me.loops.add(faces.size)
        me.loops.foreach_set("vertex_index", faces.ravel())
        me.polygons.add(len(faces))
        me.polygons.foreach_set("loop_start", (faces.shape[1] * np.arange(len(faces))).astype(np.int32))
    me.update()
    return me


def mesh_arrays(me, matrix=None):
    """(vertices (V, 3) float32, faces as triangles (T, 3) int32 or None) of a mesh, ``matrix`` applied."""
    V = np.zeros(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", V)
    V = V.reshape(-1, 3)
    if matrix is not None:
        M = np.array(matrix, np.float64)
        V = (V @ M[:3, :3].T + M[:3, 3]).astype(np.float32)
    me.calc_loop_triangles()
    F = np.zeros(len(me.loop_triangles) * 3, np.int32)
    me.loop_triangles.foreach_get("vertices", F)
    return V, (F.reshape(-1, 3) if len(F) else None)


def set_vertices(me, vertices: np.ndarray) -> None:
    if len(me.vertices) != len(vertices):
        me.clear_geometry()
        me.vertices.add(len(vertices))
    me.vertices.foreach_set("co", np.ascontiguousarray(vertices, np.float32).ravel())
    me.update()


def frame_step(scene, fps: float) -> float:
    """Scene frames per scan frame: the scene's frame rate over the sequence's (1 when they agree), so that the
    scans and the rig's keys play in real time in a scene at another rate (a 30 fps capture in a 24 fps scene
    played 25 % slow, and exported so)."""
    step = scene.render.fps / scene.render.fps_base / float(fps)
    return 1.0 if abs(step - 1.0) < 1e-6 else step


def show_frame(obj, scene) -> None:
    seq = cached_sequence(obj)
    if seq is None or len(seq) == 0:
        return
    step = frame_step(scene, obj.get(FPS_KEY, scene.render.fps / scene.render.fps_base))
    i = int(np.clip(round((scene.frame_current - int(obj.get(START_KEY, 1))) / step), 0, len(seq) - 1))
    u = unit(scene)   # the sequence is held in metres; the object shows it in the scene's units
    if obj.get(SHOWN_KEY) != i or obj.get(SHOWN_UNIT_KEY, 1.0) != u or len(obj.data.vertices) != len(seq.frame(i)):
        set_vertices(obj.data, seq.frame(i) if u == 1.0 else seq.frame(i) * np.float32(u))
        obj[SHOWN_KEY] = i
        obj[SHOWN_UNIT_KEY] = u


_SHOWN_UNITS: dict = {}     # scene (its pointer) -> the unit its scans were last looked at in by unit_change_handler


@persistent
def unit_change_handler(scene, depsgraph=None) -> None:
    """After a depsgraph update: where the scene's Unit Scale changed, the scan objects are shown again in the new
    units (they were redrawn only at the next frame change). Cheap when it did not: one float compared."""
    u, key = unit(scene), scene.as_pointer()
    if _SHOWN_UNITS.get(key) == u:
        return
    _SHOWN_UNITS[key] = u
    for obj in scene.objects:       # those already read (a sequence not read yet waits for a frame change)
        if SOURCE_KEY in obj and obj.type == "MESH" and cached_sequence(obj) is not None:
            show_frame(obj, scene)


_PAUSED: list = []      # while not empty, frame changes leave the scan objects as they are (see paused)


class paused:
    """``with scan_io.paused():`` frame changes do not redraw the scan objects: an exporter steps through every frame
    of the take, and the scans, which it does not write, were redrawn at each (9.4 s against 8.6 s for a 3,000-frame
    glb in a probe's run, not recorded in a file)."""

    def __enter__(self):
        _PAUSED.append(self)
        return self

    def __exit__(self, *exc):
        _PAUSED.remove(self)
        return False


def _reading(obj):
    """Said before a frame change reads a sequence object's files (the first after a .blend is opened: 2.5 to 10.5 s
    for a 3,000-frame take or 200 frames of large meshes in a probe's runs, not recorded, without a sign): one
    console line, and the window manager for the cursor's progress where there is a window and no render is
    running (a render's frame changes may come from its own thread)."""
    import bpy
    src = object_source(obj)
    n = len(src["files"]) or (len(frame_files(src["path"])) if os.path.isdir(src["path"]) else 0)
    print(f"Scan Retarget: reading the scans of {obj.name} from {src['path']}" + (f" ({n} files)" if n else ""),
          file=sys.stderr)
    if bpy.app.background or bpy.app.is_job_running("RENDER"):
        return None
    return bpy.context.window_manager


@persistent
def frame_change_handler(scene, depsgraph=None) -> None:
    if _PAUSED:
        return
    for obj in scene.objects:
        if SOURCE_KEY in obj and obj.type == "MESH":
            if cached_sequence(obj) is None:
                if reload_failed(obj):   # the files moved or one is bad, unchanged since: not read again
                    continue
                try:
                    load_sequence(**object_source(obj), wm=_reading(obj))
                except Exception as e:  # noqa: BLE001 - the files moved or are bad: leave the object as it is
                    load_failed(obj, e)
                    continue
                _FAILED.pop(object_key(obj), None)
            show_frame(obj, scene)
