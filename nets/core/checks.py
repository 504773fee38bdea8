"""Plausibility checks of sources and targets (SPEC 2, 4, 6, 7), numpy only.

Shared by the headless command (``nets.runtime.cli``) and the Blender
operators. Each check either passes, returns the one unambiguous fix it found
(millimetres or centimetres, Y up, a stray island) with a note saying what it
did, or raises :class:`InputError` with one line saying what is wrong and what
to do. Nothing here prints; numpy warnings are silenced inside (bad input
must give a message, not a warning).

Source checks work on per-frame summaries (:func:`frame_stats`: point count,
bounding box, median point), so a long sequence is never held in memory for
them. Target checks work on the vertices (and faces) of one body.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .skeleton import PARENTS

HEIGHT_M = (0.4, 2.6)                  # a body's height in metres: an Anny newborn (age 0) is under 0.5 m
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
Y_UP = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], np.float32)   # (x, y, z) -> (x, -z, y): Y up, +Z front -> SPEC 2
Y_DOWN = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], np.float32)  # (x, y, z) -> (x, z, -y): Y down (a camera's)
Z_DOWN = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], np.float32)  # (x, y, z) -> (x, -y, -z): upside down
# the up axes a source may be given with and the turn (applied as ``p @ turn.T``) that makes each Z up: the choices
# of the command's --source-up and of the Blender scan importer's Up Axis, both built from this one table (a
# target: the first three of UPS)
UP_TURNS = {"z": None, "y": Y_UP, "z-down": Z_DOWN, "y-down": Y_DOWN}
UPS = ("auto", *UP_TURNS)
# a source whose frames' median point lies lower than this fraction of their height may be upside down: on the
# 39 scan sequences of the validation set (32), the test set (6) and the demo, every fifth frame, the sequences'
# median points lay at 51 to 61 % of their height (crouched walks the lowest; head down they would be at 39 to
# 49 %; a scratch count, not recorded). Too near to turn a source on that alone (a deeper crouch may go below
# 50 %): below it the check says so in a note, and --source-up z-down or y-down turns it.
UPSIDE_DOWN = 0.5
FLAT = 0.03                            # a frame whose smallest extent is under this fraction of its largest is flat
FAR = 10_000.0                         # m: a source further from the origin than this is refused (float32 steps ~1 mm)
MAX_SPEED = 12.0                       # m/s: faster than any body moves; a frame-to-frame jump beyond it is an error
MIN_JUMP = 1.0                         # m: never call a displacement under this a jump, whatever the frame rate
FLOOR = 0.01                           # m: a target's lowest point further than this from z = 0 is moved onto it
TURNED = 5.0                           # degrees: a target facing further than this from -Y (SPEC 4) is turned
FEET = 0.015                           # of the height: toes nearer the ankles than this do not tell the front
ISLAND_GAP = 0.05                      # of the body's size: parts nearer its box belong to it (eyes, hair)

# T-pose (SPEC 4) tolerances, measured on 390 Anny T-pose bodies over the whole phenotype space (ranges seen
# there in brackets) and on posed frames, A-poses and non-human shapes, which all fail at least one
SPAN = (0.8, 1.35)                     # widest horizontal extent / height                       [0.96, 1.09]
ARM_ANGLE = 20.0                       # degrees from horizontal of each arm                      [0.7, 3.0]
ARM_BAND = 0.12                        # 5-95 % spread of the outer arm points' heights / height  [0.026, 0.038]
ARM_HEIGHT = (0.6, 0.95)               # median height of the outer arm points / height           [0.71, 0.83]
LEG_WIDTH = 0.40                       # lower body (under 40 % of the height): width / height    [0.17, 0.26]
LEG_DEPTH = 0.32                       #                                         depth / height   [0.14, 0.21]
HEAD_WIDTH = 0.35                      # top 8 % of the height: width / height                    [0.09, 0.18]
DEPTH = 0.6                            # front-to-back extent / height above this: not a human    [0.15, 0.25]


class InputError(ValueError):
    """Bad input; the message says what is wrong and what to do."""


@dataclass
class Fix:
    """What a check changed: ``scale``, then ``rotation`` (3 x 3, applied as ``p @ rotation.T``), then
    ``offset`` (3,) added; and notes saying so."""
    scale: float = 1.0
    rotation: np.ndarray | None = None
    offset: np.ndarray | None = None
    notes: list = field(default_factory=list)
    floor: bool = False            # a source's frames: the floor's points (:func:`floor_points`) dropped
    strays: bool = False           # a source's frames: points apart from the body (:func:`stray_points`) dropped
    apart: bool = False            # a source's frames: parts apart from the body (:func:`apart_points`) dropped

    def apply(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, np.float32)
        if self.scale != 1.0:
            p = p * np.float32(self.scale)
        if self.rotation is not None:
            p = p @ self.rotation.T
        if self.offset is not None:
            p = p + self.offset.astype(np.float32)
        if self.strays:            # before the floor's: a stray point below the feet would hide the floor
            p = p[~stray_points(p)]
        if self.floor:
            p = p[~floor_points(p)]
        if self.apart:             # after the floor's: a floor joins an object standing on it to the feet
            p = p[~apart_points(p)[0]]
        return p

    @property
    def identity(self) -> bool:
        return (self.scale == 1.0 and self.rotation is None and self.offset is None and not self.floor
                and not self.strays and not self.apart)


FLOOR_BAND = 0.02       # m: a floor's points lie within this of the frame's lowest point
FLOOR_CELL = 0.1        # m: the grid on which the area those points cover is counted
FLOOR_AREA = 0.3        # m^2: more than a body's two soles cover (under 0.2 on that grid)
FLOOR_WIDER = 1.2       # and wider than the body above it by this factor, along X or Y (a lying body's back is not)


def floor_points(p: np.ndarray) -> np.ndarray:
    """Which points (N,) of a frame (N, 3; metres, Z up) are a floor's: those within :data:`FLOOR_BAND` of the
    lowest point, if they cover more than :data:`FLOOR_AREA` and reach wider than the points above them (all
    False if not). SKR was trained on bodies alone: a scan with its floor read the pelvis about 0.6 m low (a
    probe of bad input: the demo with a 2 x 2 m floor under it)."""
    z = p[:, 2]
    band = z < float(z.min()) + FLOOR_BAND
    none = np.zeros(len(p), bool)
    if band.sum() < 20 or band.all():
        return none
    cells = np.unique(np.floor(p[band, :2] / FLOOR_CELL).astype(np.int64), axis=0)
    if len(cells) * FLOOR_CELL ** 2 < FLOOR_AREA:
        return none
    wide, body = np.ptp(p[band, :2], 0), np.ptp(p[~band, :2], 0)
    return band if (wide > FLOOR_WIDER * body).any() else none


def median_height(frames) -> float:
    """Where the frames' (Z up) median points lie, as a fraction of their height from their lowest point (the
    median over the frames): a standing body's at 51 to 61 % (:data:`UPSIDE_DOWN`). Also the Blender scan
    importer's hint."""
    with np.errstate(all="ignore"):
        z = [np.asarray(f)[:, 2] for f in frames]
        return float(np.median([(np.median(h) - h.min()) / max(float(np.ptp(h)), 1e-12) for h in z]))


