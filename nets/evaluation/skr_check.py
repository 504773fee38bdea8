"""SKR alone on the validation cases: how far its source and rest joints are from the truth, for a weights folder.

    python -m nets.evaluation.skr_check [--weights DIR] [--out FILE]
    python -m nets.evaluation.skr_check --targets [--weights DIR] [--out FILE]

Runs the whole online retarget (``Retargeter.run``, the runtime's hypotheses and smoothing) on each case of
``nets.evaluation.tune.valset`` and reports the mean distance of the source joints it used and of the
target's rest joints to the truth: the figure used to decide whether a new SKR is worth shipping.
With ``--targets``, SKR on the validation targets only, for a grid of readings (points a sample x samples,
each also mirrored): the rest joints' mean and worst-joint error, to choose runtime.json's ``target_points``
and ``target_samples``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..core.inputs import load_points_file, load_source
from ..runtime import Retargeter
from ..runtime.retargeter import skeleton_of, target_clouds
from .tune import valset

TARGET_GRID = [(1024, 4), (1024, 8), (2048, 4), (2048, 8), (4096, 4)]


def target_grid(weights) -> str:
    """Rest-joint errors on the validation targets for each reading of TARGET_GRID."""
    errs = {g: [] for g in TARGET_GRID}
    for case in valset():
        V, F = load_points_file(case / "target.ply")
        gt = np.load(case / "gt.npz")["rest_joints"]
        r = Retargeter(V, F, weights)
        for g in TARGET_GRID:       # SKR alone (the T-pose refiner is fitted for one reading: nets.training.rest_refiner)
            e = np.linalg.norm(skeleton_of(r.skr, target_clouds(V, F, *g)) - gt, axis=-1)
            errs[g].append((e.mean(), e.max()))
    lines = [f"## SKR on the validation targets: `python -m nets.evaluation.skr_check --targets"
             f"{' --weights ' + str(weights) if weights else ''}`\n",
             "Each reading: that many surface samples of the T-pose target, each also mirrored, the joints averaged; "
             f"means over the {len(valset())} validation targets (m).\n",
             "| points x samples | rest joints: mean | rest joints: worst joint | worst joint, worst target |",
             "|---|---:|---:|---:|"]
    for (n, k), v in errs.items():
        v = np.array(v)
        lines.append(f"| {n} x {k} | {v[:, 0].mean():.4f} | {v[:, 1].mean():.4f} | {v[:, 1].max():.4f} |")
    return "\n".join(lines) + "\n"


def source_table(weights) -> str:
    """Source- and rest-joint errors of the whole online retarget on each validation case."""
    rows = []
    for case in valset():
        V, F = load_points_file(case / "target.ply")
        r = Retargeter(V, F, weights)
        g = np.load(case / "gt.npz")
        out = r.run(load_source(case / "source"), vertices=False)
        rows.append((case.name, float(np.linalg.norm(out["source_joints"] - g["source_joints"], axis=-1).mean()),
                     float(np.linalg.norm(r.rest_joints - g["rest_joints"], axis=-1).mean())))
    lines = [f"## SKR on the validation cases: `python -m nets.evaluation.skr_check"
             f"{' --weights ' + str(weights) if weights else ''}`\n",
             "| case | source joints (m) | rest joints (m) |", "|---|---:|---:|"]
    lines += [f"| {n} | {s:.4f} | {t:.4f} |" for n, s, t in rows]
    lines.append(f"| **mean** | **{np.mean([r[1] for r in rows]):.4f}** | **{np.mean([r[2] for r in rows]):.4f}** |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.skr_check", description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--targets", action="store_true", help="the grid of target readings (rest joints only)")
    a = ap.parse_args(argv)
    text = target_grid(a.weights) if a.targets else source_table(a.weights)
    print(text)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text)


if __name__ == "__main__":
    main()
