"""How well the command's note on misread frames (``nets.core.checks.misread_frames``) tells the frames whose source
skeleton is wrong, on the validation, variety and test cases.

    python -m nets.evaluation.misread [--weights DIR] [--out docs/misread.md]

Each case is run as the runtime runs it (``Retargeter.run``); each frame's fit (``reading_fit``: the 95th
percentile of its scan's points' distances to the nearest bone of the source skeleton read on it, over the
skeleton's size) is divided by its sequence's median. A frame is *wrong* when its source joints are more than
:data:`WRONG` m off the truth on average. The bound :data:`nets.core.checks.MISFIT` was chosen on the validation
cases: above the largest ratio of their sequences without a wrong frame, and below most of the wrong frames'
ratios; the variety and test cases were not chosen on.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ..core.checks import MISFIT, frame_runs, misread_frames, reading_fit
from ..core.inputs import load_points_file, load_source
from ..engine.bodies import cache_dir
from ..runtime import Retargeter
from .tune import valset
from .variety import varietyset

WRONG = 0.10        # m: a frame whose source joints are further than this from the truth on average is wrong


def case_rows(case: Path, weights: Path | None) -> dict:
    V, F = load_points_file(case / "target.ply")
    scans = load_source(case / "source")
    with np.load(case / "gt.npz") as g:
        truth = g["source_joints"]
    S = Retargeter(V, F, weights).run(scans, vertices=False)["source_joints"]
    t0 = time.perf_counter()
    fits = np.array([reading_fit(p, j) for p, j in zip(scans, S)])
    seconds = time.perf_counter() - t0
    wrong = np.linalg.norm(S - truth, axis=-1).mean(1) > WRONG
    named = np.zeros(len(fits), bool)
    named[misread_frames(fits)] = True
    return {"name": case.name, "frames": len(fits), "wrong": int(wrong.sum()), "named": int(named.sum()),
            "wrong_frames": frame_runs(np.nonzero(wrong)[0], 8), "named_frames": frame_runs(np.nonzero(named)[0], 8),
            "named_wrong": int((named & wrong).sum()), "ratio": float((fits / np.median(fits)).max()),
            "seconds": seconds, "points": int(np.mean([len(p) for p in scans]))}


def table(title: str, rows: list) -> str:
    clean = [r["ratio"] for r in rows if not r["wrong"]]
    tot = {k: sum(r[k] for r in rows) for k in ("frames", "wrong", "named", "named_wrong")}
    out = [f"### {title}: {len(rows)} sequences, {tot['frames']} frames", "",
           f"Frames wrong: {tot['wrong']}; named by the note: {tot['named']}, of them wrong: {tot['named_wrong']}. "
           f"Largest ratio in a sequence without a wrong frame: {max(clean) if clean else float('nan'):.2f}. "
           f"The fit took {1e3 * sum(r['seconds'] for r in rows) / tot['frames']:.3f} ms a frame "
           f"(scans of {min(r['points'] for r in rows)} to {max(r['points'] for r in rows)} points).", "",
           "| sequence | frames | wrong | named | named and wrong | largest ratio | wrong frames | named frames |",
           "|---|---:|---:|---:|---:|---:|---|---|"]
    out += [f"| {r['name']} | {r['frames']} | {r['wrong']} | {r['named']} | {r['named_wrong']} | {r['ratio']:.2f} | "
            f"{r['wrong_frames']} | {r['named_frames']} |" for r in rows if r["wrong"] or r["named"]]
    out.append(f"| the {sum(1 for r in rows if not (r['wrong'] or r['named']))} others | "
               f"{sum(r['frames'] for r in rows if not (r['wrong'] or r['named']))} | 0 | 0 | 0 | "
               f"{max([r['ratio'] for r in rows if not (r['wrong'] or r['named'])] or [float('nan')]):.2f} | | |")
    return "\n".join(out) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.misread", description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("docs") / "misread.md")
    a = ap.parse_args(argv)
    sets = [("validation cases (`nets.evaluation.tune.valset`; the bound chosen on them)", valset()),
            ("motions unlike walking (`nets.evaluation.variety`; not chosen on)",
             sorted(p.parent for p in varietyset().glob("*/gt.npz"))),
            ("test cases (`cache/testset`; not chosen on)", sorted(p.parent for p in (cache_dir() / "testset").glob("*/gt.npz")))]
    text = ["## Misread frames: the command's note against the truth", "",
            f"Command: `python -m nets.evaluation.misread{' --weights ' + str(a.weights) if a.weights else ''}`. "
            f"A frame is named when its fit is more than {MISFIT:g} times its sequence's median "
            f"(`nets.core.checks.MISFIT`); wrong: its source joints more than {WRONG:g} m off the truth on average. "
            "Only the sequences with a wrong or a named frame are listed; frames from 0.", ""]
    for title, cases in sets:
        rows = [case_rows(c, a.weights) for c in cases]
        text.append(table(title, rows))
        print(text[-1], flush=True)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(text))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
