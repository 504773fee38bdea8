"""How well SKR's canonical frame finds the body's heading, per frame kind, on the validation cases.

    python -m nets.evaluation.heading [--out docs/heading.md]

For every third scan of each case of ``nets.evaluation.tune.valset`` (read from 512 points as the runtime
reads them) and four T-pose samples of each case's target: the angle between the frame's X axis and the
body's true left-right axis (hips plus shoulders, from ``gt.npz``; modulo half a turn), and whether the
frame's sign puts the front on the side it puts a T-pose's front. The figures behind the choice of
``frame="band"`` (``nets/core/canonical.py``).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..core.canonical import canonical_frame
from ..core.ik import heading
from ..core.inputs import load_points_file, load_source, subsample, target_sample
from .tune import valset

KINDS = ("whole", "band")


def _axis_and_front(P, J, kind):
    """Clouds (B, N, 3) and their true joints (B, 22, 3) -> axis error (deg, B) and front agreement (B)."""
    _, _, cos, sin = canonical_frame(P.astype(np.float32), kind)
    a = np.arctan2(sin[:, 0], cos[:, 0]) - heading(J)             # from the true right -> left axis
    d = (a + np.pi / 2) % np.pi - np.pi / 2
    # the T-pose side: the frame's X axis points from the left of the body to its right
    return np.degrees(np.abs(d)), np.cos(a) < 0


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.heading", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/heading.md"))
    a = ap.parse_args(argv)
    res = {(k, w): ([], []) for k in KINDS for w in ("posed", "tpose")}
    for case in valset():
        src, g = load_source(case / "source"), np.load(case / "gt.npz")
        frames = range(0, len(src), 3)
        P = np.stack([subsample(src[f], 512, f) for f in frames])
        V, F = load_points_file(case / "target.ply")
        T = np.stack([target_sample(V, F, 512, seed=s) for s in range(4)])
        for k in KINDS:
            for w, clouds, J in (("posed", P, g["source_joints"][::3]), ("tpose", T, np.repeat(g["rest_joints"][None], 4, 0))):
                e, f = _axis_and_front(clouds, J, k)
                res[k, w][0].append(e)
                res[k, w][1].append(f)
    lines = ["## SKR's canonical heading on the validation cases: `python -m nets.evaluation.heading`\n",
             "Angle between the frame's X axis and the true left-right axis (degrees, modulo half a turn), and the "
             "fraction of clouds whose front lies on the side a T-pose's does; posed: every third scan of the "
             f"{len(valset())} validation cases, 512 points; T-pose: four samples of each case's target.\n",
             "| frame | clouds | mean | median | over 30 degrees | over 60 degrees | front on the T-pose side |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for (k, w), (e, f) in res.items():
        e, f = np.concatenate(e), np.concatenate(f)
        lines.append(f"| {k} | {w} ({len(e)}) | {e.mean():.1f} | {np.median(e):.1f} | {100 * (e > 30).mean():.1f} % | "
                     f"{100 * (e > 60).mean():.1f} % | {100 * f.mean():.1f} % |")
    text = "\n".join(lines) + "\n"
    print(text)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)


if __name__ == "__main__":
    main()