# Stray points (a reflection, a capture artefact: points apart from the body) in a frame, in units of the frame's
# own size, its median distance s from its median point, so that the rule is the same in any unit, about any up
# axis and on the raw files. Measured on 1,312 scan frames (the demo's 40; every fifth of the 32 validation and 6
# test sequences, 559 and 120; a cartwheel 05_06, expressive arms 05_02 and bending over 02_06, 150 each, and a
# high jump 16_03, 103, built as nets.evaluation.variety builds its cases; 40 T-pose scans of 8 bodies 0.44 to
# 2.33 m tall; all with the data engine's partial views and noise; a scratch count, not recorded): no point lay
# farther than 4.03 s from the median point (the cartwheel; 2.77 s on the demo, where s is 0.29 to 0.32 m), and
# the longest step a chain of points needed to join the points beyond 2 s to the rest was 0.215 s (bending over;
# 0.165 s, about 0.05 m, on the demo). A gap of a whole s (0.29 to 0.32 m on the demo) is 4.7 times the widest a
# body showed: no point of those frames is dropped, and points 1.5 m off are. Since the median point and size come
# from every 4th point and the distances are float32 (below), 687 of those frames (the validation, test and demo
# scans) were counted again: none dropped; a frame of 2,048 points costs about 0.4 ms (scratch timings).
STRAY_BOUND = 2.0       # s: only points farther than this from the median point are looked at (at most 344 of 2,048
                        # in those frames: the cost)
STRAY_GAP = 1.0         # s: those joined to the body by no chain of points with steps under this are strays
STRAY_MAX = 0.1         # a larger part of the frame apart is not a few strays (an object, a second body): kept


def stray_points(p: np.ndarray) -> np.ndarray:
    """Which points (N,) of a frame (N, 3; any unit, any up axis) lie apart from the body: farther than
    :data:`STRAY_BOUND` from the frame's median point (in units of the median distance from it) and joined to
    the rest by no chain of points with steps under :data:`STRAY_GAP` (all False if there are none, or more than
    :data:`STRAY_MAX` of the points). SKR draws the points it reads from all of them: 20 of the demo's moved 1.5 m
    off in one frame moved its joints 0.70 m there (a probe of bad input; a scratch run, not recorded)."""
    none = np.zeros(len(p), bool)
    with np.errstate(all="ignore"):
        # the frame's median point and size from every 4th point (robust statistics of 2,048 points read as
        # well from 512, and the command reads every frame with them: the medians were most of its cost)
        q = np.asarray(p, np.float32)
        q = q - np.median(q[::4], 0)                           # about the body: no cancellation far from the origin
        r2 = (q * q).sum(1)
        s = float(np.sqrt(np.median(r2[::4])))
        if not np.isfinite(s) or s <= 0:
            return none
        out = r2 > (STRAY_BOUND * s) ** 2
        if not out.any():
            return none
        r = np.sqrt(r2)
        gap2 = (STRAY_GAP * s) ** 2

        def near(x, y):                                        # (len(x),): which of x lie within the gap of y
            got = np.zeros(len(x), bool)
            for j in range(0, len(y), 4096):                   # 1024 x 4096 distances at a time at most (16 MB)
                b = y[j:j + 4096]
                got |= ((x * x).sum(1)[:, None] + (b * b).sum(1)[None] - 2 * x @ b.T <= gap2).any(1)
            return got

        def reach(a, b):                                       # (len(a),): which of a lie within the gap of b
            # float32 (the points are centred, so no cancellation), and first against every 8th point of b: a
            # point near the body finds one there, and only the others are tried against all of b (4.1 -> 0.5 ms
            # a demo frame of 2,048 points in one scratch timing, not recorded)
            got = np.zeros(len(a), bool)
            if not len(a) or not len(b):
                return got
            a, b = a.astype(np.float32), b.astype(np.float32)
            for y in (b[::8], b):
                wait = np.nonzero(~got)[0]
                for i in range(0, len(wait), 1024):
                    got[wait[i:i + 1024]] = near(a[wait[i:i + 1024]], y)
                if got.all():
                    break
            return got

        C = q[out]
        B = q[~out & (r > (STRAY_BOUND - STRAY_GAP) * s)]     # nearer the middle cannot be within a gap of them
        held = reach(C, B)                                     # the points looked at that the body holds
        new = held
        while new.any() and not held.all():                    # then chains through the others, a step at a time
            wait = np.nonzero(~held)[0]
            step = np.zeros(len(C), bool)
            step[wait[reach(C[wait], C[new])]] = True
            held, new = held | step, step
        stray = np.zeros(len(p), bool)
        stray[np.nonzero(out)[0][~held]] = True
    n = int(stray.sum())
    return stray if 0 < n <= STRAY_MAX * len(p) else none


