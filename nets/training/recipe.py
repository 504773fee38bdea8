"""Every stage from scratch, in about 2 hours of this 2-core CPU: a complete weights folder the runtime reads.

    python -m nets.training.recipe [--dest cache/scratch/weights] [--work cache/scratch] [--scale 1.0]

The shipped weights took far longer (``nets/weights/compact/TRAINING.md`` lists every fine-tune and its
minutes); this is the same pipeline cut to fit the 2-hour budget, in three phases:

1. side by side, one thread each: SKR (one core) | SKIN, then SMRM on exact source joints (the other);
2. the refiners for that SKR, in the order the runtime reads them: the T-pose refiner, the source refiner
   (the per-frame network only, not the shipped one joined with a temporal one), the two point refiners,
   each on fewer fresh sequences than the shipped ones;
3. SMRM fine-tuned on fresh windows read as the runtime hands them to it (two readers side by side).

The runtime's settings (``runtime.json``) are the shipped ones, copied: they were chosen on the validation
cases, not trained. Each stage's command, log (``<work>/logs``) and minutes are recorded in
``<work>/recipe.json`` and ``<work>/recipe.md``; a stage that finished is not run again (delete its line in
``recipe.json``, or pass ``--force``, to run it again; a stage whose command changed runs again, and so does
everything after a stage that runs). ``--scale`` multiplies the budgets (the training minutes, the refiners'
bodies, sequences and steps, the windows read): a run at ``--scale 0.02`` checks the whole chain in a few minutes.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

from ..engine.bodies import cache_dir
from .train import WEIGHTS_DIR

NETS = ("skr", "skin", "smrm")


def _n(x: float, scale: float, low: int = 1) -> str:
    return str(max(low, int(round(x * scale))))


def _m(minutes: float, scale: float) -> str:
    return f"{max(0.1, minutes * scale):.2f}"


def phases(work: Path, dest: Path, scale: float) -> list[list[list[tuple[str, list[str]]]]]:
    """The recipe: phases run one after another; each phase's lanes side by side; a lane's stages in order.
    A stage is (name, argv after ``python -m``)."""
    R = work / "runs"
    tr = ["nets.training.train"]
    common = ["--steps", "200000", "--threads", "1", "--no-resume"]
    skr = tr + ["skr", "--minutes", _m(58, scale), "--lr", "1e-3", "--val-every", "500", *common,
                "--bodies", "1536", "--corners", "--partial", "0.05", "--scan-noise", "0.002", "--frame", "band",
                "--points-range", "384", "2048", "--bend", "0.3", "--out", str(R / "skr")]
    skin = tr + ["skin", "--minutes", _m(8, scale), "--lr", "1e-3", "--val-every", "500", *common,
                 "--out", str(R / "skin")]
    smrm = tr + ["smrm", "--minutes", _m(49, scale), "--lr", "1e-3", "--val-every", "500", "--context", "60",
                 *common, "--latency", "5", "--w-acc", "60", "--w-geodesic", "4", "--out", str(R / "smrm")]
    W = str(dest)
    refiners = [
        ("assemble", ["nets.training.recipe", "--assemble", "--work", str(work), "--dest", W]),
        ("rest_refiner", ["nets.training.rest_refiner", "--weights", W, "--bodies", _n(800, scale, 16), "--write",
                          "--out", str(work / "rest_refiner.md")]),
        ("source_refiner", ["nets.training.source_refiner", "--weights", W, "--sequences", _n(420, scale, 10),
                            "--bent", _n(140, scale, 4), "--jobs", "2", "--write", "--data",
                            str(work / "source_readings.npz"), "--out", str(work / "source_refiner.md")]),
        ("point_refiner", ["nets.training.point_refiner", "--weights", W, "--sequences", _n(200, scale, 8),
                           "--bent", _n(50, scale, 2), "--jobs", "2", "--steps", _n(3000, scale, 20), "--write",
                           "--data", str(work / "point_readings.npz"), "--out", str(work / "point_refiner.md")]),
        ("point_refiner_2", ["nets.training.point_refiner", "--weights", W, "--stage", "2",
                             "--sequences", _n(200, scale, 8), "--bent", _n(50, scale, 2), "--jobs", "2",
                             "--steps", _n(3000, scale, 20), "--write", "--data",
                             str(work / "point_readings_2.npz"), "--out", str(work / "point_refiner_2.md")]),
    ]

    def windows(seed):
        return (f"windows_{seed}", ["nets.training.skr_windows", "--runtime", W, "--as-smrm-reads",
                                    "--windows", _n(150, scale, 4), "--bent", _n(50, scale, 2), "--margin", "10",
                                    "--seed", str(seed), "--context", "60", "--out", str(work / f"windows_{seed}.npz")])
    ft = [("windows_merge", ["nets.training.skr_windows", "--merge", str(work / "windows_90.npz"),
                             str(work / "windows_100.npz"), "--out", str(work / "windows.npz")]),
          ("smrm_ft", tr + ["smrm", "--minutes", _m(14, scale), "--lr", "3e-4", "--val-every", "250",
                            "--context", "60", "--steps", "100000", "--threads", "2", "--no-resume",
                            "--skr-windows", str(work / "windows.npz"), "--init", str(R / "smrm_first.safetensors"),
                            "--joint-filter", "1", "0", "--latency", "5", "--w-acc", "60", "--w-geodesic", "4",
                            "--rotation-smoother", "3", "1.5", "--out", str(R / "smrm_ft")]),
          ("finish", ["nets.training.recipe", "--assemble", "--final", "--work", str(work), "--dest", W])]
    return [[[("skr", skr)], [("skin", skin), ("smrm", smrm)]],
            [refiners],
            [[windows(90)], [windows(100)]],
            [ft]]


def _best(run: Path, name: str) -> Path:
    f = run / f"{name}_best.safetensors"
    return f if f.exists() else run / f"{name}.safetensors"


def assemble(work: Path, dest: Path, final: bool) -> None:
    """Phase 2's start: the three networks' best weights and the shipped runtime.json into ``dest`` (refiners
    fitted for other weights removed). ``final``: the fine-tuned SMRM in place of the first."""
    R = work / "runs"
    dest.mkdir(parents=True, exist_ok=True)
    # refiners fitted for the weights there before go first: a failed copy then leaves no refiner that the
    # runtime would refuse (it checks which SKR each was fitted for)
    if not final:
        for stale in ("rest_refiner.npz", "source_refiner.npz", "point_refiner.npz", "point_refiner_2.npz"):
            (dest / stale).unlink(missing_ok=True)
    if final:
        shutil.copy(_best(R / "smrm_ft", "smrm"), dest / "smrm.safetensors")
        print(f"{dest / 'smrm.safetensors'}: the fine-tuned SMRM")
        return
    for name in NETS:
        shutil.copy(_best(R / name, name), dest / f"{name}.safetensors")
    shutil.copy(_best(R / "smrm", "smrm"), R / "smrm_first.safetensors")       # phase 3 fine-tunes it
    shutil.copy(WEIGHTS_DIR / "compact" / "runtime.json", dest / "runtime.json")
    print(f"{dest}: {', '.join(NETS)} and the shipped runtime.json")


class Recorder:
    """``recipe.json``: per stage its command, start, minutes and exit status (written whole, then renamed)."""

    def __init__(self, path: Path, force: bool, order: list[list[str]]):
        """``order``: the stages' names, phase by phase (what follows a stage that runs again)."""
        self.path, self.lock, self.order = path, threading.Lock(), order
        self.stages = {} if force or not path.exists() else json.loads(path.read_text())["stages"]
        self.t0 = time.time()
        self._write()

    def done(self, name: str, argv: list[str]) -> bool:
        s = self.stages.get(name, {})
        return s.get("rc") == 0 and s.get("command") == _command(argv)

    def starting(self, name: str, lane: list[str]) -> None:
        """Forget the stage, the rest of its lane and every later phase's stages, on disk too, before it runs: if
        the call is killed, the next one runs all of them again."""
        later = [n for i, phase in enumerate(self.order) if name in phase
                 for p in self.order[i + 1:] for n in p] + lane[lane.index(name):]
        with self.lock:
            for n in later:
                self.stages.pop(n, None)
            self._write()

    def put(self, name: str, rec: dict) -> None:
        with self.lock:
            self.stages[name] = rec
            self._write()

    def _write(self) -> None:
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"stages": self.stages}, indent=1))
        os.replace(tmp, self.path)


