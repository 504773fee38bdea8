"""The headless command: ``python -m nets.retarget --source S --target T --out OUT.npz`` (SPEC 7).

numpy only (no torch). Every output path is checked before any computation;
the result is streamed chunk by chunk into a temporary file in the
destination folder (the vertices of a long sequence are never all in memory)
and moved into place only when complete; nothing is left behind on failure.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
import zipfile
from pathlib import Path

import numpy as np

from ..core.inputs import InputError, load_points_file, load_source
from .retargeter import Retargeter

CHUNK = 256


def check_output(out: Path, inputs: list[Path]) -> Path:
    """The resolved output path, after checking that it can be written and destroys no input."""
    out = Path(out)
    if out.suffix.lower() != ".npz":
        raise InputError(f"--out {out}: the output must be an .npz file")
    res = out.resolve()
    if res.is_dir():
        raise InputError(f"--out {out} is a folder; give a file name ending in .npz")
    for i in inputs:
        files = [p for p in i.iterdir() if p.is_file()] if i.is_dir() else [i]
        if any(res == f.resolve() for f in files):
            raise InputError(f"--out {out} is one of the input files; choose another name")
    try:
        res.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out {out}: cannot create its folder ({e.strerror})") from None
    if not os.access(res.parent, os.W_OK):
        raise InputError(f"--out {out}: the folder {res.parent} is not writable")
    if len(res.name.encode()) > 240:
        raise InputError(f"--out {out}: the file name is too long (at most 240 bytes)")
    return res


class NpzWriter:
    """Writes an ``.npz`` (the format ``np.load`` reads) member by member, one array in chunks."""

    def __init__(self, path: Path):
        self.path = path
        self.zip = zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True)

    def array(self, name: str, a: np.ndarray) -> None:
        with self.zip.open(f"{name}.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array(f, np.asarray(a), allow_pickle=False)

    def open_stream(self, name: str, shape: tuple, dtype=np.float32):
        f = self.zip.open(f"{name}.npy", "w", force_zip64=True)
        np.lib.format.write_array_header_2_0(f, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
                                                 "fortran_order": False, "shape": tuple(shape)})
        return f

    def close(self) -> None:
        self.zip.close()


def retarget_to_file(r: Retargeter, scans: list, out: Path, fps: float, progress=None) -> None:
    """Run the whole sequence in chunks of :data:`CHUNK` frames and stream the SPEC 7 arrays to ``out``."""
    tmp = out.with_name(f".{out.name}.{os.getpid()}.part")
    F, V = len(scans), len(r.vertices)
    parts: dict[str, list] = {"joints": [], "rotations": [], "root": [], "source_joints": []}
    try:
        w = NpzWriter(tmp)
        r.reset()
        with w.open_stream("vertices", (F, V, 3)) as f:
            for s in range(0, F, CHUNK):
                res = r._retarget(r._scan_joints(scans[s:s + CHUNK]))
                for k in parts:
                    parts[k].append(res[k])
                for c in range(0, len(res["joints"]), 64):
                    f.write(r.pose_vertices(res, c, c + 64).tobytes())
                if progress:
                    progress(min(F, s + CHUNK), F)
        for k, v in parts.items():
            w.array(k, np.concatenate(v))
        for k, v in r.static_outputs().items():
            w.array(k, v)
        w.array("fps", np.float32(fps))
        w.close()
        os.replace(tmp, out)
    except BaseException:
        try:
            w.close()
        except Exception:
            pass
        tmp.unlink(missing_ok=True)
        raise


def _progress(i: int, n: int) -> None:
    if sys.stderr.isatty() or i == n:
        print(f"\rretarget: {i}/{n} frames", end="\n" if i == n else "", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m nets.retarget", description="retarget a scan sequence onto a target")
    ap.add_argument("--source", required=True, type=Path, help="a folder of per-frame files, or an .npz with points")
    ap.add_argument("--target", required=True, type=Path, help="the T-pose target (mesh or point cloud file)")
    ap.add_argument("--out", required=True, type=Path, help="the result, an .npz with the SPEC 7 keys")
    ap.add_argument("--preset", default="compact")
    ap.add_argument("--weights", type=Path, default=None, help="a folder of skr/smrm/skin .safetensors")
    ap.add_argument("--fps", type=float, default=30.0)
    a = ap.parse_args(argv)
    try:
        t0 = time.time()
        if not (math.isfinite(a.fps) and 0 < a.fps <= 1000):
            raise InputError(f"--fps {a.fps}: give a frame rate between 0 and 1000")
        if not a.target.exists():
            raise InputError(f"target {a.target} does not exist")
        if a.target.is_dir():
            raise InputError(f"target {a.target} is a folder; give one mesh or point-cloud file")
        out = check_output(a.out, [a.source, a.target])
        scans = load_source(a.source)
        if len(scans) < 2:
            raise InputError(f"source {a.source} has {len(scans)} frame(s): a motion needs at least 2")
        V, faces = load_points_file(a.target)
        r = Retargeter(V, faces, a.weights, a.preset)
        retarget_to_file(r, scans, out, a.fps, _progress)
        print(f"wrote {a.out}: {len(scans)} frames, {len(V)} vertices in {time.time() - t0:.1f} s")
        return 0
    except (InputError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
