"""Inference speed on this machine, the runtime before and after the one-path rewrite, written to a file.

    python -m nets.evaluation.benchmark [--frames 200] [--out docs/benchmark.md] [--before COMMIT] [--since COMMIT]

Rows: the numpy runtime as it was at ``--before`` (run from a git worktree of that commit, its own
benchmark command and weights), this runtime at ``--since`` (a worktree of that commit, before the latest
speed work, its runtime with its own shipped weights and settings timed by this file's first row), then the current one (``nets.runtime``, shipped weights) with the shipped
settings under one and two BLAS threads, with one SKR reading a scan, and with the settings before (1024
points x 4 readings); each row in a fresh process (BLAS threads are fixed when numpy loads). Per frame on
a 13,718-vertex target and 2048-point scans: SKR, one SMRM step, FK + LBS, the whole online step and where
its time goes; then end to end through ``python -m nets.retarget`` on a 600-frame source with the output
written (start-up excluded by subtracting a 2-frame run), a whole sequence in one ``Retargeter.run`` call,
three forms of skinning, and the start-up (import + target setup, with a check that torch is never imported).
"""
from __future__ import annotations

import argparse
import contextlib
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..runtime.retargeter import FOLLOW_BLOCK

ROOT = Path(__file__).resolve().parent.parent.parent
DEMO = ROOT / "nets" / "data" / "demo"
BEFORE = "18438de"
SINCE = "a69ba69"      # the runtime before SKR and the point refiners read their batches in cache-sized parts
SINCE_WHAT = " (before SKR and the point refiners read a batch a few clouds or frames at a time)"


def _timeit(fn, n):
    fn()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1000 * float(np.median(ts))


def scans_2048(n: int, seed: int = 0) -> list[np.ndarray]:
    """n scans of 2048 points: the bundled demo's 40 frames (1024 points each) played forth and back (no
    jump), each doubled with noise."""
    from ..core.inputs import load_source
    base = load_source(DEMO / "source")
    order = list(range(len(base))) + list(range(len(base) - 2, 0, -1))
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        s = base[order[i % len(order)]]
        out.append(np.concatenate([s, s + rng.normal(0, 0.002, s.shape).astype(np.float32)])[rng.permutation(2048)])
    return out


def _dense_product_lbs(V, W, G, J, rest):
    """LBS the way the runtime did it before the basis: the dense (V, 22) weights times the per-joint affine
    maps (F, 22, 12), then each vertex's own map applied to it (kept here only to measure it against)."""
    A = G
    b = J - (A @ rest[None, :, :, None])[..., 0]
    M = W @ np.concatenate([A.reshape(*A.shape[:2], 9), b], -1)               # (F, V, 12)
    out = M[..., 9:]
    for c in range(3):
        out = out + M[..., c:9:3] * V[None, :, c:c + 1]
    return out


def _basis_lbs(rows, G, J, rest):
    """LBS the way the runtime did it before skinning by joint: the (V, 88) basis w_vj (x, y, z, 1) times the
    stacked per-joint maps (F, 88, 3) (kept here only to measure it against)."""
    from ..core.kinematics import skinning_transforms
    return rows @ skinning_transforms(G, J, rest)