# Objects apart from the body in a scan (a prop, a chair, a second person): a part of the frame that no chain of
# points joins to its largest part, as a target's islands are told (:func:`islands`: a grid of 1/20 of the frame's
# size, neighbouring cells joined), holding more than APART of its points. The stray rule keeps such a
# part (more than STRAY_MAX of the points), and when it is large the frame's median distance grows with it, so
# that nothing is a stray: a ball of 0.3 m radius 0.9 m beside the demo's body (400 points by its 2,048) moved the
# joints 54 cm, a chair 53 cm, a second person 1 m away 65 cm, all without a word but a note that the scans may
# be upside down (a probe of studio input; scratch runs, not recorded). On 719 scan frames (the demo's 40, every
# fifth of the 6 test and 32 validation sequences, with their partial views and noise) no frame split into parts
# at all (a scratch count, not recorded).
APART = 0.1             # a part apart from the largest holding more than this of a frame's points: an object
APART_BODY = 0.3        # one of them with more points than this fraction of the largest's: another body, refused
APART_TEST = 1024       # the points a frame is first told on (1.5 ms a frame; all of them only where it splits)
APART_SPACING = 2.3     # the grid's cell is at least this over sqrt(points) of the frame's size: a surface sample's
                        # spacing grows as the points thin out, and at 1/20 of the size a body of 256 points fell
                        # apart in 28 of 923 validation frames (128 points: 380; 64: 824), with this in none at
                        # 64 to 2,048 points (nor with 1.6; scratch counts, not recorded)


def apart_points(p: np.ndarray) -> tuple[np.ndarray, float]:
    """(which points (N,) of a frame (N, 3; any unit, any up axis) lie in parts apart from its largest part, all
    False unless one of those parts holds more than :data:`APART` of the points (scattered fragments, as of a
    sparse floor, are no object); the largest of them's points over the largest part's, 0 if none). A frame whose
    32-bit coordinates are coarser than a thousandth of its size (far from the origin) is not told."""
    none = np.zeros(len(p), bool)
    if len(p) < 20:
        return none, 0.0
    with np.errstate(all="ignore"):
        q = np.asarray(p, np.float32)
        if len(q) > APART_TEST:
            q = q[np.random.default_rng(0).choice(len(q), APART_TEST, replace=False)]
        if not np.isfinite(q).all() or np.spacing(np.abs(q).max()) > 1e-3 * float(np.ptp(q, 0).max()):
            return none, 0.0

        def parts(x):
            lab = islands(x, cell=max(1 / 20, APART_SPACING / np.sqrt(len(x))))
            ids, count = np.unique(lab, return_counts=True)
            big = int(np.argmax(count))
            rest = np.delete(count, big)
            return lab, ids[big], int(count[big]), int(rest.max()) if len(rest) else 0

        _, _, _, other = parts(q)
        if other <= APART * len(q):
            return none, 0.0
        lab, main, size, other = parts(np.asarray(p, np.float32)) if len(q) < len(p) else parts(q)
    if other <= APART * len(p):
        return none, 0.0
    return lab != main, other / size


def detect_apart(fix: Fix, counts, ratios, names, keep: bool = False, what: str = "source",
                 option: str = "--keep-largest-island") -> None:
    """Refuses a source whose frames hold parts apart from the body (:func:`apart_points`: ``counts`` (F,), the
    points apart in each frame, ``ratios`` (F,) their largest part's size against the body's), or with ``keep``
    (the command's ``--keep-largest-island``) sets ``fix.apart`` (with a note). A part more than
    :data:`APART_BODY` of the body's size is refused whatever ``keep`` says: another body (as a target's is)."""
    counts, ratios = np.asarray(counts, np.int64), np.asarray(ratios, np.float64)
    if not counts.any() or fix.apart:
        return
    k = int((counts > 0).sum())
    if (ratios > APART_BODY).any():
        i = int(np.argmax(ratios))
        raise InputError(f"{names[i]}: holds more than one body, or a large object apart from the body (a part "
                         f"{100 * ratios[i]:.0f} % of the body's size; {k} frame(s) hold parts apart); give scans of "
                         "one person alone")
    i = int(np.argmax(counts))
    if not keep:
        raise InputError(f"{names[i]}: {counts[i]} of its points lie in parts apart from the body ({k} frame(s) hold "
                         "such parts): an object beside it (a prop, a chair)? remove it from the scans, or add "
                         "--keep-largest-island to drop it in every frame")
    fix.apart = True
    fix.notes.append(f"{what}: parts apart from the body in {k} frame(s) (the most, {counts[i]} points, in "
                     f"{names[i]}): dropped from those frames{f' ({option})' if option else ''}")


FLOOR_FRAMES = 16      # the first frames looked at for a floor in the scans (four of them)


APART_EVERY = 4        # parts apart are looked for in every 4th frame of a batch, and in all of its frames once one
                       # shows (an object stays in the scans: a prop, a chair, a second person): in every frame the
                       # rule cost the command about 1.5 ms a frame end to end, 17 %; so, 0.4 ms, 5 %, within the
                       # machine's wander (600 frames of 2,048 points, three runs each against 8524e70, alternated;
                       # scratch timings, not recorded)


def tell_frame(p: np.ndarray, apart: bool = True) -> tuple[np.ndarray, int, int, float]:
    """What a source's first pass reads of one frame (N, 3): its summary (:func:`frame_stats`) less its stray
    points and (with ``apart``) the parts apart from its body, how many stray points (:func:`stray_points`), how
    many points in parts apart (:func:`apart_points`, told after the strays; 0 without ``apart``) and the largest
    such part's size against the body's."""
    out = stray_points(p)
    n = int(out.sum())
    body = p[~out] if n else p
    away, ratio = apart_points(body) if apart else (None, 0.0)
    k = int(away.sum()) if apart else 0
    return frame_stats(body[~away] if k else body), n, k, ratio


def tell_frames(frames) -> list:
    """:func:`tell_frame` of a batch of frames, parts apart looked for in every :data:`APART_EVERY`-th and, where one
    of those shows some, in all of them. The command (``nets.runtime.cli.read_source``, a chunk at a time) and
    Blender's scan importer (``addon.scan_io.cleaned``) both read so."""
    told = [tell_frame(p, i % APART_EVERY == 0) for i, p in enumerate(frames)]
    if any(t[2] for t in told):
        told = [t if i % APART_EVERY == 0 else tell_frame(p) for i, (t, p) in enumerate(zip(told, frames))]
    return told