def _command(argv: list[str]) -> str:
    return "python -m " + " ".join(argv)


def run_lane(lane, rec: Recorder, logs: Path, failed: list, env: dict, rerun: bool, ran: list) -> None:
    """A lane's stages in order; a stage done before is skipped unless a stage before it ran (``rerun``: one in
    an earlier phase; or one earlier in the lane): what that wrote may differ, so everything after it runs
    again. The names of the stages run go to ``ran``."""
    names = [n for n, _ in lane]
    for name, argv in lane:
        if failed:
            return
        if rec.done(name, argv) and not rerun:
            print(f"[recipe] {name}: done before, skipped", flush=True)
            continue
        log = logs / f"{name}.log"
        cmd = [sys.executable, "-m", *argv]
        rec.starting(name, names)
        if argv[0] == "nets.training.train":     # a training run's weights from before must not be taken for its own
            out = Path(argv[argv.index("--out") + 1])
            for f in (out / f"{argv[1]}_best.safetensors", out / f"{argv[1]}.safetensors"):
                f.unlink(missing_ok=True)
        print(f"[recipe] {name}: started ({log})", flush=True)
        rerun = True
        ran.append(name)
        t = time.time()
        with open(log, "w") as f:
            rc = subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
        minutes = (time.time() - t) / 60
        rec.put(name, {"command": _command(argv), "start_min": round((t - rec.t0) / 60, 2),
                       "minutes": round(minutes, 2), "rc": rc})
        print(f"[recipe] {name}: {'finished' if rc == 0 else f'FAILED (exit {rc})'} in {minutes:.1f} min",
              flush=True)
        if rc:
            failed.append(name)
            print(log.read_text()[-3000:], file=sys.stderr)
            return


