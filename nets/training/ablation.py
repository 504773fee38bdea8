"""The ablations at `compact` scale, from the runs' logs and best-weight metadata, written to a file.

    python -m nets.training.ablation [--out docs/ablations.md]

SMRM: the loss recipe (``--losses paired`` with the data engine's ground truth
vs ``--losses paper``, the paper's unsupervised cycle / adversarial / rotation /
smoothing recipe) and the context length (60 vs 30 frames, the paper's Table 3),
scored on the same validation windows (60 frames of validation clips on other
validation bodies, exact source joints; the analytic rule on the same windows is
given too). SKR: the point-anchored "votes" head vs the paper's global
regression head. Runs share the 2-core machine with other jobs, so they are
compared at equal wall-clock minutes (the best validation reached within the
budget of the shortest run) and at equal steps (the machine's load differed between runs: the context-30
run had the machine nearly to itself and ran about three times as many steps a minute), and each also at
its own end. The shipped SMRM is the context-60 run fine-tuned on windows read by SKR (``docs/tune.md``).
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

from ..engine.bodies import cache_dir
from .train import _meta

SMRM_RUNS = [("compact", "paired losses, context 60 (shipped recipe)"),
             ("abl_smrm_paper", "paper losses (cycle, adversarial, rotation, smoothing), context 60"),
             ("abl_smrm_ctx30", "paired losses, context 30")]
SKR_RUNS = [("compact", "votes head (shipped)"), ("abl_skr_global", "global regression head (the paper's)")]
# SKR fine-tuned from the weights shipped before (step 23,500), one change each; the first row is those
# weights validated without training (``train skr --steps 0 --init ...``)
SKR_FT_RUNS = [("skr_start", "the start: shipped weights, whole-cloud heading, not trained further", "skr"),
               ("skr_dense_A", "whole-cloud heading + dense vote loss 1.0 (stopped early)", "skr_best"),
               ("skr_dense_B", "whole-cloud heading + dense vote loss 0.3 (stopped early)", "skr_best"),
               ("skr_band", "shoulder-band heading", "skr_best"),
               ("skr_band_dense", "shoulder-band heading + dense vote loss 0.3", "skr_best")]


def _log(run: Path, stage: str) -> list[tuple[int, float, float]]:
    f = run / f"{stage}_log.csv"
    if not f.exists():
        return []
    rows, offset, last = [], 0.0, 0.0
    for r in csv.reader(open(f)):
        if not r or r[0] == "step":
            continue
        t = float(r[1])
        if t < last:          # a resumed segment: its clock restarts
            offset += last
        last = t
        rows.append((int(r[0]), offset + t, float(r[3])))
    return rows


def _best_within(rows, seconds):
    ok = [r for r in rows if r[1] <= seconds]
    return min(ok, key=lambda r: r[2]) if ok else None


def section(runs_dir: Path, stage: str, runs, what: str) -> list[str]:
    logs = {name: _log(runs_dir / name, stage) for name, _ in runs}
    budget = min((rows[-1][1] for rows in logs.values() if rows), default=0)
    steps = min((rows[-1][0] for rows in logs.values() if rows), default=0)
    lines = [f"| run | best val {what} within {budget / 60:.0f} min | at step | within {steps:,} steps | "
             "best val of the whole run | at step | minutes trained |", "|---|---:|---:|---:|---:|---:|---:|"]
    for name, label in runs:
        rows = logs[name]
        if not rows:
            lines.append(f"| {label} | not run | | | | | |")
            continue
        b, w = _best_within(rows, budget), min(rows, key=lambda r: r[2])
        k = min((r for r in rows if r[0] <= steps), key=lambda r: r[2])
        lines.append(f"| {label} | {b[2]:.4f} | {b[0]} | {k[2]:.4f} | {w[2]:.4f} | {w[0]} | {rows[-1][1] / 60:.0f} |")
    return lines


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.training.ablation", description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=cache_dir() / "runs")
    ap.add_argument("--out", type=Path, default=Path("docs/ablations.md"))
    a = ap.parse_args(argv)
    lines = ["## Ablations (`compact`)\n", __doc__.split("\n\n")[2].replace("\n", " ") + "\n",
             "Command: `python -m nets.training.ablation` over `cache/runs/*` (the training commands are in "
             "`nets/weights/compact/TRAINING.md`).\n", "### SMRM\n"]
    lines += section(a.runs, "smrm", SMRM_RUNS, "MPJPE (m)")
    extra = []
    for name, label in SMRM_RUNS:
        f = a.runs / name / "smrm_best.safetensors"
        if f.exists():
            m = _meta(f)
            extra.append(f"| {label} | {float(m['val_mpjpe_m']):.4f} | {float(m['val_rot_geodesic_rad']):.3f} | "
                         f"{float(m['val_analytic_mpjpe_m']):.4f} | {float(m['val_analytic_rot_rad']):.3f} |")
    lines += ["", "At each run's best weights (the same validation windows):\n",
              "| run | MPJPE (m) | rotation error (rad) | analytic rule: MPJPE (m) | analytic: rotation (rad) |",
              "|---|---:|---:|---:|---:|", *extra, "", "### SKR\n"]
    lines += section(a.runs, "skr", SKR_RUNS, "MPJPE (m)")
    lines += ["", "### SKR fine-tuning: canonical heading and dense vote supervision\n",
              "From the same weights, 1,536 arcsine-law pool bodies, point counts log-uniform in 384-2,048, one "
              "thread each, two runs side by side; at each run's best weights (mean of the 1,024- and 512-point "
              "validation errors, 1,024 being the preset's count), the same fresh validation scans (metres):\n",
              "| run | val MPJPE, 1,024 points | val MPJPE, 512 points | T-pose MPJPE | T-pose worst joint | "
              "at step | minutes trained |", "|---|---:|---:|---:|---:|---:|---:|"]
    for name, label, file in SKR_FT_RUNS:
        f = a.runs / name / f"{file}.safetensors"
        if not f.exists():
            lines.append(f"| {label} | not run | | | | | |")
            continue
        m, rows = _meta(f), _log(a.runs / name, "skr")
        lines.append(f"| {label} | {float(m['val_mpjpe_m']):.4f} | {float(m['val_512_mpjpe_m']):.4f} | "
                     f"{float(m['val_tpose_mpjpe_m']):.4f} | {float(m['val_tpose_worst_joint_m']):.4f} | "
                     f"{m['step']} | {rows[-1][1] / 60 if rows else 0:.0f} |")
    text = "\n".join(lines) + "\n"
    a.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