def detect_cleaning(fix: Fix, strays, apart, ratios, names, head, head_names, keep, what: str = "source",
                    option: str = "--keep-largest-island") -> None:
    """The fixes that drop points from a source's frames, set on ``fix`` with their notes (or refused): stray points
    (:func:`detect_strays`), parts apart from the body (:func:`detect_apart`; ``keep``: drop them, as the command's
    ``--keep-largest-island`` asks and Blender does; ``option``: what the note names as having asked), a floor (:func:`detect_floor`, on four of ``head``, the first
    :data:`FLOOR_FRAMES` raw frames, named ``head_names``), and then an object standing on that floor, which joined it
    to the feet before the floor was dropped. ``strays``, ``apart``, ``ratios``: every frame's :func:`tell_frames`."""
    detect_strays(fix, strays, names, what)
    detect_apart(fix, apart, ratios, names, keep, what, option)
    step = max(1, len(head) // 4)
    detect_floor(fix, head[::step], what)
    if fix.floor:
        seen = [apart_points(fix.apply(f)) for f in head[::step]]
        detect_apart(fix, [int(m.sum()) for m, _ in seen], [r for _, r in seen], list(head_names)[::step], keep, what,
                     option)


def detect_strays(fix: Fix, counts, names, what: str = "source") -> None:
    """Sets ``fix.strays`` (with a note) if any frame has stray points: ``counts`` (F,), each frame's
    :func:`stray_points` (the command counts them as it reads every frame, before any fix)."""
    counts = np.asarray(counts, np.int64)
    if counts.any():
        fix.strays = True
        i = int(np.argmax(counts))
        k = int((counts > 0).sum())
        fix.notes.append(f"{what}: {int(counts.sum())} point(s) lie apart from the body in {k} frame(s) (the most, "
                         f"{counts[i]}, in {names[i]}; a reflection, a capture artefact?): dropped from those frames")


def check_upright(fix: Fix, frames, what: str = "source", up: str = "auto") -> None:
    """A note on ``fix`` if these frames (raw; ``fix``, floor included, applied here) may be upside down: their
    median point lower than :data:`UPSIDE_DOWN` of their height (with ``up`` "auto" only: an up axis given is
    the user's)."""
    if up != "auto" or not len(frames):
        return
    low = median_height([fix.apply(f) for f in frames])
    if low < UPSIDE_DOWN:
        ax = "y" if fix.rotation is Y_UP else "z"
        fix.notes.append(f"{what}: may be upside down: the frames' median point lies at {100 * low:.0f} % of their "
                         f"height (a standing body's at 51 to 61 %); if the result stands on its head, give "
                         f"--source-up {ax}-down")


def detect_floor(fix: Fix, frames, what: str = "source") -> None:
    """Sets ``fix.floor`` (with a note) if any of these frames (raw, ``fix`` not yet applied) shows a floor."""
    n = [int(floor_points(fix.apply(f)).sum()) for f in frames]
    if any(n):
        fix.floor = True
        fix.notes.append(f"{what}: a floor is in the scans ({max(n)} points within {100 * FLOOR_BAND:.0f} cm of "
                         "the lowest, flat and wider than the body): dropped in every frame that shows one")


def floor_up(stats, names, frames, units: str = "auto", fps: float = 30.0, what: str = "source") -> str:
    """The up axis to read a source by: 'z' where the automatic rule (:func:`check_source`) would turn it to Y-up
    only because a floor under a Z-up body is wider than the body is tall (a 2.4 x 2.4 m floor under the demo's 1.35
    m body was read as Y-up, and the joints came out about 2.3 m off; a probe of studio input), else 'auto'. Told
    on ``frames`` (four of them looked at, raw): a floor read with Z up (:func:`floor_points`; a vertical plane,
    as a Y-up scan's floor is with Z up, is none)."""
    try:
        if check_source(stats, names, what, units, "auto", fps).rotation is None:
            return "auto"
        z = check_source(stats, names, what, units, "z", fps)
    except InputError:
        return "auto"
    step = max(1, len(frames) // 4)
    return "z" if any(floor_points(z.apply(f)).any() for f in list(frames)[::step]) else "auto"


def _choice(value, allowed, option):
    if value not in allowed:
        raise InputError(f"{option} {value}: give one of {', '.join(allowed)}")


def units_scale(size: float, what: str, units: str = "auto", measured: str = "tall") -> tuple[float, str | None]:
    """The factor to metres of a body ``size`` units tall: (factor, note or None); refuses what fits no unit."""
    _choice(units, ("auto", *UNITS), "--units")
    lo, hi = HEIGHT_M
    if units != "auto":
        f = UNITS[units]
        if not lo <= size * f <= hi:
            raise InputError(f"{what} is {size * f:.3g} m {measured} read in {units}: a body is {lo}-{hi} m "
                             "(give the right --units, or --units auto)")
        return f, (None if units == "m" else f"{what}: read in {units} as asked (--units {units}), scaled to metres")
    for name in ("m", "cm", "mm"):
        f = UNITS[name]
        if lo <= size * f <= hi:
            if name == "m":
                return 1.0, None
            return f, (f"{what} is {size:.4g} units {measured}: read as {name}, scaled by {f:g} to metres "
                       f"(--units m to refuse instead)")
    raise InputError(f"{what} is {size:.3g} units {measured}: not a body in metres ({lo}-{hi}), centimetres or "
                     "millimetres; check its scale (a human, whole, in one file per frame; a floor or other things "
                     "in the scans make it wider)")


# ----------------------------------------------------------------------------------------------------- source

def frame_stats(points: np.ndarray) -> np.ndarray:
    """(N, 3) points of one frame -> (10,) summary: N, the box's min (3) and max (3), the median point (3)."""
    q = np.ascontiguousarray(np.asarray(points, np.float32).T)     # (3, N): each coordinate's values contiguous,
    with np.errstate(all="ignore"):                                 # reduced two to three times faster than by column
        return np.concatenate([[q.shape[1]], q.min(1), q.max(1), np.median(q, 1)]).astype(np.float64)


def check_source(stats: np.ndarray, names: list[str], what: str = "source", units: str = "auto",
                 up: str = "auto", fps: float = 30.0) -> Fix:
    """Units, up axis, flatness, size and jumps of a scan sequence from its :func:`frame_stats` (F, 10).

    ``names`` name each frame in messages (file names). Returns the :class:`Fix` to apply to every frame.
    """
    _choice(up, UPS, "--up")
    stats = np.asarray(stats, np.float64).reshape(-1, 10)
    F = len(stats)
    if F == 0:
        raise InputError(f"{what} has no frames; give at least 2 scans")
    fix = Fix()
    with np.errstate(all="ignore"):
        ext = stats[:, 4:7] - stats[:, 1:4]                            # (F, 3)
        big, small = ext.max(1), ext.min(1)
        flat = small < FLAT * big
        if flat.any():
            i = int(np.argmax(flat))
            ax = "xyz"[int(np.argmin(ext[i]))]
            n = int(flat.sum())
            raise InputError(f"{names[i]}: the points are flat (extent along {ax} {ext[i].min():.3g} for "
                             f"{big[i]:.3g} across{f'; {n} of {F} frames are' if n > 1 else ''}): a scan of a "
                             "body has depth; give the 3D points, not a projection")
        E = np.median(ext, 0)
        along_y = up in ("y", "y-down") or (up == "auto" and np.argmax(E) == 1 and E[1] > 1.2 * E[2])
        down = up in ("z-down", "y-down")
        if down:
            fix.rotation = UP_TURNS[up]
            fix.notes.append(f"{what}: read as {up} and turned head up, Z-up (--source-up {up})")
        elif along_y:
            fix.rotation = UP_TURNS["y"]
            fix.notes.append(f"{what}: tallest along Y ({E[1]:.3g} vs {E[2]:.3g} along Z): read as Y-up and "
                             "turned to Z-up" + (" (--up y)" if up == "y" else " (--up z to refuse instead)"))
        if along_y:
            ext = ext[:, [0, 2, 1]]
            E = E[[0, 2, 1]]
        size = float(np.median(big))
        fix.scale, note = units_scale(size, what, units, "across")
        if note:
            fix.notes.append(note)
        ratio = big / size
        odd = (ratio > 2.5) | (ratio < 0.4)
        if odd.any():
            i = int(np.argmax(odd))
            raise InputError(f"{names[i]}: its points span {big[i]:.3g} while the frames span about {size:.3g} "
                             "(stray points, another unit or another object?); fix or remove that frame")
        c = fix.apply(stats[:, 7:10]).astype(np.float64)               # median points in metres, Z up
        far = float(np.abs(c).max())
        if far > FAR:
            raise InputError(f"{what}: the body lies {far / 1000:.3g} km from the origin (map coordinates?), where the "
                             f"scans' 32-bit coordinates are {far * 2 ** -23 * 1000:.2g} mm apart and SPEC 5's root "
                             "rule scales about the origin; move the sequence near the origin first")
        step = np.linalg.norm(np.diff(c, axis=0), axis=1)
        limit = max(MIN_JUMP, MAX_SPEED / fps)
        if (step > limit).any():
            i = int(np.argmax(step > limit)) + 1
            raise InputError(f"{names[i]}: the body jumps {step[i - 1]:.2f} m from {names[i - 1]} (more than "
                             f"{limit:.2g} m a frame at {fps:g} fps); remove or fix that frame, or check the order")
    return fix


# ----------------------------------------------------------------------------------------------------- target

def check_faces(faces, n_vertices: int, what: str = "target"):
    """Faces (M, 3) int64 of a mesh of ``n_vertices``, or None for no faces; refuses bad indices."""
    if faces is None:
        return None
    F = np.asarray(faces)
    if F.size == 0:
        return None
    if F.ndim != 2 or F.shape[1] != 3 or not np.issubdtype(F.dtype, np.integer):
        raise InputError(f"{what}: faces must be triangles (M, 3) of vertex indices, got {F.shape} {F.dtype}; "
                         "triangulate the mesh")
    F = F.astype(np.int64)
    if F.min() < 0 or F.max() >= n_vertices:
        raise InputError(f"{what}: face indices out of range ({F.min()}..{F.max()} for {n_vertices} vertices); "
                         "the file is damaged, export it again")
    return F


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    with np.errstate(all="ignore"):
        a, b, c = (np.asarray(V, np.float64)[F[:, i]] for i in range(3))
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def surface_samples(V: np.ndarray, F, n: int = 4096, seed: int = 0) -> np.ndarray:
    """n area-weighted random points on the faces of a mesh (the vertices when it has none) (n, 3)."""
    V = np.asarray(V, np.float64)
    if F is None or not len(F):
        return V
    area = face_areas(V, F)
    total = area.sum()
    if not np.isfinite(total) or total <= 0:
        return V
    rng = np.random.default_rng(seed)
    f = rng.choice(len(F), n, p=area / total)
    u, v = rng.random((2, n, 1))
    flip = (u + v) > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    a = V[F[f, 0]]
    return a + u * (V[F[f, 1]] - a) + v * (V[F[f, 2]] - a)


def _components(n: int, edges: np.ndarray) -> np.ndarray:
    """Connected components of a graph of n nodes: (n,) labels (the smallest node of each component)."""
    lab = np.arange(n)
    if not len(edges):
        return lab
    a, b = edges[:, 0], edges[:, 1]
    while True:
        la, lb = lab[a], lab[b]
        if (la == lb).all():
            return lab
        m = np.minimum(la, lb)
        np.minimum.at(lab, la, m)                 # hook each root onto the smaller neighbouring label
        np.minimum.at(lab, lb, m)
        while True:                               # pointer jumping until every node points at its root
            nxt = lab[lab]
            if (nxt == lab).all():
                break
            lab = nxt


def _voxel_edges(P: np.ndarray, h: float) -> np.ndarray:
    """Edges joining each point to one point of every occupied neighbouring cell of a grid of size h (and its own)."""
    key = np.floor((P - P.min(0)) / h).astype(np.int64)
    dims = key.max(0) + 3
    lin = ((key[:, 0] + 1) * dims[1] + key[:, 1] + 1) * dims[2] + key[:, 2] + 1
    cells, first, inv = np.unique(lin, return_index=True, return_inverse=True)
    inv = inv.ravel()
    edges = [np.stack([np.arange(len(P)), first[inv]], 1)]              # every point to its cell's first point
    offs = [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) > (0, 0, 0)]
    for i, j, k in offs:
        nb = cells + (i * dims[1] + j) * dims[2] + k
        pos = np.searchsorted(cells, nb).clip(0, len(cells) - 1)
        hit = cells[pos] == nb
        edges.append(np.stack([first[hit], first[pos[hit]]], 1))
    return np.concatenate(edges)


def islands(V: np.ndarray, F=None, cell: float = 1 / 20) -> np.ndarray:
    """(N,) labels of the spatially separate parts of a body: faces join their vertices, and points in the
    same or neighbouring cells of a grid of ``cell`` (1/20) of the body's size join too (gaps under that always
    join)."""
    V = np.asarray(V, np.float64)
    size = float((np.percentile(V, 99, 0) - np.percentile(V, 1, 0)).max()) or 1.0
    edges = [_voxel_edges(V, size * cell)]
    if F is not None and len(F):
        edges += [F[:, [0, 1]], F[:, [1, 2]]]
    return _components(len(V), np.concatenate(edges))


@dataclass
class Body:
    """A target after :func:`prepare_target`: vertices, faces, which input vertices were kept, and the fix."""
    vertices: np.ndarray
    faces: np.ndarray | None
    kept: np.ndarray | None              # indices into the input vertices, or None for all
    fix: Fix


def prepare_target(V, F=None, what: str = "target", units: str = "auto", up: str = "auto",
                   keep_largest_island: bool = False, floor: bool = False) -> Body:
    """Islands, up axis, units (and with ``floor`` the floor) of a target (:func:`normalise_target`), then
    :func:`check_tpose`. Returns the body in metres, Z up."""
    body = normalise_target(V, F, what, units, up, keep_largest_island, floor)
    check_tpose(body.vertices, body.faces, what)
    return body


def normalise_target(V, F=None, what: str = "target", units: str = "auto", up: str = "auto",
                     keep_largest_island: bool = False, floor: bool = False) -> Body:
    """Faces, stray islands, up axis and units of a target: the body in metres, Z up, and what was done.
    With ``floor``, a body whose lowest point is off z = 0 (SPEC 4: feet on the floor; the networks read
    its height above it) by more than :data:`FLOOR` is moved onto it."""
    _choice(up, UPS[:3], "--up")
    V = np.asarray(V, np.float32)
    F = check_faces(F, len(V), what)
    fix, kept = Fix(), None
    with np.errstate(all="ignore"):
        if F is not None and not (face_areas(V, F) > 0).any():
            raise InputError(f"{what}: every face has zero area (degenerate); export the mesh again, "
                             "or give its points alone as a point cloud")
        lab = islands(V, F)
        ids, count = np.unique(lab, return_counts=True)
        if len(ids) > 1 and count.max() >= 0.3 * len(V):          # else too sparse to tell parts apart
            main = lab == ids[np.argmax(count)]
            lo, hi = V[main].min(0), V[main].max(0)
            gap = ISLAND_GAP * float((hi - lo).max())
            far = [i for i in ids if (V[lab == i].max(0) < lo - gap).any() or (V[lab == i].min(0) > hi + gap).any()]
            if far:
                farm = np.isin(lab, far)
                dist = float(np.max(np.maximum(lo - V[farm], V[farm] - hi).clip(0).max(1)))
                n_far, n_main = int(farm.sum()), int(main.sum())
                biggest = max(int((lab == i).sum()) for i in far)
                if biggest > 0.3 * n_main:
                    raise InputError(f"{what}: holds more than one body ({n_main} and {biggest} points, apart); "
                                     "give one body")
                if not keep_largest_island:
                    raise InputError(f"{what}: {len(far)} stray part(s) of {n_far} vertices lie up to {dist:.3g} "
                                     f"away from the body ({n_main} vertices, {float((hi - lo).max()):.3g} across); "
                                     "remove them, or add --keep-largest-island")
                kept = np.nonzero(~farm)[0]
                V = V[kept]
                if F is not None:
                    remap = np.full(len(farm), -1, np.int64)
                    remap[kept] = np.arange(len(kept))
                    F = remap[F]
                    F = F[(F >= 0).all(1)]
                    if not len(F):
                        F = None
                fix.notes.append(f"{what}: dropped {len(far)} stray part(s) of {n_far} vertices up to {dist:.3g} "
                                 f"away from the body (--keep-largest-island); the output has the {len(kept)} vertices "
                                 "left, in the file's order")
        E = np.ptp(V, 0)
        if up == "y" or (up == "auto" and np.argmin(E) == 2 and E[2] < 0.6 * min(E[0], E[1])):
            fix.rotation = Y_UP
            fix.notes.append(f"{what}: lies flat in XY (extents {E[0]:.3g} x {E[1]:.3g} x {E[2]:.3g}): read as Y-up "
                             "and turned to Z-up" + (" (--up y)" if up == "y" else " (--up z to refuse instead)"))
            E = E[[0, 2, 1]]
        if E[2] < 0.5 * max(E[0], E[1]):
            raise InputError(f"{what} is not standing upright ({E[0]:.3g} x {E[1]:.3g} across, {E[2]:.3g} along Z): "
                             "lying down? stand it up with Z up (or --up y for a Y-up file)")
        fix.scale, note = units_scale(float(E[2]), what, units)
        if note:
            fix.notes.append(note)
    V = fix.apply(V)
    turn, note = heading_fix(V, F, what)
    if turn is not None:
        fix.rotation = turn if fix.rotation is None else (turn @ fix.rotation).astype(np.float32)
        fix.notes.append(note)
        V = (V @ turn.T).astype(np.float32)
    lowest = float(V[:, 2].min())
    if floor and abs(lowest) > FLOOR:
        fix.offset = np.array([0.0, 0.0, -lowest], np.float32)
        fix.notes.append(f"{what}: its lowest point is at z = {lowest:.3g} m, not on the floor (SPEC 4): moved "
                         f"{-lowest:+.3g} m along Z (rest_joints are given on the floor)")
        V = V + fix.offset
    return Body(V, F, kept, fix)


def _turn_z(degrees: float) -> np.ndarray:
    """The rotation matrix of ``degrees`` about Z (counter-clockwise seen from above)."""
    t = np.radians(degrees)
    return np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])


