"""Peak memory of the headless command on long sequences: ``python -m nets.evaluation.memory``.

Builds an ``.npz`` source of F frames from the bundled demo's 40 scans
(``nets/data/demo/source``, 1024 points each), played forwards then backwards
over and over (a plain repetition would make the body jump 1.3 m back to the
start, which the command rightly refuses), runs ``python -m nets.retarget`` on
it with the bundled target (13,718 vertices) in a subprocess, and reads the
subprocess's peak resident memory (``ru_maxrss`` from ``os.wait4``). Writes
``docs/memory.md``. The output files (1.6 GB at 10,000 frames) go to a
temporary folder and are deleted.

Then a large target (``--large``: the bundled one subdivided twice by trimesh, 219,368 vertices, as a
photogrammetry scan may be) on the demo's 40 scans, with this checkout and, with ``--before COMMIT``, with
a git worktree of that commit: the target's set-up (SKIN over every vertex, the T-pose samples) is what
such a target costs.
"""
from __future__ import annotations

import argparse
import contextlib
import datetime
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "nets" / "data" / "demo"


def demo_scans() -> np.ndarray:
    from ..core.inputs import load_source
    return np.stack(load_source(DEMO / "source"))                 # (40, 1024, 3)


def long_source(path: Path, frames: int, scans: np.ndarray) -> Path:
    """An .npz with ``points`` (frames, N, 3): the scans forwards, backwards, forwards, ..."""
    n = len(scans)
    order = np.resize(np.r_[np.arange(n), np.arange(n - 2, 0, -1)], frames)
    np.savez(path, points=scans[order])
    return path


def peak_rss(cmd: list[str], cwd: Path = ROOT) -> tuple[int, float, float, str]:
    """(exit code, peak resident memory in MiB, wall seconds, stderr tail) of one subprocess."""
    t0 = time.time()
    with tempfile.TemporaryFile() as err:
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, cwd=cwd)
        _, status, usage = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
        err.seek(0)
        tail = err.read().decode(errors="replace").strip().splitlines()[-1:]
    return p.returncode, usage.ru_maxrss / 1024, time.time() - t0, (tail[0] if tail else "")


def measure(frames: list[int], weights: Path | None, work: Path) -> list[dict]:
    scans = demo_scans()
    rows = []
    for F in frames:
        src = long_source(work / f"source_{F}.npz", F, scans)
        out = work / f"out_{F}.npz"
        cmd = [sys.executable, "-m", "nets.retarget", "--source", str(src), "--target", str(DEMO / "target.ply"),
               "--out", str(out)] + (["--weights", str(weights)] if weights else [])
        rc, mib, wall, tail = peak_rss(cmd)
        if rc != 0:
            raise SystemExit(f"the command failed on {F} frames (exit {rc}): {tail}")
        rows.append({"frames": F, "peak_mib": mib, "wall_s": wall, "source_mib": src.stat().st_size / 2**20,
                     "out_mib": out.stat().st_size / 2**20})
        print(f"{F} frames: peak {mib:.0f} MiB, {wall:.1f} s, output {rows[-1]['out_mib']:.0f} MiB", flush=True)
        out.unlink()
        src.unlink()
    return rows


def large_target(path: Path, times: int = 2) -> tuple[Path, int]:
    """The bundled target subdivided ``times`` times (4 ** times as many faces) as a PLY; its vertex count."""
    import trimesh
    from ..core.inputs import load_points_file
    V, F = load_points_file(DEMO / "target.ply")
    m = trimesh.Trimesh(V, F, process=False)
    for _ in range(times):
        m = m.subdivide()
    m.export(path)
    return path, len(m.vertices)


