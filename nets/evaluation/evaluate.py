"""The paper's evaluation (its Table 4 layout) on the project's test set.

    python -m nets.evaluate [--testset cache/testset] [--preset compact] [--out docs/eval_compact.md]

For every case it runs the headless retarget command (``nets.retarget``, the
same code path as the Blender operator) on the case's PLY scans and target,
scores the output against ``gt.npz`` (SPEC 8), and adds two reference rows on
the same cases: "ground-truth skeleton + our SKIN" (isolates skinning) and
"our SKR + SMRM + ground-truth weights" (isolates the skeleton path).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from ..engine.bodies import cache_dir
from ..models.kinematics import forward_kinematics, linear_blend_skinning
from .metrics import COLUMNS, score
from ..retarget import Retargeter, load_points_file, main as retarget_main

PAPER_TABLE4 = {"MPJPE": 0.178, "PA-MPJPE": 0.056, "Acc": 0.016, "PA-Acc": 0.008, "MPVD": 0.145,
                "PA-MPVD": 0.058, "MDEL": 0.001}
GROUPS = {"adult": "adult test bodies", "child_elderly": "child and elderly bodies"}


def lbs(V, W, rest, q, root):
    J, G = forward_kinematics(torch.as_tensor(q), torch.as_tensor(root), torch.as_tensor(rest))
    return linear_blend_skinning(torch.as_tensor(V), torch.as_tensor(W), G, J, torch.as_tensor(rest)).numpy()


def evaluate_case(case: Path, preset: str, weights, out_dir: Path) -> dict[str, dict]:
    out = out_dir / f"{case.name}.npz"
    args = ["--source", str(case / "source"), "--target", str(case / "target.ply"), "--out", str(out),
            "--preset", preset] + (["--weights", str(weights)] if weights else [])
    t0 = time.time()
    if retarget_main(args) != 0:
        raise RuntimeError(f"retarget failed on {case}")
    wall = time.time() - t0
    p, g = np.load(out), np.load(case / "gt.npz")
    rows = {"ours": score(p["joints"], g["joints"], p["vertices"], g["vertices"])}
    V, _ = load_points_file(case / "target.ply")
    # ground-truth skeleton + our SKIN
    r = Retargeter(V, None, weights, preset)
    with torch.no_grad():
        W_pred = r.skin(torch.from_numpy(V)[None], torch.from_numpy(g["rest_joints"])[None])[0].numpy()
    v_gt_skel = lbs(V, W_pred, g["rest_joints"], g["rotations"], g["root"])
    rows["gt skeleton + our SKIN"] = score(g["joints"], g["joints"], v_gt_skel, g["vertices"])
    # our SKR + SMRM + ground-truth weights
    v_gt_w = lbs(V, g["weights"], p["rest_joints"], p["rotations"], p["root"])
    rows["our SKR + SMRM + gt weights"] = score(p["joints"], g["joints"], v_gt_w, g["vertices"])
    rows["_frames"], rows["_wall_s"] = len(p["joints"]), wall
    return rows


def table(results: dict[str, dict], cases: list[dict]) -> str:
    lines = []
    for group, title in GROUPS.items():
        names = [c["name"] for c in cases if c["group"] == group and c["name"] in results]
        if not names:
            continue
        lines += [f"\n### {title} ({len(names)} cases: {', '.join(names)})\n",
                  "| method | " + " | ".join(COLUMNS) + " |", "|---|" + "---:|" * len(COLUMNS)]
        for row in ("ours", "gt skeleton + our SKIN", "our SKR + SMRM + gt weights"):
            mean = {c: float(np.nanmean([results[n][row][c] for n in names])) for c in COLUMNS}
            lines.append(f"| {row} | " + " | ".join(f"{mean[c]:.4f}" for c in COLUMNS) + " |")
        lines.append("| paper Table 4 (SMPL + Mixamo, other data) | " +
                     " | ".join(f"{PAPER_TABLE4[c]:.3f}" for c in COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluate", description=__doc__.splitlines()[0])
    ap.add_argument("--testset", type=Path, default=None)
    ap.add_argument("--preset", default="compact")
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    testset = a.testset or cache_dir() / "testset"
    if not (testset / "cases.json").exists():
        raise SystemExit(f"no test set at {testset}: run `python -m nets.dataset test` first")
    cases = json.loads((testset / "cases.json").read_text())
    work = cache_dir() / "eval" / a.preset
    work.mkdir(parents=True, exist_ok=True)
    results = {c["name"]: evaluate_case(testset / c["name"], a.preset, a.weights, work) for c in cases}
    frames = sum(r["_frames"] for r in results.values())
    wall = sum(r["_wall_s"] for r in results.values())
    text = (f"## Evaluation, preset `{a.preset}`\n\nMetres, SPEC section 8, means over cases; "
            f"{len(cases)} cases, {frames} frames; retarget command wall time {wall:.1f} s in all "
            f"(file reading included). Command: `python -m nets.evaluate --preset {a.preset}`. The paper's row is its "
            "own Table 4 (SMPL bodies, Mixamo motions): different data, for reference only.\n" + table(results, cases))
    out = a.out or Path("docs") / f"eval_{a.preset}.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    (work / "results.json").write_text(json.dumps(results, indent=1))
    print(text)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
