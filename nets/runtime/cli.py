"""The headless command: ``python -m nets.retarget --source S --target T --out OUT.npz`` (SPEC 7).

numpy only (no torch). Before any computation: the output path is checked
(an ``.npz``, not a folder, not any input file, links included; its folder is
created and a temporary file opened in it), every source frame is read once
and checked (its stray points counted), the source and the target go through
the plausibility checks of :mod:`nets.core.checks` (the unambiguous fixes,
``--units``, ``--up``, ``--keep-largest-island`` (for an object beside the
body in the scans too), stray points and a floor dropped, are applied and said on stderr), and the weights are tried on one
frame. Then the sequence is read again chunk by chunk and the result streamed
into the temporary file, which is moved into place only when complete (with
the permissions of the file it replaces); nothing is left behind on failure,
Ctrl-C included. Memory
does not grow with the number of frames: frames, vertices and the per-frame
arrays are never all held at once (``docs/memory.md``).

Bad input exits with code 2 and one line ``error: ...`` on stderr.
"""
from __future__ import annotations

import argparse
import math
import os
import secrets
import shutil
import signal
import stat
import sys
import tempfile
import threading
import time
import zipfile
from collections import deque
from pathlib import Path

import numpy as np

from ..core.checks import (FLOOR_FRAMES, UPS, check_source, check_upright, detect_cleaning, floor_up,
                           fit_points, misread_note, prepare_target, reading_fit, tell_frames)
from ..core.inputs import FORMATS, InputError, check_points, load_points_file, open_source
from .retargeter import WEIGHTS_DIR, Retargeter

CHUNK = 256           # frames read, checked and run through SKR and SMRM at a time
POSE = 64             # frames posed (LBS) at a time (its temporaries: about 2 MB a frame for 14k vertices)
PER_FRAME = ("joints", "rotations", "root", "source_joints")
WIDTH = {"joints": (22, 3), "rotations": (22, 4), "root": (3,), "source_joints": (22, 3)}


class Interrupted(BaseException):
    """SIGTERM, turned into an exception so that the temporary file is removed."""


# ----------------------------------------------------------------------------------------------- the output

def _name_max(folder: Path) -> int:
    while not folder.exists():
        folder = folder.parent
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def check_output(out, inputs: list[Path]) -> tuple[Path, list[Path]]:
    """(the resolved output path, the folders created for it), after checking that it can be written and
    destroys no input (the same file under any name: symbolic or hard links count)."""
    text = os.fspath(out)
    out = Path(text)
    if text.endswith(("/", os.sep)):
        raise InputError(f"--out {text} is a folder; give a file name ending in .npz")
    limit = _name_max(out.absolute().parent)
    too_long = [p for p in out.parts if len(os.fsencode(p)) > limit]
    if too_long:
        raise InputError(f"--out: the file name is {len(os.fsencode(too_long[0]))} bytes long, the file system "
                         f"allows {limit}; give a shorter name")
    if out.is_dir():
        raise InputError(f"--out {text} is a folder; give a file name ending in .npz")
    if out.suffix.lower() != ".npz":
        raise InputError(f"--out {text}: the output must be an .npz file (a name ending in .npz)")
    try:
        res = out.resolve()
    except (OSError, RuntimeError) as e:          # a loop of symbolic links
        raise InputError(f"--out {text}: cannot resolve the path ({e})") from None
    if res.is_dir():
        raise InputError(f"--out {text} is a folder; give a file name ending in .npz")
    if res.exists():
        for f in inputs:
            try:
                same = os.path.samefile(res, f)
            except OSError:
                same = False
            if same:
                raise InputError(f"--out {text} is the input file {f} (or a link to it); writing it would destroy "
                                 "the input: choose another name")
    created, p = [], res.parent
    while not p.exists():
        created.append(p)
        p = p.parent
    if not p.is_dir():
        raise InputError(f"--out {text}: {p} is a file, not a folder; give another path")
    try:
        res.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out {text}: cannot create the folder {res.parent} ({e.strerror})") from None
    return res, created[::-1]