def bench_current(frames: int, weights: Path | None, hypotheses: int | None = None,
                  scan_points: int | None = None, follow: int | None = None) -> dict:
    """Per-frame figures of the runtime in this process: SKR (all hypotheses), one SMRM step (features and
    GRUs), FK + LBS, the whole online ``step`` and where its time goes; a whole sequence in one ``run``."""
    import functools
    from ..core.inputs import load_points_file, subsample
    from ..runtime.point_refine import POINT_SEED
    from ..core import kinematics as K
    from ..runtime import Retargeter
    from ..runtime import retargeter as rt
    V, F = load_points_file(DEMO / "target.ply")
    t0 = time.perf_counter()
    r = Retargeter(V, F, weights, hypotheses=hypotheses, scan_points=scan_points, follow=follow)
    setup = time.perf_counter() - t0
    scans = scans_2048(max(frames, 600))
    pts = subsample(scans[0], r.scan_points)[None]
    if r.follow:            # past the first choice: the following readings
        r.chosen = r.skr(pts)[0]
        t_skr = _timeit(lambda: r._follow([pts[0]]), frames)
    else:
        t_skr = _timeit(lambda: r._choose(r._hypotheses(pts)), frames)
    src = r.skr(pts)
    low = float(scans[0][:, 2].min())                 # the scan's floor, kept as _scan_joints keeps it
    r.floors = [low]                                   # (for the root rule)
    r.scan_floors = [low] if r.floor_contact is not None else []      # (for the floor contact)
    r.point_clouds = [subsample(scans[0], r.point_refiner.points, POINT_SEED)] if r.point_refiner is not None else []
    r.head_scans = [scans[0]] if getattr(r, "head", None) is not None else []   # (for the head's turn; an earlier
                                                                                 # commit's worktree has none)
    r._retarget(src)
    h = np.array([r.rest_joints[0, 2]], np.float32)
    t_smrm = _timeit(lambda: r.smrm(src[None], src, h, r.rest_joints[None], r.state), frames)
    q = np.tile(np.array([1, 0, 0, 0], np.float32), (1, 22, 1))
    root = r.rest_joints[None, 0].copy()          # (1, 3): the pelvis at rest

    def fk_lbs(how):
        J, G = K.forward_kinematics(q, root, r.rest_joints)
        how(G, J)
    t_lbs = _timeit(lambda: fk_lbs(lambda G, J: r.basis.blend(G, J, r.rest_joints)), frames)
    sparse = K.sparse_weights(r.weights)
    t_sparse = _timeit(lambda: fk_lbs(lambda G, J: K.linear_blend_skinning(r.vertices, sparse, G, J, r.rest_joints)),
                       frames)
    t_dense = _timeit(lambda: fk_lbs(lambda G, J: _dense_product_lbs(r.vertices, r.weights, G, J, r.rest_joints)),
                      frames)
    Vh = np.concatenate([r.vertices, np.ones((len(r.vertices), 1), np.float32)], 1)
    rows = np.ascontiguousarray((r.weights[:, :, None] * Vh[:, None, :]).reshape(len(Vh), -1), np.float32)
    t_basis = _timeit(lambda: fk_lbs(lambda G, J: _basis_lbs(rows, G, J, r.rest_joints)), frames)
    # 16 frames at once (a whole sequence's chunk): skinning by joint against the (V, 88) basis
    q16, root16 = np.repeat(q, 16, 0), np.repeat(root, 16, 0)
    J16, G16 = K.forward_kinematics(q16, root16, r.rest_joints)
    t_chunk = _timeit(lambda: r.basis.blend(G16, J16, r.rest_joints), max(frames // 4, 10)) / 16
    t_chunk_basis = _timeit(lambda: _basis_lbs(rows, G16, J16, r.rest_joints), max(frames // 4, 10)) / 16
    # the online step, and its parts timed inside it
    parts: dict = {}

    def timed(obj, name, label):
        f = getattr(obj, name)

        @functools.wraps(f)
        def g(*a, **k):
            t = time.perf_counter()
            out = f(*a, **k)
            parts[label] = parts.get(label, 0.0) + time.perf_counter() - t
            return out
        return g
    r.reset()
    it = iter(range(10 ** 9))
    t_step = _timeit(lambda: r.step(scans[next(it) % len(scans)]), frames)
    saved = (rt.forward_kinematics, rt.subsample, r.smrm, getattr(rt, "head_axis", None))
    r._hypotheses, r._follow, r.smrm = (timed(r, "_hypotheses", "SKR"), timed(r, "_follow", "SKR"),
                                        timed(r, "smrm", "SMRM"))
    r.pose_vertices = timed(r, "pose_vertices", "LBS")
    r._refined_after = timed(r, "_refined_after", "source refiner")
    r._point_refined = timed(r, "_point_refined", "point refiner")
    r.settled = timed(r, "settled", "swing after the rotation smoother")
    rt.forward_kinematics = timed(rt, "forward_kinematics", "FK")
    rt.subsample = timed(rt, "subsample", "subsample")
    if saved[3] is not None:
        rt.head_axis = timed(rt, "head_axis", "the head's turn (its axis read on the scan)")
    r.reset()
    try:
        t0 = time.perf_counter()
        for i in range(frames):
            r.step(scans[i % len(scans)])
        total = time.perf_counter() - t0
    finally:                          # the module's functions as they were, whatever happened
        rt.forward_kinematics, rt.subsample, r.smrm = saved[:3]
        if saved[3] is not None:
            rt.head_axis = saved[3]
    del r._hypotheses, r._follow, r.pose_vertices, r._refined_after, r._point_refined, r.settled   # the methods again
    parts = {k: 1000 * v / frames for k, v in parts.items()}
    parts["the rest (checks, smoothing, choice, root rule, floor contact, results)"] = 1000 * total / frames - sum(parts.values())
    blocks = []                       # (frames asked, frames settled) of each block of following frames
    if hasattr(r, "_follow_block"):   # (a worktree of an earlier commit may not read in blocks)
        block = r._follow_block
        r._follow_block = lambda P, out: blocks.append((len(P), block(P, out))) or blocks[-1][1]
    t0 = time.perf_counter()
    r.run(scans[:600])
    t_run = time.perf_counter() - t0
    return {"skr": t_skr, "smrm": t_smrm, "fk_lbs": t_lbs, "fk_lbs_sparse": t_sparse, "fk_lbs_dense": t_dense,
            "fk_lbs_basis": t_basis, "lbs_chunk": t_chunk, "lbs_chunk_basis": t_chunk_basis,
            "step": t_step, "run_fps": 600 / t_run, "parts": parts, "setup_s": setup, "scan_points": r.scan_points,
            "hypotheses": r.hypotheses, "follow": r.follow, "workers": rt.WORKERS,
            "blocks": len(blocks), "blocks_cut": sum(n < T for T, n in blocks)}


GIT = ["git", "-C", str(ROOT), "worktree"]


@contextlib.contextmanager
def _worktree(commit: str, path: Path):
    """A detached git worktree of ``commit`` at ``path`` for the block (None if it cannot be made), removed after."""
    if subprocess.run(GIT + ["add", "--detach", str(path), commit], capture_output=True).returncode != 0:
        yield None
        return
    try:
        yield path
    finally:
        subprocess.run(GIT + ["remove", "--force", str(path)], capture_output=True)


def bench_before(commit: str, frames: int, work: Path) -> dict | None:
    """The old numpy runtime's figures from its own benchmark command in a worktree of ``commit``."""
    with _worktree(commit, work / "before") as wt:
        if wt is None:
            return None
        out = wt / "bench.md"
        subprocess.run([sys.executable, "-m", "nets.benchmark", "--runtime", "numpy", "--frames", str(frames),
                        "--out", str(out)], cwd=wt, capture_output=True, check=True)
        row = next(l for l in out.read_text().splitlines() if l.startswith("| compact"))
        c = [x.strip().replace(",", "") for x in row.strip("|").split("|")]
        res = {"skr": float(c[2]), "smrm": float(c[3]), "fk_lbs": float(c[4]), "step": float(c[5])}
        res["e2e_fps"] = end_to_end([sys.executable, "-m", "nets.retarget", "--runtime", "numpy"], wt, work / "b")
        return res


def end_to_end(cmd: list[str], cwd: Path, work: Path, env: dict | None = None) -> float:
    """Frames/s of the command on 600 frames, with its start-up (timed on 2 frames) subtracted."""
    work.mkdir(parents=True, exist_ok=True)
    scans = np.stack(scans_2048(600, seed=1))
    times = {}
    for n in (2, 600):
        src = work / f"src{n}.npz"
        np.savez(src, points=scans[:n])
        t0 = time.perf_counter()
        subprocess.run(cmd + ["--source", str(src), "--target", str(DEMO / "target.ply"), "--out",
                              str(work / f"out{n}.npz")], cwd=cwd, capture_output=True, check=True,
                       env={**os.environ, **(env or {})})
        times[n] = time.perf_counter() - t0
    return 598 / (times[600] - times[2])


def startup() -> tuple[float, bool]:
    code = ("import time, sys; t=time.perf_counter(); from nets.runtime import Retargeter; "
            "from nets.core.inputs import load_points_file; V,F=load_points_file('nets/data/demo/target.ply'); "
            "Retargeter(V,F); print(time.perf_counter()-t, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    return float(out[0]), out[1] == "True"


INTERLEAVED = [("shipped settings (runtime.json)", {}), ("every scan read 4 ways (`--follow 0`)", {"follow": 0}),
               ("one reading a scan from the first (`--hypotheses 1`)", {"hypotheses": 1}),
               ("shipped settings without the root's height from floor contact (`floor_contact` 0)", {"floor_contact": 0}),
               ("shipped settings without the swing after the rotation smoother (`swing_after` 0)", {"_swing_after": 0.0})]
# (a key with a leading underscore is runtime.json's, set on the Retargeter after it is built)


def end_to_end_since(commit: str, reps: int = 5) -> list[str]:
    """End to end through ``python -m nets.retarget`` (:func:`end_to_end`, BLAS one thread) by the code of
    ``commit`` (a git worktree, its own weights) and by this checkout's, in turn, ``reps`` times each: the
    table's lines (none if the worktree cannot be made)."""
    env = {v: "1" for v in THREAD_VARS}
    with tempfile.TemporaryDirectory() as tmp, _worktree(commit, Path(tmp) / "since") as wt:
        if wt is None:
            return []
        fps = {commit: [], "now": []}
        for _ in range(reps):
            for name, root in ((commit, wt), ("now", ROOT)):
                fps[name].append(end_to_end([sys.executable, "-m", "nets.retarget"], root, Path(tmp) / name, env))
    lines = [f"End to end (`python -m nets.retarget` on 600 frames, the output written, start-up subtracted; BLAS one "
             f"thread) by the code of {commit}{SINCE_WHAT if commit == SINCE else ''} and by this checkout's, in "
             f"turn, {reps} times each:\n",
             "| code | end to end frames/s (median) | slowest - fastest |", "|---|---:|---:|"]
    for name, out in fps.items():
        lines.append(f"| {name} | {np.median(out):.0f} | {min(out):.0f} - {max(out):.0f} |")
    return lines


def interleaved(frames: int, weights: Path | None, out: Path, since: str | None = SINCE) -> str:
    """The online step of each INTERLEAVED setting in one process, stepped in turn frame by frame (one step of
    each, then the next frame), so that the machine's drift over the run (this shared 2-core machine's speed
    wanders by tens of percent between runs) falls on every setting alike; medians and quartiles of the
    per-step times; then a whole sequence under each of BATCH_FORMS in turn (:func:`whole_forms`) and, with
    ``since``, the command end to end by that commit's code and this one's in turn (:func:`end_to_end_since`);
    written to ``out``."""
    from ..core.inputs import load_points_file
    from ..runtime import Retargeter
    V, F = load_points_file(DEMO / "target.ply")
    rs = []
    for _, kw in INTERLEAVED:
        r = Retargeter(V, F, weights, **{k: v for k, v in kw.items() if not k.startswith("_")})
        for k, v in kw.items():
            if k.startswith("_"):
                setattr(r, k[1:], v)
        rs.append(r)
    scans = scans_2048(frames + 20)
    times = [[] for _ in rs]
    for i, s in enumerate(scans):
        for r, ts in zip(rs, times):
            t = time.perf_counter()
            r.step(s)
            if i >= 20:                  # past the first choice and the lag smoother's start
                ts.append(1000 * (time.perf_counter() - t))
    lines = ["## The online step, settings stepped in turn in one process\n",
             f"Command: `python -m nets.evaluation.benchmark --interleaved` (BLAS threads: "
             f"{os.environ.get('OPENBLAS_NUM_THREADS', 'default')}); {platform.machine()}, {os.cpu_count()} cores; "
             f"the demo target (13,718 vertices), scans of 2048 points; {frames} frames after 20 of warm-up, each "
             "frame stepped once by each setting in turn.\n",
             "| setting | SKR reading | median step ms | quartiles ms | online frames/s (median) |",
             "|---|---|---:|---:|---:|"]
    for (label, _), r, ts in zip(INTERLEAVED, rs, times):
        q1, med, q3 = np.percentile(ts, [25, 50, 75])
        lines.append(f"| {label} | {_reading({'scan_points': r.scan_points, 'hypotheses': r.hypotheses, 'follow': r.follow})}"
                     f" | {med:.2f} | {q1:.2f} - {q3:.2f} | {1000 / med:.0f} |")
    lines += ["", *whole_forms(rs[0], scans_2048(600))]
    if since:
        lines += ["", *end_to_end_since(since)]
    text = "\n".join(lines) + "\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return text


# how a whole sequence's batches go through SKR and the point refiners: (label, SKR's points a pass, the point
# refiner's frames a pass); the second is the runtime as it was at a69ba69, each batch in one pass
BATCH_FORMS = [("a few clouds (SKR) or frames (point refiners) a pass, the runtime's", None, None),
               ("each batch in one pass, as at a69ba69 (but for the point refiners' pooled bias)", 10 ** 9, 64)]


def whole_forms(r, scans: list, reps: int = 6) -> list[str]:
    """A whole sequence (``Retargeter.run`` on ``scans``) under each of BATCH_FORMS in turn, ``reps`` times each,
    in this process (the machine's wander falls on both alike): the table's lines."""
    from ..runtime import networks, point_refine
    from ..runtime.retargeter import WORKERS
    shipped = networks.SUB_POINTS, point_refine.CHUNK
    fps = [[] for _ in BATCH_FORMS]
    try:
        r.run(scans[:60])
        for _ in range(reps):
            for (_, sub, chunk), out in zip(BATCH_FORMS, fps):
                networks.SUB_POINTS, point_refine.CHUNK = sub or shipped[0], chunk or shipped[1]
                t = time.perf_counter()
                r.run(scans)
                out.append(len(scans) / (time.perf_counter() - t))
    finally:
        networks.SUB_POINTS, point_refine.CHUNK = shipped
    lines = [f"A whole sequence ({len(scans)} frames, one `Retargeter.run` call, {WORKERS} worker threads) with the "
             f"batches through SKR and the point refiners in either form, in turn, {reps} times each:\n",
             "| batches | whole sequence frames/s (median) | slowest - fastest |", "|---|---:|---:|"]
    for (label, _, _), out in zip(BATCH_FORMS, fps):
        lines.append(f"| {label} | {np.median(out):.0f} | {min(out):.0f} - {max(out):.0f} |")
    return lines


THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def child(config: dict, frames: int, weights: Path | None, root: Path = ROOT) -> dict:
    """bench_current in a fresh process with the BLAS threads of ``config`` (they must be set before numpy
    loads); ``root``: the checkout whose code runs (a worktree of another commit)."""
    import json
    env = {**os.environ, **{v: str(config["blas"]) for v in THREAD_VARS}}
    args = [sys.executable, "-m", "nets.evaluation.benchmark", "--child", "--frames", str(frames)]
    for k in ("hypotheses", "scan_points"):
        if config.get(k):
            args += [f"--{k.replace('_', '-')}", str(config[k])]
    if "follow" in config:
        args += ["--follow", str(config["follow"])]
    if weights:
        args += ["--weights", str(weights)]
    out = subprocess.run(args, cwd=root, env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def bench_since(commit: str, frames: int, work: Path) -> dict | None:
    """This benchmark's first row (shipped settings, BLAS 1 thread) run by the runtime of ``commit`` (a git
    worktree; its own shipped weights; this file's harness, copied in, times it), and its end-to-end figure."""
    with _worktree(commit, work / "since") as wt:
        if wt is None:
            return None
        shutil.copyfile(Path(__file__), wt / "nets" / "evaluation" / "benchmark.py")
        res = child({"blas": 1}, frames, None, root=wt)
        res["e2e_fps"] = end_to_end([sys.executable, "-m", "nets.retarget"], wt, work / "s",
                                    {v: "1" for v in THREAD_VARS})
        return res


def _reading(r: dict) -> str:
    return f"{r['scan_points']} x {r['hypotheses']}" + (f", then {r['scan_points']} x {r['follow']} following"
                                                          if r["follow"] else "")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.benchmark", description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--before", default=BEFORE, help="the commit whose runtime is the 'before' row ('' to skip)")
    ap.add_argument("--since", default=SINCE, help="a commit of this runtime whose first row is shown too ('' to skip)")
    ap.add_argument("--out", type=Path, default=Path("docs/benchmark.md"))
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--hypotheses", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--scan-points", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--follow", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--interleaved", action="store_true",
                    help="only the comparisons made in turn (on a machine whose speed drifts): the online step of "
                         "some settings stepped in turn in this process, a whole sequence with the batches in either "
                         "form, and the command end to end by --since's code and this one's; written to "
                         "docs/benchmark_interleaved.md")
    a = ap.parse_args(argv)
    if a.interleaved:
        out = a.out if a.out != Path("docs/benchmark.md") else Path("docs/benchmark_interleaved.md")
        print(interleaved(max(a.frames, 100), a.weights, out, a.since or None))
        print(f"wrote {out}")
        return
    if a.child:
        import json
        from ..core.blas import one_blas_thread
        with one_blas_thread():      # the parts timed as the runtime's calls run them: BLAS at one thread
            print(json.dumps(bench_current(a.frames, a.weights, a.hypotheses, a.scan_points, a.follow)))
        return
    configs = [("now, shipped settings (runtime.json), BLAS 1 thread: the command's", {"blas": 1}),
               ("now, shipped settings, BLAS 2 threads when numpy loads (as inside Blender; the runtime sets one while "
                "it works, nets.core.blas)", {"blas": 2}),
               ("now, every scan read 4 ways (`--follow 0`), BLAS 1 thread",
                {"blas": 1, "hypotheses": 4, "follow": 0}),
               ("now, every scan read 4 ways from 1024 points (an earlier setting), BLAS 1 thread",
                {"blas": 1, "hypotheses": 4, "scan_points": 1024, "follow": 0}),
               ("now, one reading a scan from the first (`--hypotheses 1`), BLAS 1 thread",
                {"blas": 1, "hypotheses": 1})]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        before = bench_before(a.before, a.frames, work) if a.before else None
        since = bench_since(a.since, a.frames, work) if a.since else None
        for i, (label, cfg) in enumerate(configs):
            res = child(cfg, a.frames, a.weights)
            cmd = [sys.executable, "-m", "nets.retarget"] + (["--weights", str(a.weights)] if a.weights else [])
            cmd += [f"--{k.replace('_', '-')}={cfg[k]}" for k in ("hypotheses", "scan_points") if k in cfg]
            cmd += [f"--follow={cfg['follow']}"] if "follow" in cfg else []
            env = {v: str(cfg["blas"]) for v in THREAD_VARS}
            res["e2e_fps"] = end_to_end(cmd, ROOT, work / f"c{i}", env)
            results.append((label, res))
    t_start, torch_loaded = startup()
    now = results[0][1]
    rows = []
    if before:
        rows.append(f"| before (numpy runtime at {a.before}, its own weights and settings) | {before['skr']:.2f} | {before['smrm']:.2f} | "
                    f"{before['fk_lbs']:.2f} | {before['step']:.2f} | {1000 / before['step']:.0f} | "
                    f"{before['e2e_fps']:.0f} | nan |")
    if since:
        rows.append(f"| this runtime at {a.since}{SINCE_WHAT if a.since == SINCE else ''}, shipped "
                    f"settings, BLAS 1 thread: {_reading(since)} | {since['skr']:.2f} | {since['smrm']:.2f} | "
                    f"{since['fk_lbs']:.2f} | {since['step']:.2f} | {1000 / since['step']:.0f} | "
                    f"{since['e2e_fps']:.0f} | {since['run_fps']:.0f} |")
    for label, r in results:
        rows.append(f"| {label}: {_reading(r)} | {r['skr']:.2f} | {r['smrm']:.2f} | "
                    f"{r['fk_lbs']:.2f} | {r['step']:.2f} | {1000 / r['step']:.0f} | {r['e2e_fps']:.0f} | "
                    f"{r['run_fps']:.0f} |")
    breakdown = []
    for label, r in (results[0], results[2]):     # the shipped settings, and every scan read 4 ways
        parts = r["parts"]
        total = sum(parts.values())
        breakdown += [f"Where the online step's time goes ({label}: {_reading(r)}; "
                      f"{total:.2f} ms a frame, timed inside `step`):\n", "| part | ms | share |", "|---|---:|---:|",
                      *[f"| {k} | {v:.2f} | {100 * v / total:.0f} % |"
                        for k, v in sorted(parts.items(), key=lambda x: -x[1])], ""]
    text = "\n".join([
        "## Inference speed (numpy runtime, preset `compact`)\n",
        f"Command: `python -m nets.evaluation.benchmark` (`make benchmark`); {platform.machine()}, {os.cpu_count()} "
        f"cores, numpy {np.__version__}; target 13,718 vertices, scans of 2048 points; SKR reads each scan from the "
        "points x hypotheses of the row; each row in a fresh process with the BLAS threads given; per-frame figures "
        f"are medians over {a.frames} frames; end to end = `python -m nets.retarget` on 600 frames with the output "
        "written, start-up subtracted (a 2-frame run); whole sequence = one `Retargeter.run` call on 600 frames "
        f"(frames batched through SKR and skinning, {now['workers']} worker threads).\n",
        "| runtime | SKR ms a scan (all its readings) | SMRM step ms | FK + LBS ms | whole online step ms | online frames/s | "
        "end to end frames/s | whole sequence frames/s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|", *rows, "", *breakdown,
        f"Skinning forms, FK + LBS of one frame (first row's process): by joint, vertex-last, one (12, 22) x (22, V) "
        f"product and four multiply-adds over (V,) rows (the runtime's): {now['fk_lbs']:.2f} ms; the (V, 88) basis "
        f"w_vj (x, y, z, 1) times the stacked maps, a (V, 88) x (88, 3) product (the runtime's before): "
        f"{now['fk_lbs_basis']:.2f} ms; the 4 kept influences of each vertex gathered and blended: "
        f"{now['fk_lbs_sparse']:.2f} ms; the dense (V, 22) weights times the joints' maps, then each vertex's map "
        f"applied: {now['fk_lbs_dense']:.2f} ms. LBS a frame in chunks of 16 frames (a whole sequence): by joint "
        f"{now['lbs_chunk']:.2f} ms, the (V, 88) basis {now['lbs_chunk_basis']:.2f} ms.\n",
        f"Whole sequence, shipped settings (first row's process): the following frames read in {now['blocks']} "
        f"blocks of up to {FOLLOW_BLOCK} frames, {now['blocks_cut']} of them ended early by a wrong guess of a "
        "frame's turn (that frame then starts the next block).\n",
        f"Start-up (import `nets.runtime`, load the weights, read the target, SKR + SKIN on it): {t_start:.2f} s; "
        f"torch imported: {'yes' if torch_loaded else 'no'}.\n"])
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(text)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