def measure_large(weights: Path | None, work: Path, before: str | None) -> list[dict]:
    """The demo's 40 scans onto the large target, with this checkout and with a worktree of ``before``."""
    from .benchmark import _worktree
    target, nv = large_target(work / "large_target.ply")
    src = long_source(work / "source_large.npz", 40, demo_scans())
    rows = []
    for label, commit in [("this checkout", None)] + ([(f"before ({before})", before)] if before else []):
        with (_worktree(commit, work / "before") if commit else contextlib.nullcontext(ROOT)) as root:
            if root is None:
                raise SystemExit(f"cannot make a git worktree of {commit}")
            out = work / "out_large.npz"
            cmd = [sys.executable, "-m", "nets.retarget", "--source", str(src), "--target", str(target),
                   "--out", str(out)] + (["--weights", str(weights)] if weights else [])
            rc, mib, wall, tail = peak_rss(cmd, cwd=root)
            if rc != 0:
                raise SystemExit(f"the command failed on the large target at {label} (exit {rc}): {tail}")
            rows.append({"label": label, "vertices": nv, "peak_mib": mib, "wall_s": wall,
                         "out_mib": out.stat().st_size / 2**20})
            print(f"large target, {label}: peak {mib:.0f} MiB, {wall:.1f} s", flush=True)
            out.unlink()
    return rows


def write(rows: list[dict], path: Path, weights: Path | None, argv: list[str], large: list[dict] = ()) -> None:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    lines = [
        "# Peak memory of the headless command on long sequences",
        "",
        f"Written by `python -m nets.evaluation.memory{' ' + ' '.join(argv) if argv else ''}` on "
        f"{datetime.date.today().isoformat()} ({platform.machine()}, {cores} cores, Python "
        f"{platform.python_version()}, numpy {np.__version__}).",
        "",
        "Each row runs, in a subprocess,",
        "",
        "    python -m nets.retarget --source SOURCE.npz --target nets/data/demo/target.ply --out OUT.npz"
        + (f" --weights {weights}" if weights else ""),
        "",
        "with SOURCE.npz the bundled demo's 40 scans of 1024 points played forwards and backwards up to F frames,",
        "and reports the subprocess's peak resident memory (`ru_maxrss` from `os.wait4`). The target has 13,718",
        "vertices, so the output holds F x 13,718 x 3 float32 vertices (165 KB a frame). The memory depends on",
        "the networks' sizes (the `compact` preset), not on the weights' values. Wall times depend on what else",
        "the machine runs: indicative only.",
        "",
        "| frames | peak memory (MiB) | wall time (s) | source file (MiB) | output file (MiB) |",
        "|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| {r['frames']:,} | {r['peak_mib']:.0f} | {r['wall_s']:.1f} | {r['source_mib']:.0f} | "
                     f"{r['out_mib']:.0f} |")
    lines += [
        "",
        "What the command keeps in memory: one chunk of 256 frames (their scans, joints and posed vertices,",
        "the vertices posed and written 64 frames at a time), the target and the networks. The source is read twice",
        "from disk in chunks (once to check every frame, once to retarget) and never held whole; the",
        "per-frame joints, rotations, roots and source joints are spooled to anonymous temporary files and",
        "copied into the archive at the end. What still grows with F: a 10-number summary of each frame",
        "kept for the checks (80 bytes a frame) and, for a folder source, the list of file names.",
        "",
    ]
    if large:
        lines += [
            "## A large target",
            "",
            f"The bundled target subdivided twice by trimesh ({large[0]['vertices']:,} vertices, as a photogrammetry",
            "scan may be), the demo's 40 scans, the same command; the output holds 40 frames of its vertices.",
            "",
            "| runtime | peak memory (MiB) | wall time (s) | output file (MiB) |",
            "|---|---:|---:|---:|",
        ]
        lines += [f"| {r['label']} | {r['peak_mib']:.0f} | {r['wall_s']:.1f} | {r['out_mib']:.0f} |" for r in large]
        lines.append("")
    path.write_text("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.memory", description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[40, 3000, 10000])
    ap.add_argument("--weights", type=Path, default=None, help="a folder of skr/smrm/skin .safetensors "
                    "(the memory does not depend on their values)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "memory.md")
    ap.add_argument("--work", type=Path, default=None, help="where the temporary source and output files go")
    ap.add_argument("--no-large", dest="large", action="store_false",
                    help="leave out the large target (219,368 vertices)")
    ap.add_argument("--before", default=None, metavar="COMMIT",
                    help="also run the large target with a git worktree of this commit")
    a = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="memory_", dir=a.work))
    try:
        rows = measure(a.frames, a.weights, work)
        large = measure_large(a.weights, work, a.before) if a.large else []
    finally:
        shutil.rmtree(work, ignore_errors=True)
    write(rows, a.out, a.weights, sys.argv[1:] if argv is None else list(argv), large)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
