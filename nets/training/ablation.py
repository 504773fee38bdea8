"""The paper's SMRM ablations at `compact` scale: L_rot on/off (its Table 2) and the training
context length (its Table 3), scored on the same validation windows.

    ./ablate: python -m nets.train smrm --steps 1500 --out cache/runs/ablation_<name> [--w-rot 0 | --context N]
    python -m nets.ablation [--out docs/ablations.md]

Each run trains 1,500 steps (batch 32, lr 1e-4, seed 0) from scratch; the table gives the best
validation figures of each run (60-frame windows of validation motions on other validation bodies,
ground-truth source joints): MPJPE of the retargeted joints and the mean geodesic angle of the rotations.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from ..engine.bodies import cache_dir
from .train import _meta

RUNS = [("base", "L_rot on, context 30 (shipped setting)"), ("norot", "without L_rot"),
        ("ctx5", "context 5"), ("ctx15", "context 15"), ("ctx60", "context 60")]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.ablation", description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=cache_dir() / "runs")
    ap.add_argument("--out", type=Path, default=Path("docs/ablations.md"))
    a = ap.parse_args(argv)
    lines = ["## SMRM ablations (`compact`, 1,500 steps each)\n",
             "Command: `python -m nets.ablation` over runs of `python -m nets.train smrm --steps 1500 "
             "--out cache/runs/ablation_<name> [--w-rot 0 | --context N]`. Best validation of each run, "
             "60-frame windows, exact source joints; the identity-rotation baseline is 0.202 m.\n",
             "| run | best val MPJPE (m) | at step | rotation error there (rad) |", "|---|---:|---:|---:|"]
    for name, label in RUNS:
        f = a.runs / f"ablation_{name}" / "smrm_best.safetensors"
        if not f.exists():
            lines.append(f"| {label} | not run | | |")
            continue
        m = _meta(f)
        lines.append(f"| {label} | {float(m['val_mpjpe_m']):.4f} | {int(m['step'])} | "
                     f"{float(m['val_rot_geodesic_rad']):.3f} |")
    text = "\n".join(lines) + "\n"
    a.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
