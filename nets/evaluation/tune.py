"""Choose the runtime's online filters on validation cases (never on the test set).

    python -m nets.evaluation.tune [--weights DIR]

Builds (once, cached in ``cache/valset``) thirty-two cases like the test set's (twenty-six with bodies near
the extremes, six of those with the clip played twice as fast and six with the legs bent more), from
validation clips (CMU subjects 03, 08) and
validation bodies drawn over the whole phenotype space, runs SKR once per case, then scores the rest of the
pipeline (SMRM, root rule, FK) for a grid of SKR readings (points and hypotheses a
scan), latencies, rotation lags and causal alpha-beta filters on the SKR source joints and on the
source pelvis. Prints the table and the best setting among the readings the speed
budget allows: the lowest MPJPE among those whose MPJPE and Acc are both below the
still T-pose's on the same cases (else the lowest MPJPE + 5 Acc), and of the settings
within 1 mm of that score, the one whose body is turned round (facing more than a
quarter turn from the truth) in the fewest frames.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..core.filters import LagSmoother, RootFilter
from ..core.ik import heading
from ..core.inputs import load_points_file, load_source, subsample
from ..core.kinematics import forward_kinematics
from ..engine.bodies import cache_dir, get_bodies
from ..engine.dataset import BEND_SMOOTH, build_test_case, splits
from ..engine.pool import sample_phenotypes
from ..runtime import Retargeter
from ..runtime.point_refine import POINT_SEED
from ..runtime.retargeter import HEIGHT_FRAMES
from .metrics import acc_error, mpjpe

GRID_JOINTS = [(1.0, 0.0, 0.0), (0.5, 0.15, 0.0), (0.4, 0.1, 0.0), (0.3, 0.05, 0.0), (0.2, 0.02, 0.0),
               (0.15, 0.012, 0.0), (0.5, 0.15, 0.05), (0.4, 0.1, 0.05), (0.3, 0.05, 0.05)]
GRID_ROOT = [(0.5, 0.2), (0.3, 0.1)]
# frames of latency (fixed-lag smoothing of the SKR joints); with latency, the lighter filters only; and frames
# more for smoothing SMRM's rotations (with latency only). At most 13 frames in all (0.43 s at 30 fps): with the
# shoulder-band SKR the pipeline's Acc was still above the still T-pose's at 8 frames (docs/tune.md), so 8 and 5
# were added
GRID_LATENCY = [0, 3, 5, 8]
GRID_ROTATION_LAG = [0, 3, 5]
GRID_JOINTS_LAG = [(1.0, 0.0, 0.0), (0.5, 0.15, 0.0)]
GRID_ROOT_LAG = [(1.0, 0.0), (0.5, 0.2)]
GRID_CLOSE = [0.02, 0.05, 0.1, 10.0]
# SKR's reading of each scan: (points, hypotheses, following). Its cost is proportional to the points read a
# frame and is most of the online step (docs/benchmark.md): only readings of at most READING_BUDGET points a
# frame can be chosen (the others are shown). A budget of one reading of 512 was tried first; its choice
# turned the demo's target round for a stretch of frames where the source walks straight on (a front/back swap
# the other readings correct), and scored no better on the validation cases than four readings of 512. (1024 x 4,
# over the budget, is no longer in the grid: it cost a third of the tuner's time, and with the shoulder-band SKR
# its best row scored 0.0881 in MPJPE + 5 Acc against 0.0870 for 512 x 4, candidates/tune_skr_band.md.)
# Following 1 or 2: four readings for the first choice, then one a scan (or the scan and its mirror image)
# turned to face as the frame before did (``Retargeter._follow``): one (or two) readings' cost, without the
# front/back swaps of (512, 1)
GRID_READINGS = [(512, 4, 0), (512, 4, 1), (512, 4, 2), (1024, 1, 0), (512, 2, 0), (512, 1, 0), (384, 1, 0)]
READING_BUDGET = 2048
TIE = 0.001         # m of MPJPE (+ 5 Acc): settings this close to the best are told apart by turning round


# the validation clips the first ten cases leave out (03_01 comes twice there): the ten extra cases use them
EXTRA_CLIPS = ["03_02", "03_03", "08_02", "08_05", "08_08", "08_11"]
FAST = 2.0          # the fast cases' speed-up: a walk twice as fast moves about as far a frame as a run does
CROUCH = 35.0       # the crouched cases' extra knee bend (degrees; nets.engine.dataset.bent_legs)
# what the tables say of the cases valset() builds with its defaults
VALSET_NOTE = ("twenty-six of them with bodies near the extremes of the phenotype space, six of those with the clip "
               "played twice as fast and six with the legs bent 35 degrees more (a crouched walk)")


def _stale(case: Path, kind: dict) -> bool:
    """A cached crouched case built by an earlier bent_legs (its pelvis lowered with another smoothing)."""
    if not kind.get("bend"):
        return False
    made = json.loads((case / "case.json").read_text()) if (case / "case.json").exists() else {}
    return made.get("bend_smooth") != BEND_SMOOTH


def valset(n: int = 6, corners: int = 4, frames: int = 150, extra: int = 10, fast: int = 6,
           crouch: int = 6) -> list[Path]:
    """n cases of validation bodies drawn uniformly over the phenotype space, then ``corners`` more whose
    bodies come from the arcsine law (near the extremes, as the test bodies are), then ``extra`` more from the
    arcsine law on the validation clips those leave out (added when ten cases disagreed with the test set
    on how many SKR readings a scan needs: a validation set must be able to tell), then ``fast`` more with
    the clips played at :data:`FAST` times their speed (the validation subjects only walk, while runs and
    boxing are motions a user brings too: added when the validation cases, all walks, preferred SMRM to the
    analytic rotations by more than the test set's runs and boxing did), then ``crouch`` more with the legs
    bent :data:`CROUCH` degrees more (the validation walks are all upright, while a crouched walk is a motion
    a user brings too: added when the root rule's leg percentile, chosen on upright walks, read a crouched
    source short, a failure no upright case can show)."""
    out = cache_dir() / "valset"
    clips = [c for c in splits()["val"]]
    bodies = get_bodies(sample_phenotypes(2 * n, np.random.default_rng(2024)))
    if corners:
        bodies += get_bodies(sample_phenotypes(2 * corners, np.random.default_rng(2025), corners=True))
    cases = []
    for i in range(n + corners):
        clip = clips[(3 * i + (1 if i >= n else 0)) % len(clips)]
        case = out / (f"val_{i}_{clip}" if i < n else f"val_corner_{i}_{clip}")
        if not (case / "gt.npz").exists():
            build_test_case(case, clip, bodies[2 * i], bodies[2 * i + 1], frames, np.random.default_rng(i))
        cases.append(case)
    def group(name: str, count: int, body_seed: int, case_seed: int, clip_of, **kind) -> None:
        """``count`` cases val_{name}_{i}_{clip}, bodies from the arcsine law (seed body_seed), case i's scans
        from seed case_seed + i, ``kind`` passed to build_test_case (speed, bend)."""
        if not count:
            return
        more = get_bodies(sample_phenotypes(2 * count, np.random.default_rng(body_seed), corners=True))
        for i in range(count):
            clip = clip_of(i)
            case = out / f"val_{name}_{i}_{clip}"
            if not (case / "gt.npz").exists() or _stale(case, kind):
                build_test_case(case, clip, more[2 * i], more[2 * i + 1], frames, np.random.default_rng(case_seed + i),
                                **kind)
            cases.append(case)
    group("extra", extra, 2026, 100, lambda i: EXTRA_CLIPS[i % len(EXTRA_CLIPS)])
    group("fast", fast, 2027, 200, lambda i: clips[(2 * i + 1) % len(clips)], speed=FAST)
    group("crouch", crouch, 2028, 300, lambda i: clips[(2 * i + 4) % len(clips)], bend=CROUCH)
    return cases


def _reading_name(points: int, hyps: int, follow: int) -> str:
    return f"{points}x{hyps}" + (f"f{follow}" if follow else "")


def _reading_cost(points: int, hyps: int, follow: int) -> int:
    """Points SKR reads a frame, once the first choice is made."""
    return points * (follow or hyps)


def _reading_label(points: int, hyps: int, follow: int) -> str:
    over = "" if _reading_cost(points, hyps, follow) <= READING_BUDGET else " (over budget)"
    return (f"{points} x {hyps}, then {points} x {follow} following" if follow else f"{points} x {hyps}") + over


def turned_round(J, gt) -> float:
    """The fraction of frames whose skeleton faces more than a quarter turn away from the truth's (a
    front/back swap that the mean joint error dilutes but a user sees at once)."""
    d = np.angle(np.exp(1j * (heading(np.asarray(J, np.float64)) - heading(np.asarray(gt, np.float64)))))
    return float((np.abs(d) > np.pi / 2).mean())


def scan_inputs(r: Retargeter, scans) -> None:
    """What :func:`run_pipeline` reads of a case's scans besides SKR's joints, set on ``r``: the lowest points
    the root rule reads, every scan's for the floor contact, and the point refiner's subsamples (drawn as the
    runtime draws them)."""
    r.floors = [float(s[:, 2].min()) for s in scans[:HEIGHT_FRAMES]]
    r.tune_scan_floors = [float(s[:, 2].min()) for s in scans] if r.floor_contact is not None else []
    r.tune_points = [subsample(s, r.point_refiner.points, i + POINT_SEED) for i, s in enumerate(scans)] \
        if r.point_refiner is not None else []


def run_pipeline(r: Retargeter, src, joint_filter, root_filter, latency: int = 0, rotation_lag: int = 0) -> np.ndarray:
    """Joints of the target for SKR source joints ``src`` with the given latency, rotation lag and (alpha, beta)
    filters (the runtime's own source and point refiners, contact scale, floor contact, rotation smoothing and swing after it,
    ``Retargeter._placed`` and ``_frames_out``). The smoothers keep runtime.json's widths in frames
    (``latency_width``, ``rotation_width``) whatever latency and rotation lag are tried, as the runtime does with
    ``--latency`` and ``--rotation-lag``."""
    # the source refiner where the runtime has it: before the lag smoother (push) or after it (_retarget)
    if r.source_refiner is not None:        # a new sequence for a temporal refiner
        r.source_refiner.reset()
    src = unrefined = LagSmoother(latency, width=r.latency_width).run(r._refined_first(src))
    src = r._refined_after(src)
    if r.point_refiner is not None and not hasattr(r, "tune_points"):
        raise ValueError("run_pipeline with a point refiner needs scan_inputs(r, scans) first")
    r.point_clouds = list(getattr(r, "tune_points", []))    # then the point refiner, on the scans' points
    r.point_filter = r.new_point_filter()                   # (a new sequence for point_smoothing)
    src = r._point_refined(src)
    f = RootFilter(*joint_filter).run(src) if joint_filter[0] < 1 else src
    r.rotation_lag = rotation_lag
    floors = r.floors           # the scans' lowest points, which the root rule reads
    scan_floors = getattr(r, "tune_scan_floors", [])     # every scan's (set by main; _placed consumes a copy)
    r.reset()
    r.floors, r.scan_floors = floors, list(scan_floors)
    heights = r._source_heights(unrefined if r.height_joints == "unrefined" else f)
    q, _, _ = r.smrm(f[None], f[:1], heights[None], r.rest_joints[None])
    q = r.corrected(q, f[None])
    scale = r.rest_joints[0, 2] / heights.astype(np.float64)
    pelvis = RootFilter(*root_filter).run(f[:, 0])
    # the contact scale, the floor contact and the smoothers as the runtime has them
    return r._frames_out(q[0], src, lambda posed: r._placed(posed, pelvis, scale, f), flush=True)["joints"]


KEPT = ("height_quantile", "height_joints", "swing", "swing_after", "swing_after_width", "latency_width",
        "rotation_width",
        "pelvis_height", "height_model", "height_rule", "height_bias", "root_lag", "contact_scale", "contact_weight", "floor_contact",
        "refine_first", "scale_ahead", "point_smoothing", "head_twist", "rotation_degree")      # runtime.json's keys chosen elsewhere


def write_settings(f: Path, settings: dict) -> None:
    """runtime.json with the tuner's settings; the target's reading (``target_points``, ``target_samples``,
    chosen by ``nets.evaluation.skr_check --targets``), the root rule's ``height_quantile``, ``height_joints``,
    ``pelvis_height`` and ``height_model`` (``nets.training.height``), the rotations' ``swing`` correction and
    the one after their smoother (``swing_after``, ``swing_after_width``), the
    lag smoother's ``latency_width``, the rotation smoother's ``rotation_width``, the root's smoothing ``root_lag``, its ``contact_scale``,
    ``contact_weight``, ``floor_contact``, ``scale_ahead`` and the point refiners' ``point_smoothing`` (chosen by ``nets.evaluation.evaluate --valset``) are not the
    tuner's to choose and are kept as they were."""
    kept = {k: v for k, v in (json.loads(f.read_text()) if f.exists() else {}).items()
            if k.startswith("target_") or k in KEPT}
    f.write_text(json.dumps({**settings, **kept}) + "\n")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.tune", description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--write", action="store_true", help="write the best setting to <weights>/runtime.json")
    ap.add_argument("--out", type=Path, default=None, help="also write the table to this file")
    ap.add_argument("--readings", nargs="+", default=None, metavar="PxH[fN]",
                    help="only these SKR readings of the grid, e.g. 512x4 512x4f1 (fN: N readings following)")
    a = ap.parse_args(argv)
    grid = [g for g in GRID_READINGS if a.readings is None or _reading_name(*g) in a.readings]
    if not grid:
        ap.error(f"--readings: none of {a.readings} is in the grid {[_reading_name(*g) for g in GRID_READINGS]}")
    cases, still = [], []
    for case in valset():
        V, F = load_points_file(case / "target.ply")
        g = np.load(case / "gt.npz")
        cases.append((V, F, load_source(case / "source"), g["joints"]))
        held = g["rest_joints"][None] + (g["root"] - g["rest_joints"][0])[:, None]
        still.append((mpjpe(held, g["joints"]), acc_error(held, g["joints"])))
    rows = []
    for points, hyps, follow in grid:
        data = []
        for V, F, scans, gj in cases:
            r = Retargeter(V, F, a.weights, scan_points=points, hypotheses=hyps, follow=follow)
            scan_inputs(r, scans)
            H = None if follow else r._hypotheses(np.stack([subsample(s, r.scan_points, i) for i, s in enumerate(scans)]))
            data.append((r, H, gj, scans))
        for close in (GRID_CLOSE if hyps > 1 else GRID_CLOSE[:1]):
            for lat in GRID_LATENCY:
                srcs = []
                for r, H, _, scans in data:   # the first choice looks at latency + 1 frames (Retargeter.first_frames)
                    if follow:                # each reading depends on the one before: the runtime's own pass
                        r.latency = lat
                        r.reset()
                        r.close = close
                        srcs.append(r._scan_joints(scans, flush=True))
                        continue
                    r.close, r.chosen, r.latency = close, None, lat
                    srcs.append(r._choose(H))
                for jf in (GRID_JOINTS_LAG if lat else GRID_JOINTS):
                    for rf in (GRID_ROOT_LAG if lat else GRID_ROOT):
                        for rl in (GRID_ROTATION_LAG if lat else [0]):
                            res = [(mpjpe(J, g), acc_error(J, g), turned_round(J, g)) for J, g in
                                   ((run_pipeline(r, s, jf, rf, lat, rl), g) for (r, _, g, _), s in zip(data, srcs))]
                            m, acc, turned = np.mean(res, 0)
                            rows.append((close, jf, rf, float(m), float(acc), lat, points, hyps, rl, float(turned),
                                         follow))
    lines = ["| SKR reading (points x hypotheses) | hypotheses averaged within (m) | latency (frames) | "
             "rotation lag (frames) | joint filter (alpha, beta, clip) | root filter (alpha, beta) | MPJPE | Acc | "
             "MPJPE + 5 Acc | frames turned round |", "|---|---:|---:|---:|---|---|---:|---:|---:|---:|"]
    lines += [f"| {_reading_label(p, h, fo)} | {c if h > 1 else '-'} | {lat} | "
              f"{rl} | {jf} | {rf} | {m:.4f} | {acc:.4f} | {m + 5 * acc:.4f} | {100 * tr:.1f} % |"
              for c, jf, rf, m, acc, lat, p, h, rl, tr, fo in rows]
    sm, sa = np.mean(still, 0)
    lines.append(f"| still T-pose | | | | | | {sm:.4f} | {sa:.4f} | | |")
    eligible = [r for r in rows if _reading_cost(r[6], r[7], r[10]) <= READING_BUDGET]
    ok = [r for r in eligible if r[3] < sm and r[4] < sa]
    score = (lambda x: x[3]) if ok else (lambda x: x[3] + 5 * x[4])
    top = min(score(r) for r in (ok or eligible))
    # of the settings within TIE of the best score, the one that turns the body round least: a swapped front
    # and back is the failure a user sees first, and the mean joint error dilutes it
    best = min((r for r in (ok or eligible) if score(r) <= top + TIE), key=lambda x: (x[9], score(x)))
    first = min(rows, key=lambda x: x[3] + 5 * x[4])
    lines.append(f"\nChosen among the readings within {READING_BUDGET} points a frame, of the settings within "
                 f"{TIE} m of the best score the one that turns the body round least "
                 f"({'lowest MPJPE with both below the still T-pose' if ok else 'none beats the still T-pose on both: lowest MPJPE + 5 Acc'}): "
                 f"SKR reads {_reading_label(best[6], best[7], best[10])} (averaged within {best[0]} m), latency {best[5]} "
                 f"frames, rotation lag {best[8]} frames, joint filter {best[1]}, root filter {best[2]}: MPJPE "
                 f"{best[3]:.4f}, Acc {best[4]:.4f}, turned round in {100 * best[9]:.1f} % of the frames. "
                 f"Best of all rows, budget aside: {_reading_label(first[6], first[7], first[10])}, MPJPE {first[3]:.4f}, "
                 f"Acc {first[4]:.4f}.")
    print("\n".join(lines))
    if a.out:
        # the command as run (earlier files said --write whether or not it was given)
        given = ((f" --weights {a.weights}" if a.weights else "") + (" --write" if a.write else "")
                 + (f" --readings {' '.join(a.readings)}" if a.readings else "") + f" --out {a.out}")
        a.out.write_text("## Online filters chosen on validation cases\n\nCommand: `python -m nets.evaluation.tune"
                         f"{given}`; {len(valset())} cases of validation clips and bodies, {VALSET_NOTE} "
                         "(`cache/valset`), metres.\n\n"
                         + "\n".join(lines) + "\n")
    if a.write:
        from ..runtime import WEIGHTS_DIR
        f = (a.weights or WEIGHTS_DIR / "compact") / "runtime.json"
        write_settings(f, {"scan_points": best[6], "hypotheses": best[7], "follow": best[10], "close": best[0],
                           "latency": best[5], "rotation_lag": best[8], "joint_filter": list(best[1]),
                           "root_filter": list(best[2])})
        print(f"wrote {f}")



if __name__ == "__main__":
    main()