def heading_fix(V, F=None, what: str = "target") -> tuple[np.ndarray | None, str | None]:
    """The turn about Z (3 x 3, applied as ``p @ turn.T``) that makes a T-pose body, Z up, face -Y with its arms
    along X (SPEC 4), and a note saying so; (None, None) if it does already (within :data:`TURNED` degrees).

    The arms' line is the widest horizontal axis of the body's surface; its front is where the soles (the lowest
    3 % of the height) reach beyond the ankles (5 to 9 %): the toes. On the 33 Anny bodies of the validation and
    test sets and the demo the arms lay within 0.4 degrees of X and the soles 0.043 to 0.059 heights toward -Y
    (a scratch count, not recorded). A body given turned was accepted before, and its result drifted (joints up
    to 0.16 m off over 40 frames; a probe of bad input). Soles nearer the ankles than :data:`FEET` heights: the
    front is not told, and only the arms are turned onto X (the smaller way round), said in the note."""
    P = surface_samples(V, F) if F is not None and len(F) else np.asarray(V, np.float64)
    with np.errstate(all="ignore"):
        lo, H = float(np.min(P[:, 2])), float(np.ptp(P[:, 2]))
        x = P[:, :2] - np.median(P[:, :2], 0)
        a = np.linalg.eigh(x.T @ x)[1][:, 1]                          # the arms' line
        phi = float(np.degrees(np.arctan2(a[1], a[0])) + 90) % 180 - 90   # its angle from X, (-90, 90]
        y = P @ _turn_z(-phi)[1]                                       # across the arms once turned onto X
        z = (P[:, 2] - lo) / H
        sole, ankle = z < 0.03, (z > 0.05) & (z < 0.09)
        toes = float(y[sole].mean() - y[ankle].mean()) / H if sole.any() and ankle.any() else 0.0
    if not np.isfinite(toes):
        toes = 0.0
    back = toes > FEET                                                 # its toes toward +Y: it faces +Y
    told = abs(toes) > FEET
    turn = -phi + (180.0 if back else 0.0)
    turn = (turn + 180.0) % 360.0 - 180.0
    if abs(turn) <= TURNED:
        return None, None
    R = _turn_z(turn).astype(np.float32)
    note = (f"{what}: faces {abs(turn):.0f} degrees away from -Y (SPEC 4: facing -Y, the arms along X; read from "
            f"the arms' line and the toes): turned {turn:+.0f} degrees about Z" if told else
            f"{what}: its arms lie {phi:.0f} degrees from X (SPEC 4: along X): turned {turn:+.0f} degrees about Z; "
            "its front was not told from its feet: if the result moves backwards, turn the target round")
    return R, note


