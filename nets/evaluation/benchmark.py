"""Inference speed on this machine, the runtime before and after the one-path rewrite, written to a file.

    python -m nets.evaluation.benchmark [--frames 200] [--out docs/benchmark.md] [--before COMMIT]

Rows: the numpy runtime as it was at ``--before`` (run from a git worktree of
that commit, its own benchmark command and weights) and the current one
(``nets.runtime``, shipped weights). Per frame on a 13,718-vertex target and
2048-point scans: SKR, one SMRM step, FK + LBS, the whole online step; then
end to end through ``python -m nets.retarget`` on a 600-frame source with the
output written (start-up excluded by subtracting a 2-frame run), a whole
sequence in one ``Retargeter.run`` call, and the start-up (import + target
setup, with a check that torch is never imported).
"""
from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent.parent
DEMO = ROOT / "nets" / "data" / "demo"
BEFORE = "18438de"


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


def bench_current(frames: int, weights: Path | None, hypotheses: int = 4) -> dict:
    from ..core.inputs import load_points_file
    from ..core.kinematics import forward_kinematics, linear_blend_skinning
    from ..runtime import Retargeter
    V, F = load_points_file(DEMO / "target.ply")
    t0 = time.perf_counter()
    r = Retargeter(V, F, weights, hypotheses=hypotheses)
    setup = time.perf_counter() - t0
    scans = scans_2048(max(frames, 600))
    from ..core.inputs import subsample
    pts = subsample(scans[0], r.scan_points)[None]
    t_skr = _timeit(lambda: r._choose(r._hypotheses(pts)), frames)
    src = r.skr(pts)
    r._retarget(src)
    h = np.array([r.rest_joints[0, 2]], np.float32)
    t_smrm = _timeit(lambda: r.smrm(src[None], src, h, r.rest_joints[None], r.state), frames)
    q = np.tile(np.array([1, 0, 0, 0], np.float32), (1, 22, 1))
    root = r.rest_joints[:1, 0].copy()

    def fk_lbs(weights):
        J, G = forward_kinematics(q, root, r.rest_joints)
        linear_blend_skinning(r.vertices, weights, G, J, r.rest_joints)
    t_lbs = _timeit(lambda: fk_lbs(r.weights), frames)
    t_sparse = _timeit(lambda: fk_lbs(r.sparse), frames)
    r.reset()
    it = iter(range(10 ** 9))
    t_step = _timeit(lambda: r.step(scans[next(it) % len(scans)]), frames)
    t0 = time.perf_counter()
    r.run(scans[:600])
    t_run = time.perf_counter() - t0
    return {"skr": t_skr, "smrm": t_smrm, "fk_lbs": t_lbs, "fk_lbs_sparse": t_sparse, "step": t_step,
            "run_fps": 600 / t_run,
            "setup_s": setup, "n_points": r.n_points}


def bench_before(commit: str, frames: int, work: Path) -> dict | None:
    """The old numpy runtime's figures from its own benchmark command in a worktree of ``commit``."""
    wt = work / "before"
    if subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), commit],
                      capture_output=True).returncode != 0:
        return None
    try:
        out = wt / "bench.md"
        subprocess.run([sys.executable, "-m", "nets.benchmark", "--runtime", "numpy", "--frames", str(frames),
                        "--out", str(out)], cwd=wt, capture_output=True, check=True)
        row = next(l for l in out.read_text().splitlines() if l.startswith("| compact"))
        c = [x.strip().replace(",", "") for x in row.strip("|").split("|")]
        res = {"skr": float(c[2]), "smrm": float(c[3]), "fk_lbs": float(c[4]), "step": float(c[5])}
        res["e2e_fps"] = end_to_end([sys.executable, "-m", "nets.retarget", "--runtime", "numpy"], wt, work / "b")
        return res
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True)