class Output:
    """The output file: written in a temporary file in its own folder (anonymous where the system allows,
    so that even a killed process leaves nothing), moved into place by :meth:`commit`."""

    def __init__(self, path: Path):
        self.path, self.tmp = path, None
        folder = path.parent
        try:
            try:
                fd = os.open(folder, os.O_TMPFILE | os.O_RDWR, 0o666)
            except (AttributeError, OSError) as e:
                if isinstance(e, OSError) and e.errno not in (95, 22, 21, 2):   # EOPNOTSUPP, EINVAL, EISDIR, ENOENT
                    raise
                self.tmp = folder / f".{secrets.token_hex(4)}.npz.part"
                # O_BINARY: Windows opens a file in text mode otherwise (each LF written as CRLF), as tempfile knows
                fd = os.open(self.tmp, os.O_CREAT | os.O_EXCL | os.O_RDWR | getattr(os, "O_BINARY", 0), 0o666)
        except OSError as e:
            raise InputError(f"--out {path}: cannot write in {folder} ({e.strerror})") from None
        self.file = os.fdopen(fd, "w+b")

    def commit(self) -> None:
        """Move the file into place (the command's ``--out``, Blender's ``save_npz``: one path for both). A file it
        replaces keeps its permissions: the new file takes its place, not its mode bits."""
        self.file.flush()
        try:
            mode = stat.S_IMODE(os.stat(self.path).st_mode)
        except FileNotFoundError:
            mode = None
        if mode is not None and hasattr(os, "fchmod"):   # Windows has no fchmod before Python 3.13
            os.fchmod(self.file.fileno(), mode)
        os.fsync(self.file.fileno())
        if self.tmp is None:                      # give the anonymous file a name, then move it over the output
            tmp = self.path.parent / f".{secrets.token_hex(4)}.npz.part"
            root = os.open("/", os.O_RDONLY)
            try:                                  # src_dir_fd makes it linkat(AT_SYMLINK_FOLLOW), as O_TMPFILE needs
                os.link(f"/proc/self/fd/{self.file.fileno()}", tmp, src_dir_fd=root, follow_symlinks=True)
            finally:
                os.close(root)
            self.tmp = tmp
        self.file.close()                         # closed before the move: Windows cannot rename an open file
        os.replace(self.tmp, self.path)
        self.tmp = None
        if mode is not None and not hasattr(os, "fchmod"):   # after the move: a read-only .part could not be moved
            os.chmod(self.path, mode)                         # over, nor removed, on Windows

    def discard(self) -> None:
        try:
            self.file.close()
        finally:
            if self.tmp is not None:
                self.tmp.unlink(missing_ok=True)
                self.tmp = None


def _npy_header(f, shape: tuple, dtype=np.float32) -> None:
    np.lib.format.write_array_header_2_0(f, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
                                             "fortran_order": False, "shape": tuple(shape)})


