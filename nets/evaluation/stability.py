"""Online stability over a long sequence: no drift in root height or bone orientation, written to a file.

    python -m nets.evaluation.stability [--frames 10000] [--out docs/stability.md]

The bundled demo's 40 scans are played forth and back (78-frame cycles, no
jump) for ``--frames`` frames through ``Retargeter.step``-equivalent chunks
(the GRU state carried all the way). The input repeats, so a stable online
model repeats its output: each cycle is compared with the second one (the
first holds the start-up of the filters and the source-height estimate). The
scans are first cut to the points SKR reads (``scan_points``): the runtime
subsamples each frame with its frame number as the seed, which would give each
cycle other points of the same scan.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ..core import quat
from ..core.inputs import load_points_file, load_source, subsample
from ..runtime import Retargeter

DEMO = Path(__file__).resolve().parent.parent / "data" / "demo"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.stability", description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("docs/stability.md"))
    a = ap.parse_args(argv)
    V, F = load_points_file(DEMO / "target.ply")
    r = Retargeter(V, F, a.weights)
    base = [subsample(s, r.scan_points, i) for i, s in enumerate(load_source(DEMO / "source"))]
    order = list(range(len(base))) + list(range(len(base) - 2, 0, -1))
    cyc = len(order)
    r.reset()
    t0 = time.time()
    q, root = [], []
    for s in range(0, a.frames, 500):
        res = r.push([base[order[i % cyc]] for i in range(s, min(a.frames, s + 500))])
        q.append(res["rotations"])
        root.append(res["root"])
    res = r.finish(vertices=False)
    q.append(res["rotations"])
    root.append(res["root"])
    wall = time.time() - t0
    q, root = np.concatenate(q), np.concatenate(root)
    n = a.frames // cyc
    ref_q, ref_z = q[cyc:2 * cyc], root[cyc:2 * cyc, 2]
    rows = []
    for c in sorted({2, 3, n // 4, n // 2, 3 * n // 4, n - 1}):
        if c < 2 or c >= n:
            continue
        sl = slice(c * cyc, (c + 1) * cyc)
        rows.append((c, c * cyc, float(np.abs(root[sl, 2] - ref_z).max()),
                     float(quat.angle_between(q[sl], ref_q).mean()), float(quat.angle_between(q[sl], ref_q).max())))
    lines = ["## Online stability over a long sequence\n",
             f"Command: `python -m nets.evaluation.stability --frames {a.frames}`: the bundled demo played forth and "
             f"back ({cyc}-frame cycles) for {a.frames} frames, the online state carried throughout "
             f"({wall:.0f} s). Each cycle against the second one (same input, so a stable model gives the same "
             "output): the largest root-height difference, and the mean and largest rotation difference over "
             "the 22 joints and the cycle's frames.\n",
             "| cycle | first frame | root height, max diff (m) | rotation, mean diff (rad) | rotation, max diff (rad) |",
             "|---:|---:|---:|---:|---:|"]
    lines += [f"| {c} | {f} | {dz:.5f} | {m:.5f} | {mx:.4f} |" for c, f, dz, m, mx in rows]
    lines.append(f"\nRoot height over all frames: mean {root[:, 2].mean():.4f} m, min {root[:, 2].min():.4f}, "
                 f"max {root[:, 2].max():.4f}; over the second cycle: min {ref_z.min():.4f}, max {ref_z.max():.4f}.\n")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines))
    print("\n".join(lines))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
