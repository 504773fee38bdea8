"""SKR alone on the validation cases: how far its source and rest joints are from the truth, for a weights folder.

    python -m nets.evaluation.skr_check [--weights DIR] [--out FILE]
    python -m nets.evaluation.skr_check --targets [--weights DIR] [--out FILE]
    python -m nets.evaluation.skr_check --scans SKR.safetensors [SKR.safetensors ...] [--out FILE]

Runs the whole online retarget (``Retargeter.run``, the runtime's hypotheses and smoothing) on each case of
``nets.evaluation.tune.valset`` and reports the mean distance of the source joints it used and of the
target's rest joints to the truth: the figure used to decide whether a new SKR is worth shipping.
With ``--targets``, SKR on the validation targets only, for a grid of readings (points a sample x samples,
each also mirrored): the rest joints' mean and worst-joint error, to choose runtime.json's ``target_points``
and ``target_samples``. With ``--scans``, each SKR weight file alone (the numpy runtime's forward pass, one
reading a scan) on fresh scans of the validation split's bodies and clips as SKR's training draws them
(``nets.engine.pool.Pool.skr_batch``, 512 points, the same scans for every file): upright, and with the legs
bent more (``bend``), and turned over (``tilt``: a cartwheel's or a handstand's body), to compare fine-tunes
and their averages before the refiners are fitted for one.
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


SCAN_BATCHES, SCAN_BATCH, SCAN_POINTS, SCAN_SEED = 6, 64, 512, 4321


def scan_table(files: list) -> str:
    """Mean joint error of each SKR weight file on the validation split's fresh scans: upright, legs bent and
    turned over."""
    import torch
    from ..engine.dataset import concat_motions, motions
    from ..engine.pool import BEND_MAX, Pool, build_pool
    from ..runtime.networks import SKR
    from ..runtime.weights import Params, read_safetensors
    import json
    val = Pool(build_pool(16, 1000), concat_motions(motions("val")))
    g = torch.Generator().manual_seed(SCAN_SEED)
    sets = {"upright": [val.skr_batch(SCAN_BATCH, SCAN_POINTS, g) for _ in range(SCAN_BATCHES)],
            "legs bent": [val.skr_batch(SCAN_BATCH, SCAN_POINTS, g, tpose=0.0, bend=1.0) for _ in range(SCAN_BATCHES)]}
    # drawn after the two kinds above, which stay the scans of the earlier records
    sets["turned over"] = [val.skr_batch(SCAN_BATCH, SCAN_POINTS, g, tpose=0.0, tilt=1.0) for _ in range(SCAN_BATCHES)]
    lines = [f"## SKR alone on fresh validation scans: `python -m nets.evaluation.skr_check --scans "
             f"{' '.join(map(str, files))}`\n",
             f"{SCAN_BATCHES} x {SCAN_BATCH} scans of {SCAN_POINTS} points of each kind, drawn as SKR's training draws them "
             "(`Pool.skr_batch`) from the validation split's 16 bodies and clips (seed "
             f"{SCAN_SEED}); *legs bent*: every scan posed, its knees bent 0 to {BEND_MAX:g} degrees more; *turned over*: "
             "every scan posed, the whole body turned 0 to 180 degrees about a horizontal axis (`tilt`). One reading a "
             "scan (no mirror image, no refiner); mean joint distance (m).\n",
             "| SKR weights | upright | legs bent | turned over |", "|---|---:|---:|---:|"]
    for f in files:
        tensors, meta = read_safetensors(f)
        skr = SKR(Params(tensors), json.loads(meta["config"]))
        err = {k: float(np.mean([np.linalg.norm(skr(p.numpy()) - j.numpy(), axis=-1).mean() for p, j in v]))
               for k, v in sets.items()}
        lines.append(f"| `{f}` | {err['upright']:.5f} | {err['legs bent']:.5f} | {err['turned over']:.5f} |")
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
    ap.add_argument("--scans", type=Path, nargs="+", default=None, help="SKR weight files, each alone on fresh "
                    "validation scans (upright and legs bent)")
    a = ap.parse_args(argv)
    text = scan_table(a.scans) if a.scans else target_grid(a.weights) if a.targets else source_table(a.weights)
    print(text)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text)


if __name__ == "__main__":
    main()