def report(rec: Recorder, out: Path) -> str:
    st = rec.stages.values()
    rows = [f"| {n} | {s['start_min']:.1f} | {s['minutes']:.1f} | `{s['command']}` |" for n, s in rec.stages.items()]
    lines = ["| stage | started (minute of its call) | minutes | command |", "|---|---:|---:|---|", *rows, "",
             f"Process-minutes in all: {sum(s['minutes'] for s in st):.1f}; from the first start to the last end: "
             f"{max(s['start_min'] + s['minutes'] for s in st) - min(s['start_min'] for s in st):.1f} minutes "
             "(the starts count from the start of the call that ran each stage: this span is the recipe's wall "
             "time only when one call ran every stage)."]
    out.write_text("\n".join(lines) + "\n")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.training.recipe", description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=None, help="runs, logs, readings (default <cache>/scratch)")
    ap.add_argument("--dest", type=Path, default=None, help="the weights folder (default <work>/weights)")
    ap.add_argument("--scale", type=float, default=1.0, help="every budget times this (0.02: a check of the chain)")
    ap.add_argument("--force", action="store_true", help="run every stage again")
    ap.add_argument("--assemble", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--final", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    a.work = a.work or cache_dir() / "scratch"
    dest = a.dest or a.work / "weights"
    if a.assemble:
        assemble(a.work, dest, a.final)
        return
    if not 0 < a.scale <= 1:
        ap.error(f"--scale must be above 0 and at most 1, got {a.scale}")
    if dest.resolve() == (WEIGHTS_DIR / "compact").resolve():
        ap.error("--dest is the shipped folder: give another (ship from it by copying, after evaluating it)")
    logs = a.work / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    plan = phases(a.work, dest, a.scale)
    rec = Recorder(a.work / "recipe.json", a.force, [[n for lane in phase for n, _ in lane] for phase in plan])
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    t0 = time.time()
    failed: list = []
    ran: list = []
    for phase in plan:
        rerun = bool(ran)
        threads = [threading.Thread(target=run_lane, args=(lane, rec, logs, failed, env, rerun, ran)) for lane in phase]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if failed:
            sys.exit(f"[recipe] stopped: {', '.join(failed)} failed (its log is in {logs})")
    print(report(rec, a.work / "recipe.md"))
    print(f"[recipe] {dest}: complete, {(time.time() - t0) / 60:.1f} minutes this call")


if __name__ == "__main__":
    main()
