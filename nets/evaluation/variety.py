"""Motions unlike walking: a probe of the runtime's rules on jumps, dance, sport, crouching and lying down.

The validation cases are walks (subjects 03 and 08) and the test set walks, runs and boxes (07, 09, 17), while a
user brings any motion. The root rule, the floor contact, the heading and the smoothers were chosen on those
walks; this builds cases of other motions and scores them as ``make eval`` does, with its baselines, so that a
rule that fails on a jump or a cartwheel shows.

The clips are the training subjects' (no other motions are held out in ``shared/mocap``), so SKR and SMRM have
seen these motions, on other bodies and other scans: the figures are not held-out accuracy and are not used to
choose weights or settings. The bodies are drawn as the validation corners are (the arcsine law, outside the
held-out test boxes), with their own seed::

    python -m nets.evaluation.variety [--out docs/eval_variety.md]

It builds ``cache/varietyset`` once (about 20 s a case) and then runs ``nets.evaluation.evaluate --testset``
on it.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
from pathlib import Path

import numpy as np

from ..engine.bodies import cache_dir, get_bodies
from ..engine.dataset import build_test_case, splits
from ..engine.pool import sample_phenotypes

FRAMES = 150
# (clip, frames into the clip at 30 fps, what happens there); every clip is in the training split
CLIPS = [
    ("16_01", 0, "jump"),
    ("16_03", 0, "high jump"),
    ("01_01", 0, "forward jumps, turn around"),
    ("05_06", 0, "dance: cartwheel-like start, pirouettes"),
    ("05_02", 60, "dance: expressive arms, pirouette"),
    ("06_13", 300, "basketball: low, fast dribble"),
    ("02_06", 100, "bend over, scoop up, rise"),
    ("02_05", 100, "punch, strike"),
    ("01_08", 450, "rock back, lower self to the ground"),
    ("29_22", 300, "chicken imitation"),
    ("29_25", 300, "monkey imitation"),
]
BODY_SEED = 2030


def varietyset(out: Path | None = None) -> Path:
    """Build the cases (once) and their ``cases.json``; returns the folder."""
    out = out or cache_dir() / "varietyset"
    train = set(splits()["train"])
    bodies = get_bodies(sample_phenotypes(2 * len(CLIPS), np.random.default_rng(BODY_SEED), corners=True))
    cases = []
    for i, (clip, offset, what) in enumerate(CLIPS):
        if clip not in train:
            raise ValueError(f"{clip} is not a training clip: the variety cases must not use held-out clips")
        name = f"variety_{i}_{clip}"
        made = json.loads((out / name / "case.json").read_text()) if (out / name / "case.json").exists() else {}
        want = {"clip": clip, "source": bodies[2 * i].name, "target": bodies[2 * i + 1].name, "offset": offset}
        if not (out / name / "gt.npz").exists() or {k: made.get(k, 0 if k == "offset" else None) for k in want} != want:
            # built again (from an empty folder) when CLIPS or the bodies' seed changed: the name holds the clip alone
            shutil.rmtree(out / name, ignore_errors=True)
            build_test_case(out / name, clip, bodies[2 * i], bodies[2 * i + 1], FRAMES,
                            np.random.default_rng(400 + i), offset=offset)
        cases.append({"name": name, "group": "variety", "clip": clip, "offset": offset, "motion": what})
    # written whole under another name, then renamed: two evaluations started together (candidate weights side
    # by side) must not read each other's half-written list
    tmp = out / f"cases.json.{os.getpid()}"
    tmp.write_text(json.dumps(cases, indent=1) + "\n")
    os.replace(tmp, out / "cases.json")
    return out


def per_case(results: dict, cases: list[dict]) -> str:
    """Each case's MPJPE and Acc for ours beside the two baselines, its SKR source joints and floor error: the
    means of the evaluation's table hide which motion fails."""
    from .evaluate import ROWS
    still, analytic, ours = ROWS[0], ROWS[1], ROWS[2]
    lines = ["| case | motion | MPJPE ours | analytic | still | Acc ours | analytic | still | "
             "source joints MPJPE | floor error |", "|---|---|" + "---:|" * 8]
    for c in cases:
        r = results[c["name"]]
        row = lambda m: " | ".join(f"{r['rows'][k][m]:.4f}" for k in (ours, analytic, still))
        lines.append(f"| {c['name']} | {c['motion']} | {row('MPJPE')} | {row('Acc')} | "
                     f"{r['budget']['source joints (SKR, then the refiners): MPJPE (m)']:.4f} | "
                     f"{r['budget']['floor error, ours (m)']:.4f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.variety", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs") / "eval_variety.md")
    ap.add_argument("--weights", type=Path, default=None)
    a = ap.parse_args(argv)
    from .evaluate import main as evaluate
    folder = varietyset()
    try:                                    # the command line in the file, short where it can be
        folder = folder.relative_to(Path.cwd())
    except ValueError:
        pass
    results = evaluate(["--testset", str(folder), "--out", str(a.out)] +
                       (["--weights", str(a.weights)] if a.weights else []))
    cases = json.loads((folder / "cases.json").read_text())
    with open(a.out, "a") as f:
        f.write(f"\n### Case by case (`python -m nets.evaluation.variety`)\n\n" + per_case(results, cases))
    print(f"wrote the cases to {a.out}")


if __name__ == "__main__":
    main()