def tpose_features(V, F=None) -> dict:
    """Shape measures of a body, Z up (see the module constants), from area-weighted samples of a mesh."""
    P = surface_samples(V, F) if F is not None and len(F) else np.asarray(V, np.float64)
    with np.errstate(all="ignore"):
        lo, hi = np.asarray(V).min(0), np.asarray(V).max(0)
        H = float(hi[2] - lo[2])
        c = np.median(P, 0)
        x = P[:, :2] - c[:2]
        _, U = np.linalg.eigh(x.T @ x / len(x))
        u, v = x @ U[:, 1], x @ U[:, 0]                  # along the widest horizontal axis, across it
        z = (P[:, 2] - lo[2]) / H
        r = np.abs(u)
        out = {"height": H, "span": float(np.ptp(u)) / H, "depth": float(np.ptp(v)) / H}
        outer = z[r > 0.6 * r.max()]
        out["arm_height"] = float(np.median(outer))
        out["arm_band"] = float(np.percentile(outer, 95) - np.percentile(outer, 5))
        ang = []
        for s in (1, -1):
            m = s * u > 0.35 * r.max()
            if m.sum() < 3:
                ang.append(90.0)
                continue
            k = np.polyfit(s * u[m], z[m] * H, 1)[0]
            ang.append(float(np.degrees(np.arctan(k))))
        out["arm_angles"] = ang
        leg = z < 0.4
        out["leg_width"] = float(np.ptp(u[leg])) / H if leg.any() else 0.0
        out["leg_depth"] = float(np.ptp(v[leg])) / H if leg.any() else 0.0
        top = z > 0.92
        out["head_width"] = float(np.ptp(u[top])) / H if top.any() else 0.0
    return out