def end_to_end(cmd: list[str], cwd: Path, work: Path) -> float:
    """Frames/s of the command on 600 frames, with its start-up (timed on 2 frames) subtracted."""
    work.mkdir(parents=True, exist_ok=True)
    scans = np.stack(scans_2048(600, seed=1))
    times = {}
    for n in (2, 600):
        src = work / f"src{n}.npz"
        np.savez(src, points=scans[:n])
        t0 = time.perf_counter()
        subprocess.run(cmd + ["--source", str(src), "--target", str(DEMO / "target.ply"), "--out",
                              str(work / f"out{n}.npz")], cwd=cwd, capture_output=True, check=True)
        times[n] = time.perf_counter() - t0
    return 598 / (times[600] - times[2])


def startup() -> tuple[float, bool]:
    code = ("import time, sys; t=time.perf_counter(); from nets.runtime import Retargeter; "
            "from nets.core.inputs import load_points_file; V,F=load_points_file('nets/data/demo/target.ply'); "
            "Retargeter(V,F); print(time.perf_counter()-t, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    return float(out[0]), out[1] == "True"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.benchmark", description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--before", default=BEFORE, help="the commit whose runtime is the 'before' row ('' to skip)")
    ap.add_argument("--out", type=Path, default=Path("docs/benchmark.md"))
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        before = bench_before(a.before, a.frames, work) if a.before else None
        now = bench_current(a.frames, a.weights)
        now["e2e_fps"] = end_to_end([sys.executable, "-m", "nets.retarget"] +
                                    (["--weights", str(a.weights)] if a.weights else []), ROOT, work / "n")
        fast = bench_current(a.frames, a.weights, hypotheses=1)
        fast["e2e_fps"] = end_to_end([sys.executable, "-m", "nets.retarget", "--hypotheses", "1"] +
                                     (["--weights", str(a.weights)] if a.weights else []), ROOT, work / "f")
    t_start, torch_loaded = startup()
    rows = []
    for label, r in ((f"before (numpy runtime at {a.before})", before),
                     ("now (nets.runtime, 4 SKR hypotheses: the default)", now),
                     ("now (nets.runtime, 1 SKR hypothesis: `--hypotheses 1`)", fast)):
        if r is None:
            continue
        rows.append(f"| {label} | {r['skr']:.2f} | {r['smrm']:.2f} | {r['fk_lbs']:.2f} | {r['step']:.2f} | "
                    f"{1000 / r['step']:.0f} | {r['e2e_fps']:.0f} | {r.get('run_fps', float('nan')):.0f} |")
    threads = {k: os.environ.get(k, "-") for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    text = "\n".join([
        "## Inference speed (numpy runtime, preset `compact`)\n",
        f"Command: `python -m nets.evaluation.benchmark`; {platform.machine()}, {os.cpu_count()} cores, numpy "
        f"{np.__version__}, threads {threads}; target 13,718 vertices, scans of 2048 points (SKR reads "
        f"{now['n_points']}); per-frame figures are medians over {a.frames} frames; end to end = "
        "`python -m nets.retarget` on 600 frames with the output written, start-up subtracted (a 2-frame run); "
        "whole sequence = one `Retargeter.run` call on 600 frames (SKR batched).\n",
        "| runtime | SKR ms (all hypotheses) | SMRM step ms | FK + LBS ms | whole online step ms | online frames/s | "
        "end to end frames/s | whole sequence frames/s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|", *rows, "",
        f"FK + LBS with the 4 kept influences gathered per vertex instead of the dense (V, 22) product of the "
        f"pruned weights: {now['fk_lbs_sparse']:.2f} ms (dense: {now['fk_lbs']:.2f} ms), so the runtime uses the dense "
        "product.\n",
        f"Start-up (import `nets.runtime`, load the weights, read the target, SKR + SKIN on it): {t_start:.2f} s; "
        f"torch imported: {'yes' if torch_loaded else 'no'}.\n"])
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(text)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