class NpzWriter:
    """Writes an ``.npz`` (the format ``np.load`` reads) member by member into an open binary file."""

    def __init__(self, file):
        self.zip = zipfile.ZipFile(file, "w", compression=zipfile.ZIP_STORED, allowZip64=True)

    def array(self, name: str, a: np.ndarray) -> None:
        with self.zip.open(f"{name}.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array(f, np.asarray(a), allow_pickle=False)

    def open_stream(self, name: str, shape: tuple, dtype=np.float32):
        f = self.zip.open(f"{name}.npy", "w", force_zip64=True)
        _npy_header(f, shape, dtype)
        return f

    def close(self) -> None:
        self.zip.close()

    def abandon(self) -> None:
        """Forget the archive unfinished (the file is discarded): nothing more is written to it, not even later."""
        self.zip.fp = None


# ----------------------------------------------------------------------------------------------- the run

def retarget_to_file(r: Retargeter, src, fix, file, fps: float, progress=None) -> np.ndarray:
    """Run the whole source (a :class:`nets.core.inputs.Source`, frames turned by ``fix``) in chunks of
    :data:`CHUNK` frames and stream the SPEC 7 arrays into ``file`` (an open binary file). Returns each frame's
    :func:`nets.core.checks.reading_fit` (F,): how well the source skeleton fits its scan."""
    F, V = len(src), len(r.vertices)
    spool = {k: tempfile.TemporaryFile() for k in PER_FRAME}      # the small per-frame arrays, off memory
    w = NpzWriter(file)
    fits, thinned = [], deque()      # the scans' thinned points, held until their frame's source joints come out
    try:
        r.reset()
        done = 0
        with w.open_stream("vertices", (F, V, 3)) as f:
            def write(res):
                nonlocal done
                fits.extend(reading_fit(thinned.popleft(), j) for j in res["source_joints"])
                for k in PER_FRAME:
                    spool[k].write(np.ascontiguousarray(res[k], np.float32).tobytes())
                for c in range(0, len(res["joints"]), POSE):
                    v = r.pose_vertices(res, c, c + POSE)
                    if not np.isfinite(v).all():
                        raise RuntimeError(f"the result is not finite at frame {done + c}: the weights or the "
                                           "input are broken")
                    f.write(np.ascontiguousarray(v, np.float32).tobytes())
                done += len(res["joints"])

            for chunk in src.chunks(CHUNK):
                scans = [fix.apply(p) for p in chunk]
                thinned.extend(fit_points(p) for p in scans)
                write(r.push(scans))
                if progress:
                    progress("retarget", done, F)
            held = r.finish(vertices=False)             # the frames the latency still held
            write(held)
            if progress and len(held["joints"]):
                progress("retarget", done, F)
        if done != F:
            raise InputError(f"source {src.path}: changed while it was read ({done} frames, {F} expected)")
        for k in PER_FRAME:
            spool[k].seek(0)
            with w.zip.open(f"{k}.npy", "w", force_zip64=True) as f:
                _npy_header(f, (F, *WIDTH[k]))
                shutil.copyfileobj(spool[k], f, 1 << 20)
        for k, v in r.static_outputs().items():
            w.array(k, v)
        w.array("fps", np.float32(fps))
        w.close()
        return np.asarray(fits)
    except BaseException:
        w.abandon()
        raise
    finally:
        for s in spool.values():
            s.close()


def read_source(src, progress=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pass 1: every frame read and checked (:func:`nets.core.checks.tell_frames`): (F, 10) summaries of its points
    less its stray ones and the parts apart from its body, (F,) how many stray points those are (a frame's own
    rule, in any unit and about any axis, so it is told here, before the fix, in the one pass that reads every
    frame; a stray point in any frame is dropped, and the checks see the frames without them), and (F,) the points
    in parts apart from the body (an object, another person) and (F,) the largest such part's size against the
    body's (after the strays: refused, or dropped with ``--keep-largest-island``)."""
    stats, strays = np.empty((len(src), 10)), np.zeros(len(src), np.int64)
    apart, ratios = np.zeros(len(src), np.int64), np.zeros(len(src))
    i = 0
    for chunk in src.chunks(CHUNK):
        for t in tell_frames([check_points(p, src.names[i + j]) for j, p in enumerate(chunk)]):
            stats[i], strays[i], apart[i], ratios[i] = t
            i += 1
        if progress:
            progress("read", i, len(src))
    return stats[:i], strays[:i], apart[:i], ratios[:i]


class Reporter:
    """Progress on one line of a terminal (only the last one elsewhere); notes and errors on their own lines."""

    def __init__(self, stream=None):
        self.stream, self.open = stream or sys.stderr, False

    def progress(self, what: str, i: int, n: int) -> None:
        if self.stream.isatty():
            print(f"\r{what}: {i}/{n} frames", end="", file=self.stream, flush=True)
            self.open = True
        if i == n:
            self.end()
            if not self.stream.isatty() and what == "retarget":
                print(f"{what}: {i}/{n} frames", file=self.stream, flush=True)

    def end(self) -> None:
        if self.open:
            print(file=self.stream, flush=True)
            self.open = False

    def line(self, text: str) -> None:
        self.end()
        print(text, file=self.stream, flush=True)


def _weights(a) -> Path:
    folder = Path(a.weights) if a.weights else WEIGHTS_DIR / a.preset
    if not folder.is_dir():
        raise InputError(f"weights {folder}: no such folder; give --weights DIR with skr, smrm and skin .safetensors")
    missing = [n for n in ("skr", "smrm", "skin") if not (folder / f"{n}.safetensors").is_file()]
    if missing:
        raise InputError(f"weights {folder}: missing {', '.join(m + '.safetensors' for m in missing)}")
    return folder


def _retargeter(V, faces, folder: Path, preset: str, first: np.ndarray, hypotheses: int | None = None,
                latency: int | None = None, scan_points: int | None = None,
                rotation_lag: int | None = None, follow: int | None = None) -> Retargeter:
    """The Retargeter, tried on one frame, so that weights that do not fit fail before any output."""
    def why(e):
        return f"{type(e).__name__}: {(str(e).splitlines() or [''])[0][:160]}"
    try:
        with np.errstate(all="ignore"):     # (SKR and SKIN read the target here)
            r = Retargeter(V, faces, folder, preset, hypotheses=hypotheses, latency=latency, scan_points=scan_points,
                           rotation_lag=rotation_lag, follow=follow)
    except InputError:
        raise
    except (ValueError, KeyError, IndexError, TypeError) as e:
        raise InputError(f"weights {folder}: cannot use them ({why(e)}); give --weights with skr, smrm and skin "
                         ".safetensors written by nets.training") from None
    try:
        with np.errstate(all="ignore"):     # damaged weights: the message below, not numpy's warnings
            r.push([first])
            out = r.finish()      # the one frame through every network, whatever the latency
        r.reset()
    except (ValueError, KeyError, IndexError, TypeError) as e:
        raise InputError(f"weights {folder}: they do not fit this version of the networks ({why(e)}); give "
                         "--weights with weights trained by this version") from None
    bad = [k for k, v in out.items() if isinstance(v, np.ndarray) and v.dtype.kind == "f" and not np.isfinite(v).all()]
    if bad:
        raise InputError(f"weights {folder}: the first frame's {', '.join(bad)} came out not finite: the weights "
                         "are damaged (or the target is); give --weights with weights written by nets.training")
    return r


def _scan_points(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if not 64 <= n <= 8192:
        raise argparse.ArgumentTypeError(f"must be a whole number from 64 to 8192, got {text!r}")
    return n


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m nets.retarget", description="retarget a scan sequence onto a target")
    ap.add_argument("--source", required=True, type=Path, help="a folder of per-frame files, or an .npz with points")
    ap.add_argument("--target", required=True, type=Path, help="the T-pose target (mesh or point cloud file)")
    ap.add_argument("--out", required=True, help="the result, an .npz with the SPEC 7 keys")
    ap.add_argument("--preset", default="compact")
    ap.add_argument("--weights", type=Path, default=None, help="a folder of skr/smrm/skin .safetensors")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--units", choices=("auto", "m", "cm", "mm"), default="auto",
                    help="units of the source and target (auto: from the body's size, said on stderr)")
    ap.add_argument("--up", choices=("auto", "z", "y"), default="auto",
                    help="up axis of the source and target (auto: Y-up detected and turned, said on stderr)")
    ap.add_argument("--source-up", choices=UPS, default=None,
                    help="the source's up axis, if not --up's: y-down or z-down for a source whose axis points down "
                         "(a camera's frame; a source that may be upside down is said on stderr)")
    ap.add_argument("--latency", type=int, choices=range(0, 31), default=None, metavar="FRAMES",
                    help="frames of latency for smoothing SKR's source joints over both sides (with --rotation-lag 0, "
                         "0 is strictly causal; default: the weights' runtime.json, chosen on validation cases)")
    ap.add_argument("--rotation-lag", type=int, choices=range(0, 31), default=None, metavar="FRAMES",
                    help="frames more for smoothing the retargeted rotations (a frame is written once the scan "
                         "latency + rotation lag frames later is in; default: the weights' runtime.json)")
    ap.add_argument("--hypotheses", type=int, choices=(1, 2, 4), default=None,
                    help="SKR readings per scan (4: as is, front/back swapped, and both mirrored, the one that "
                         "fits the previous frame kept; 1: fastest; default: the weights' runtime.json)")
    ap.add_argument("--follow", type=int, choices=(0, 1, 2), default=None, metavar="READINGS",
                    help="after the first choice among the hypotheses, read each scan this many times (1: as is; 2: "
                         "and its mirror image), turned to face as the frame before: the cost of --hypotheses 1 "
                         "(or 2) without its front/back swaps; 0: every hypothesis on every scan (default: the "
                         "weights' runtime.json)")
    ap.add_argument("--scan-points", type=_scan_points, default=None, metavar="N",
                    help="points SKR reads from each scan, 64 to 8192 (its cost grows with them; default: the "
                         "weights' runtime.json)")
    ap.add_argument("--keep-largest-island", action="store_true",
                    help="drop parts of the target that lie apart from the body (the output has the rest), and "
                         "objects apart from the body in the scans (a prop beside it), in every frame that has one")
    return ap


def run(a, say: Reporter) -> int:
    t0 = time.time()
    if not (math.isfinite(a.fps) and 0 < a.fps <= 1000):
        raise InputError(f"--fps {a.fps:g}: give a frame rate above 0 and at most 1000")
    target = a.target
    if not target.exists():
        raise InputError(f"target {target} does not exist")
    if target.is_dir():
        raise InputError(f"target {target} is a folder; give one mesh or point-cloud file ({'/'.join(FORMATS)})")
    src = open_source(a.source)
    folder = _weights(a)
    inputs = list(getattr(src, "files", [src.path])) + [target] + sorted(folder.glob("*.safetensors"))
    out, created = check_output(a.out, inputs)
    output = None
    try:
        output = Output(out)
        for n in src.notes:
            say.line(f"note: {n}")
        stats, strays, apart, ratios = read_source(src, say.progress)
        if len(stats) < 2:
            raise InputError(f"source {a.source} has {len(stats)} frame(s): a motion needs at least 2")
        head = next(iter(src.chunks(FLOOR_FRAMES)))
        up = a.source_up or a.up
        if up == "auto":        # a floor wider than the body is tall made the box tallest along Y
            up = floor_up(stats, src.names, head, a.units, a.fps)
        fix = check_source(stats, src.names, "source", a.units, up, a.fps)
        if up != (a.source_up or a.up):
            fix.notes.append("source: read with Z up, under its floor: the floor, wider than the body is tall, "
                             "made the scans widest along Y (--source-up y to read it so instead)")
        detect_cleaning(fix, strays, apart, ratios, src.names, head, src.names[:len(head)], a.keep_largest_island)
        check_upright(fix, head, "source", a.source_up or a.up)
        for n in fix.notes:
            say.line(f"note: {n}")
        V, faces = load_points_file(target, target.name)
        body = prepare_target(V, faces, target.name, a.units, a.up, a.keep_largest_island, floor=True)
        for n in body.fix.notes:
            say.line(f"note: {n}")
        first = fix.apply(head[0])
        r = _retargeter(body.vertices, body.faces, folder, a.preset, first, a.hypotheses, a.latency, a.scan_points,
                        a.rotation_lag, a.follow)
        need = len(stats) * len(body.vertices) * 12 + len(stats) * 1024 + (1 << 20)
        free = shutil.disk_usage(out.parent).free
        if need > free:
            raise InputError(f"--out {a.out}: needs {need / 2**30:.2f} GiB, {out.parent} has "
                             f"{free / 2**30:.2f} GiB free")
        fits = retarget_to_file(r, src, fix, output.file, a.fps, say.progress)
        output.commit()
    except BaseException:
        if output is not None:
            output.discard()
        for d in reversed(created):
            try:
                d.rmdir()
            except OSError:
                break
        raise
    say.end()
    misread = misread_note(fits, names=src.names)     # the output's rows (from 0), and the scans by name
    if misread:
        say.line(f"note: output {misread}")
    print(f"wrote {a.out}: {len(stats)} frames, {len(body.vertices)} vertices in {time.time() - t0:.1f} s", flush=True)
    return 0


def _import_trimesh() -> None:
    """Import trimesh with Ctrl-C and SIGTERM held, then raise the one that came meanwhile. trimesh imports its
    optional modules (scipy, networkx) inside ``except BaseException``, which swallowed an interrupt there: the
    run went on and replaced ``--out`` (found by a probe of bad input)."""
    got: list = []
    held = {s: signal.signal(s, lambda n, f: got.append(n)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        import trimesh  # noqa: F401
    finally:
        for s, h in held.items():
            signal.signal(s, h)
    if got:
        raise Interrupted() if got[0] == signal.SIGTERM else KeyboardInterrupt()


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    say = Reporter()
    old = None
    if threading.current_thread() is threading.main_thread():
        def stop(signum, frame):
            raise Interrupted()
        old = signal.signal(signal.SIGTERM, stop)
    try:
        if old is not None:
            _import_trimesh()
        return run(a, say)
    except InputError as e:
        say.line(f"error: {e}")
        return 2
    except (KeyboardInterrupt, Interrupted) as e:
        say.line("error: interrupted; nothing was written")
        return 143 if isinstance(e, Interrupted) else 130
    except OSError as e:                                # disk full, file vanished while reading, ...
        say.line(f"error: {e.filename + ': ' if e.filename else ''}{e.strerror or e}")
        return 1
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)