def check_tpose(V, F=None, what: str = "target") -> dict:
    """Refuses what is not a standing human in T-pose (SPEC 4), Z up, in metres; returns the measures."""
    f = tpose_features(V, F)
    H = f["height"]
    lo, hi = HEIGHT_M
    todo = "give a standing human in T-pose (SPEC 4: arms straight and horizontal, legs straight)"
    if not lo <= H <= hi:
        raise InputError(f"{what} is {H:.3g} m tall: expected a standing human of {lo}-{hi} m, Z up, in metres; "
                         "check the units and the up axis (--units, --up)")
    if f["depth"] > DEPTH or f["span"] < 0.2:
        raise InputError(f"{what} does not look like a human body ({f['span'] * H:.2f} x {f['depth'] * H:.2f} m "
                         f"across for {H:.2f} m tall); {todo}")
    a = f["arm_angles"]
    if f["span"] < SPAN[0]:
        raise InputError(f"{what} is not in T-pose: it spans {f['span'] * H:.2f} m across for {H:.2f} m tall (a "
                         "T-pose spans about its height): arms down or bent, a posed body or an A-pose? " + todo)
    if f["span"] > SPAN[1]:
        raise InputError(f"{what} is not in T-pose: it spans {f['span'] * H:.2f} m across for {H:.2f} m tall "
                         f"(a T-pose spans about its height); {todo}")
    if not ARM_HEIGHT[0] <= f["arm_height"] <= ARM_HEIGHT[1]:
        hint = ("a posed body, or lying on its side or upside down?" if f["arm_height"] < ARM_HEIGHT[0]
                else "no head above the arms?")
        raise InputError(f"{what} is not standing in T-pose: its widest part is at {100 * f['arm_height']:.0f} % "
                         f"of its height, not at the shoulders (about 80 %) ({hint}); {todo}")
    worst = max(a, key=abs)
    if abs(worst) > ARM_ANGLE:
        how = "below" if worst < 0 else "above"
        raise InputError(f"{what} is not in T-pose: an arm is {abs(worst):.0f} degrees {how} horizontal (at most "
                         f"{ARM_ANGLE:.0f}){' (an A-pose?)' if worst < 0 else ''}; {todo}")
    if f["arm_band"] > ARM_BAND:
        raise InputError(f"{what} is not in T-pose: the arms are not straight and level ({f['arm_band'] * H:.2f} m "
                         f"between their highest and lowest points); {todo}")
    if f["leg_width"] > LEG_WIDTH:
        raise InputError(f"{what} is not in T-pose: the legs are spread ({f['leg_width'] * H:.2f} m wide at the feet "
                         f"for {H:.2f} m tall); {todo}")
    if f["leg_depth"] > LEG_DEPTH:
        raise InputError(f"{what} is not in T-pose: the legs are not straight ({f['leg_depth'] * H:.2f} m from front "
                         f"to back below the hips: a step or bent knees?); {todo}")
    if f["head_width"] > HEAD_WIDTH:
        raise InputError(f"{what} is not in T-pose: nothing narrow above the arms (no head?); {todo}")
    return f


__all__ = ["InputError", "Fix", "Body", "units_scale", "frame_stats", "check_source", "check_faces", "face_areas",
           "surface_samples", "islands", "floor_points", "detect_floor", "stray_points", "detect_strays",
           "apart_points", "detect_apart", "tell_frame", "tell_frames", "detect_cleaning", "floor_up", "median_height", "check_upright", "heading_fix", "prepare_target",
           "normalise_target", "tpose_features", "check_tpose"]


# -- frames the skeleton does not fit -------------------------------------------------------------------------

MISFIT = 2.0            # a frame whose fit (below) is more than this times the sequence's median is called misread
MISFIT_POINTS = 256     # the points of a scan its fit is measured on (every k-th, k from its count)
MISFIT_QUANTILE = 95    # the percentile of the points' distances to the skeleton's bones that measures the fit
_BONE_PARENTS = np.array(PARENTS[1:])
_BONE_STEPS = np.array([0.25, 0.5, 0.75], np.float32)    # the points along each bone that stand for it


def fit_points(points: np.ndarray) -> np.ndarray:
    """About :data:`MISFIT_POINTS` of a scan's points (every k-th), those :func:`reading_fit` reads."""
    return points[::max(1, len(points) // MISFIT_POINTS)]


def reading_fit(points: np.ndarray, joints: np.ndarray) -> float:
    """How far a scan's points lie from the skeleton read on it: the 95th percentile of each point's distance to
    the nearest of the 21 bones, over the skeleton's size (pelvis to head plus pelvis to the feet's midpoint). A
    reading that fits puts every part of the body near a bone; one that misread the body (upside down, read as a
    small body standing: the cartwheel of ``make variety``) leaves the parts it missed far from every bone. Its
    own scale (a wide body's surface lies farther from its bones) is why :func:`misread_frames` compares a frame
    with its sequence, not with a fixed bound. ``points`` (N, 3), ``joints`` (22, 3), the same units; the points
    are thinned to about :data:`MISFIT_POINTS`.

    A bone is stood for by its two ends and three points between (85 points in all), so that the distances are
    one (N, 3) x (3, 85) product: 0.12 to 0.14 ms a frame (``docs/misread.md``), against 0.55 ms for the exact
    distances to the segments (a scratch timing, not recorded), whose ratios to their sequence's median it follows."""
    j = np.asarray(joints, np.float32)
    p = np.asarray(fit_points(points), np.float32) - j[0]    # about the pelvis:
    j = j - j[0]                                           # the product's expansion keeps its digits near the body
    a = j[_BONE_PARENTS]
    q = np.concatenate([j, (a[:, None] + _BONE_STEPS[None, :, None] * (j[1:] - a)[:, None]).reshape(-1, 3)])
    near = ((p * p).sum(1)[:, None] + (q * q).sum(1)[None] - 2 * p @ q.T).min(1)
    k = int(round(MISFIT_QUANTILE / 100 * (len(near) - 1)))
    far = float(np.sqrt(max(float(np.partition(near, k)[k]), 0.0)))
    size = float(np.linalg.norm(j[15]) + np.linalg.norm(0.5 * (j[10] + j[11])))
    return far / max(size, 1e-9)


def misread_frames(fits) -> np.ndarray:
    """The indices of the frames whose :func:`reading_fit` is more than :data:`MISFIT` times the sequence's median.

    Chosen on the validation cases (``python -m nets.evaluation.misread``, ``docs/misread.md``): their 30 sequences
    without a wrong frame (source joints more than 10 cm off) reach at most 1.46 times their median; the crouched
    walk whose reading fails (val_crouch_3, 9 wrong frames) reaches 2.67, and 5 of the 6 frames over 2.0 are wrong.
    Not chosen on: the variety cases' sequences without a wrong frame reach 1.65, and 13 frames are named there,
    11 of them wrong (the cartwheel-like start, a pirouette); the test cases have none wrong and none named."""
    f = np.asarray(fits, np.float64)
    if len(f) < 3:
        return np.empty(0, np.int64)
    return np.nonzero(f > MISFIT * np.median(f))[0]


def _runs(idx) -> list[tuple[int, int]]:
    """Sorted indices as (first, last) runs of consecutive ones."""
    runs: list = []
    for i in idx:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return [tuple(r) for r in runs]


def frame_runs(idx, limit: int = 4) -> str:
    """Frame indices (sorted) as runs: '3-7, 12, 20-21' (at most ``limit`` runs, then '...')."""
    runs = [f"{a}-{b}" if b > a else f"{a}" for a, b in _runs([int(i) for i in idx])]
    return ", ".join(runs[:limit]) + (", ..." if len(runs) > limit else "")


def misread_scene_frames(fits, first: int = 0, step: float = 1.0) -> list[int]:
    """The frames :func:`misread_frames` finds, frame i numbered round(``first`` + i ``step``) (a Blender scene's
    frames: its start, and its frames a scan), sorted."""
    return sorted(set(int(round(first + i * step)) for i in misread_frames(fits)))


def misread_note(fits, first: int = 0, step: float = 1.0, names=None) -> str:
    """A note naming the frames that :func:`misread_frames` finds ('' if none): frame i numbered
    round(``first`` + i ``step``) (a Blender scene's frames: its start, and its frames a scan; the command's are its
    output's rows, from 0), and with ``names`` (one per scan: a folder's files) the files too."""
    bad = misread_frames(fits)
    if not len(bad):
        return ""
    named = misread_scene_frames(fits, first, step)
    which = f"{len(bad)} of the {len(fits)} scans"
    if names is not None:
        files = [names[a] if a == b else f"{names[a]} to {names[b]}" for a, b in _runs([int(i) for i in bad])]
        which = ", ".join(files[:4]) + (", ..." if len(files) > 4 else "") + f"; {which}"
    return (f"frames {frame_runs(named)} ({which}): the skeleton read there leaves part of "
            f"the scan far from every bone (over {MISFIT:g} times as far as in the sequence's other frames): the body "
            "may be upside down or in a pose SKR does not read, so the motion there is likely wrong")
