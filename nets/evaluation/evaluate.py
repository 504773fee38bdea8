"""The paper's evaluation (its Table 4 layout) with the baselines and an error budget, on the project's test set.

    python -m nets.evaluation.evaluate [--testset cache/testset] [--preset compact] [--out docs/eval_compact.md]
    python -m nets.evaluation.evaluate --valset --weights DIR --out FILE     # candidates, on validation cases
    python -m nets.evaluation.evaluate --valset --only val_crouch --out FILE  # a subset of the cases

For every case it runs the headless retarget command (``python -m nets.retarget``,
the code path of the Blender operator) on the case's PLY scans and target and
scores it against ``gt.npz`` (SPEC 8). On the same cases:

- *still T-pose*: the target's T-pose held still, its root by SPEC 5's rule on
  the true source pelvis: the floor every method must beat;
- *analytic, SKR joints*: rotations computed directly from our SKR source joints
  (``nets.core.ik``, our SKR rest skeleton as template), our SKIN, our root:
  what a non-learned tool would do with the same inputs as SMRM;
- *ground-truth skeleton + our SKIN* (isolates the skinning) and *our SKR + SMRM
  + ground-truth weights* (isolates the skeleton path);
- the error budget: SKR rest joints, the source joints (SKR, then the source and point refiners, and without them), SMRM and the analytic
  rule on the true source joints (true target skeleton), SKIN on the predicted
  skeleton (true rotations and root), the bones that got weights, the
  floor error (mean |lowest vertex z - truth| per frame), and where Acc comes
  from: ours with the true root put back, SMRM on the true source joints, the
  SKR source joints SMRM reads (root-relative), and for scale the Acc of the
  source's own pose held still and of the true source joints through the runtime's lag smoother (what the
  smoothing alone costs), and SMRM on the true source joints as the runtime passes its rotations on
  (:func:`rotation_stage`: its rotation smoother, then ``swing_after``).
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from ..core import quat
from ..core.filters import LagSmoother
from ..core.ik import analytic_rotations, correct_swing
from ..core.inputs import load_points_file, load_source
from ..core.kinematics import forward_kinematics, linear_blend_skinning
from ..engine.bodies import cache_dir
from ..retarget import main as retarget_main
from ..runtime import Retargeter
from ..runtime.retargeter import leg_length, skeleton_of
from .metrics import COLUMNS, acc_error, mpjpe, pa_mpjpe, score

PAPER_TABLE4 = {"MPJPE": 0.178, "PA-MPJPE": 0.056, "Acc": 0.016, "PA-Acc": 0.008, "MPVD": 0.145,
                "PA-MPVD": 0.058, "MDEL": 0.001}
GROUPS = {"adult": "adult test bodies", "child_elderly": "child and elderly bodies",
          "val": "validation cases (nets.evaluation.tune.valset)",
          "variety": "motions unlike walking (nets.evaluation.variety; training clips, other bodies)"}
ROWS = ("still T-pose (root by SPEC 5 on the true source pelvis)", "analytic rotations from our SKR joints + our SKIN",
        "ours (SKR + SMRM + SKIN)", "ground-truth skeleton + our SKIN", "our SKR + SMRM + ground-truth weights")
BUDGET = ("rest joints (SKR, then the T-pose refiner): mean (m)",
          "rest joints (SKR, then the T-pose refiner): worst joint (m)",
          "source joints (SKR, then the refiners): MPJPE (m)",
          "source joints (SKR, then the refiners): PA-MPJPE (m)", "SMRM on true source joints: MPJPE (m)",
          "SMRM on true source joints: rotation error (rad)", "analytic on true source joints: MPJPE (m)",
          "analytic on true source joints: rotation error (rad)", "SKIN on the predicted skeleton: vertex error (m)",
          "bones with weights (of 22, fewest over cases)", "floor error, ours (m)", "floor error, still T-pose (m)",
          "root position error, ours (m)", "root heading error, ours (deg)",
          "root scale (source pelvis height as the runtime estimates it): relative error",
          "Acc, ours with the true root (m/frame^2)",
          "Acc, SMRM on true source joints, true root, rotations not smoothed (m/frame^2)",
          "source joints as smoothed and refined (the runtime's output): Acc, root-relative (m/frame^2)",
          "source joints held still: Acc, root-relative (m/frame^2)",
          "true source joints through the runtime's lag smoother: Acc, root-relative (m/frame^2)",
          "SKR rest joints without the T-pose refiner (rest_refiner.npz): mean (m)",
          "target leg length (thigh + shin) as the runtime reads it: relative error",
          "SKR source joints without the refiners (source_refiner.npz, point_refiner.npz, point_refiner_2.npz): MPJPE (m)",
          "SKR source joints without the point refiners (point_refiner.npz, point_refiner_2.npz): MPJPE (m)",
          "SKR source joints without the second point refiner (point_refiner_2.npz): MPJPE (m)",
          "SMRM on true source joints as the runtime passes its rotations on (rotation smoother, swing_after): MPJPE (m)",
          "SMRM on true source joints as the runtime passes its rotations on (rotation smoother, swing_after): "
          "rotation error (rad)",
          "the truth through the runtime's two smoothers (lag smoother, then rotation smoother, on the true "
          "joints): Acc (m/frame^2)",
          "no acceleration at all (the truth's own mean acceleration): Acc (m/frame^2)",
          "the head's turn about the neck-to-head bone, ours against the truth (deg)")


def rule_scale(root: np.ndarray, pelvis: np.ndarray, frames: int = 10) -> float:
    """The scale s of root = s * pelvis (T, 3) over the last ``frames`` frames, read from the horizontal
    coordinates (least squares: the runtime's floor contact moves the root's height, not its horizontal
    position); from the heights if the pelvis stays within 10 cm of the origin there."""
    r, p = np.asarray(root[-frames:], np.float64), np.asarray(pelvis[-frames:], np.float64)
    if np.linalg.norm(p[:, :2], axis=1).max() < 0.1:
        return float((r[:, 2] * p[:, 2]).sum() / (p[:, 2] ** 2).sum())
    return float((r[:, :2] * p[:, :2]).sum() / (p[:, :2] ** 2).sum())


def lbs(V, W, rest, q, root):
    J, G = forward_kinematics(np.asarray(q, np.float32), np.asarray(root, np.float32), np.asarray(rest, np.float32))
    return linear_blend_skinning(V, W, G, J, rest), J


def head_turn_error(q, q_true, joints_true) -> float:
    """The mean angle (degrees) between the directions the head faces in q and in q_true (F, 22, 4) (their
    global rotations of SPEC 4's -Y), both taken at right angles to the true neck-to-head bone (joints_true,
    F, 22, 3): the head's turn about that bone, which no joint shows (nets.runtime.head)."""
    from ..runtime.head import FACING, HEAD, NECK
    up = joints_true[:, HEAD] - joints_true[:, NECK]
    up = up / np.linalg.norm(up, axis=-1, keepdims=True)
    faces = []
    for rot in (q, q_true):      # global rotations do not depend on the rest skeleton
        zero = np.zeros((len(rot), 3), np.float32)
        f = forward_kinematics(np.asarray(rot, np.float32), zero, np.zeros((22, 3), np.float32))[1][:, HEAD] @ FACING
        f = f - (f * up).sum(-1, keepdims=True) * up
        faces.append(f / np.maximum(np.linalg.norm(f, axis=-1, keepdims=True), 1e-12))
    return float(np.degrees(np.arccos(np.clip((faces[0] * faces[1]).sum(-1), -1, 1))).mean())


def yaw(q) -> np.ndarray:
    """Heading (rad) of root rotations (F, 4): the direction the body's left (+X) axis points, about Z."""
    x = quat.to_matrix(np.asarray(q, np.float64))[..., :, 0]
    return np.arctan2(x[..., 1], x[..., 0])


def floor_error(pred_v, gt_v) -> float:
    return float(np.abs(pred_v[..., 2].min(-1) - gt_v[..., 2].min(-1)).mean())


def smrm_rotations(r: Retargeter, src, rest, height):
    """SMRM's rotations for source joints src on the skeleton rest, with the runtime's swing correction."""
    q, _, _ = r.smrm(src[None], src[:1], np.array([height], np.float32), rest[None])
    return correct_swing(q[0], src, rest, r.swing).astype(np.float32) if r.swing else q[0]


def rotation_stage(r: Retargeter, q, src, rest):
    """SMRM's rotations q (T, 22, 4) of a whole sequence of source joints src (T, 22, 3) on the skeleton rest
    (22, 3) as the runtime's
    rotation stage passes them on (``Retargeter._frames_out``): each joint's sign kept continuous, through the
    rotation smoother (``rotation_lag``), then turned ``swing_after`` of the way toward the source joints
    smoothed alike (``Retargeter.settled``). The runtime's own filters, run on the whole sequence at once."""
    q = np.asarray(q, np.float32)
    if r.rotation_lag:
        q = quat.continuous(q)
        q = quat.normalize(LagSmoother(r.rotation_lag, degree=r.rotation_degree, width=r.rotation_width).run(q)).astype(np.float32)
        src = LagSmoother(r.rotation_lag, degree=1, width=r.swing_after_width).run(src)
    return r.settled(q, src, rest) if r.swing_after else q


def smoothed_as_the_runtime(r: Retargeter, joints: np.ndarray) -> np.ndarray:
    """Joints (T, 22, 3) through the runtime's two fixed-lag smoothers in turn, its lag smoother (``latency``,
    ``latency_width``; on SKR's readings in the runtime) and its rotation smoother's filter (``rotation_lag``,
    ``rotation_width``, ``rotation_degree``; on SMRM's rotations there): what those smoothers would leave of a motion
    read perfectly."""
    out = LagSmoother(r.latency, width=r.latency_width).run(np.asarray(joints, np.float32))
    return LagSmoother(r.rotation_lag, degree=r.rotation_degree, width=r.rotation_width).run(out)


def unrefined_source(r: Retargeter, case: Path, refined: np.ndarray, drop=("source_refiner", "point_refiner")) -> np.ndarray:
    """The case's source joints as the runtime reads them without the refiners named in ``drop`` (by default
    all: SKR's, smoothed; the point refiners read the source refiner's joints, so without the source refiner
    they go too, and without the first point refiner the second): the runtime's own (``refined``) when it has
    none of them, else a second run of it with them taken out."""
    if "source_refiner" in drop:
        drop = tuple(drop) + ("point_refiner",)
    if "point_refiner" in drop:
        drop = tuple(drop) + ("point_refiner_2",)
    if all(getattr(r, d) is None for d in drop):
        return refined
    keep = {d: getattr(r, d) for d in drop}
    try:
        for d in drop:
            setattr(r, d, None)
        return r.run(load_source(case / "source"), vertices=False)["source_joints"]
    finally:
        for d, v in keep.items():
            setattr(r, d, v)
        r.reset()


def evaluate_case(case: Path, preset: str, weights, out_dir: Path) -> dict:
    out = out_dir / f"{case.name}.npz"
    args = ["--source", str(case / "source"), "--target", str(case / "target.ply"), "--out", str(out),
            "--preset", preset] + (["--weights", str(weights)] if weights else [])
    t0 = time.time()
    if retarget_main(args) != 0:
        raise RuntimeError(f"retarget failed on {case}")
    wall = time.time() - t0
    p, g = dict(np.load(out)), dict(np.load(case / "gt.npz"))
    V, faces = load_points_file(case / "target.ply")
    r = Retargeter(V, faces, weights, preset)
    rows = {ROWS[2]: score(p["joints"], g["joints"], p["vertices"], g["vertices"])}
    # still T-pose: rest vertices and joints translated with the SPEC 5 root of the true source pelvis
    # (the true root is that rule applied to the true source pelvis: gt.npz is built by it)
    shift = (g["root"] - g["rest_joints"][0])[:, None]
    rows[ROWS[0]] = score(g["rest_joints"][None] + shift, g["joints"], V[None] + shift, g["vertices"])
    # analytic rotations from our SKR joints, our rest skeleton, our SKIN, our root
    qa = analytic_rotations(p["source_joints"], p["rest_joints"])
    va, ja = lbs(V, r.weights, p["rest_joints"], qa, p["root"])
    rows[ROWS[1]] = score(ja, g["joints"], va, g["vertices"])
    # ground-truth skeleton + our SKIN
    W_gt_skel = r.skin(V[None], g["rest_joints"][None])[0]
    from ..runtime.networks import prune_weights
    v_gs, _ = lbs(V, prune_weights(W_gt_skel), g["rest_joints"], g["rotations"], g["root"])
    rows[ROWS[3]] = score(g["joints"], g["joints"], v_gs, g["vertices"])
    # our SKR + SMRM + ground-truth weights
    v_gw, _ = lbs(V, g["weights"], p["rest_joints"], p["rotations"], p["root"])
    rows[ROWS[4]] = score(p["joints"], g["joints"], v_gw, g["vertices"])
    # error budget
    e_rest = np.linalg.norm(p["rest_joints"] - g["rest_joints"], axis=-1)
    src_true = g["source_joints"]
    ok = g["root"][:, 2] > 0.1    # the true source pelvis height, from the rule root = s root_source
    h_src = float(np.median(src_true[ok, 0, 2] / g["root"][ok, 2])) * g["rest_joints"][0, 2]
    q_smrm = smrm_rotations(r, src_true, g["rest_joints"], h_src)
    _, j_smrm = lbs(V[:1], g["weights"][:1], g["rest_joints"], q_smrm, g["root"])
    q_stage = rotation_stage(r, q_smrm, src_true, g["rest_joints"])
    _, j_stage = lbs(V[:1], g["weights"][:1], g["rest_joints"], q_stage, g["root"])
    q_an = analytic_rotations(src_true, g["rest_joints"])
    _, j_an = lbs(V[:1], g["weights"][:1], g["rest_joints"], q_an, g["root"])
    v_skin, _ = lbs(V, r.weights, p["rest_joints"], g["rotations"], g["root"])
    budget = {
        BUDGET[0]: float(e_rest.mean()), BUDGET[1]: float(e_rest.max()),
        BUDGET[2]: mpjpe(p["source_joints"], src_true), BUDGET[3]: pa_mpjpe(p["source_joints"], src_true),
        BUDGET[4]: mpjpe(j_smrm, g["joints"]), BUDGET[5]: float(quat.angle_between(q_smrm, g["rotations"]).mean()),
        BUDGET[6]: mpjpe(j_an, g["joints"]), BUDGET[7]: float(quat.angle_between(q_an, g["rotations"]).mean()),
        BUDGET[8]: float(np.linalg.norm(v_skin - g["vertices"], axis=-1).mean()),
        BUDGET[9]: int((p["weights"].max(0) > 0).sum()),
        BUDGET[10]: floor_error(p["vertices"], g["vertices"]), BUDGET[11]: floor_error(V[None] + shift, g["vertices"]),
        BUDGET[12]: float(np.linalg.norm(p["root"] - g["root"], axis=-1).mean()),
        BUDGET[13]: float(np.degrees(np.abs(np.angle(np.exp(1j * (yaw(p["rotations"][:, 0]) - yaw(g["rotations"][:, 0])))))).mean()),
        # the scale of SPEC 5's root rule the runtime used at the end, against the true one
        BUDGET[14]: abs(rule_scale(p["root"], p["source_joints"][:, 0]) / rule_scale(g["root"], g["source_joints"][:, 0]) - 1),
        # where Acc comes from: the root (ours with the true root put back), SMRM itself (on true joints), and
        # the SKR joints after the lag smoother and the source refiner (what SMRM reads unless runtime.json sets
        # a joint filter),
        # against a source pose held still (the acceleration of the source's own pose; source scale, not target)
        BUDGET[15]: acc_error(p["joints"] - p["root"][:, None] + g["root"][:, None], g["joints"]),
        BUDGET[16]: acc_error(j_smrm, g["joints"]),
        BUDGET[17]: acc_error(p["source_joints"] - p["source_joints"][:, :1], src_true - src_true[:, :1]),
        BUDGET[18]: acc_error(np.broadcast_to(src_true[:1] - src_true[:1, :1], src_true.shape),
                              src_true - src_true[:, :1]),
        # and the Acc error that perfect readings would still have after the runtime's lag smoother (the true
        # source joints smoothed as the runtime smooths SKR's: what the smoothing alone takes off the motion)
        BUDGET[19]: acc_error(LagSmoother(r.latency, width=r.latency_width).run(src_true - src_true[:, :1]),
                              src_true - src_true[:, :1]),
        BUDGET[20]: float(np.linalg.norm(skeleton_of(r.skr, r._target_clouds(r.vertices, faces)) - g["rest_joints"],
                                         axis=-1).mean()),
        BUDGET[21]: abs(float(leg_length(p["rest_joints"]) / leg_length(g["rest_joints"])) - 1),
        BUDGET[22]: mpjpe(unrefined_source(r, case, p["source_joints"]), src_true),
        BUDGET[23]: mpjpe(unrefined_source(r, case, p["source_joints"], ("point_refiner",)), src_true),
        BUDGET[24]: mpjpe(unrefined_source(r, case, p["source_joints"], ("point_refiner_2",)), src_true),
        BUDGET[25]: mpjpe(j_stage, g["joints"]), BUDGET[26]: float(quat.angle_between(q_stage, g["rotations"]).mean()),
        # the Acc that the smoothing alone leaves on perfect joints (the truth's own fast motion, which the two
        # fixed-lag smoothers in turn take off, as they take SKR's jitter off), and an output with no
        # acceleration at all: the truth's mean |a|, what a motion that never changes speed would score
        BUDGET[27]: acc_error(smoothed_as_the_runtime(r, g["joints"]), g["joints"]),
        BUDGET[28]: acc_error(np.broadcast_to(g["joints"][:1], g["joints"].shape), g["joints"]),
        BUDGET[29]: head_turn_error(p["rotations"], g["rotations"], g["joints"]),
    }
    return {"rows": rows, "budget": budget, "_frames": len(p["joints"]), "_wall_s": wall, "_swing": r.swing,
            "_swing_after": r.swing_after}


def table(results: dict, cases: list[dict]) -> str:
    lines = []
    for group, title in GROUPS.items():
        names = [c["name"] for c in cases if c["group"] == group and c["name"] in results]
        if not names:
            continue
        lines += [f"\n### {title} ({len(names)} cases: {', '.join(names)})\n",
                  "| method | " + " | ".join(COLUMNS) + " |", "|---|" + "---:|" * len(COLUMNS)]
        for row in ROWS:
            mean = {c: float(np.nanmean([results[n]["rows"][row][c] for n in names])) for c in COLUMNS}
            lines.append(f"| {row} | " + " | ".join(f"{mean[c]:.4f}" for c in COLUMNS) + " |")
        lines.append("| paper Table 4 (SMPL + Mixamo, other data) | " +
                     " | ".join(f"{PAPER_TABLE4[c]:.3f}" for c in COLUMNS) + " |")
        lines += ["", "| error budget | mean over cases | worst case |", "|---|---:|---:|"]
        for b in BUDGET:
            v = [results[n]["budget"][b] for n in names]
            if b.startswith("bones"):
                lines.append(f"| {b} | {min(v)} | {min(v)} |")
            elif "(deg)" in b:
                lines.append(f"| {b} | {np.mean(v):.1f} | {max(v):.1f} |")
            else:
                lines.append(f"| {b} | {np.mean(v):.4f} | {max(v):.4f} |")
    return "\n".join(lines) + "\n"


def work_folder(preset: str, weights: Path | None = None, valset: bool = False, other_set: str | None = None,
                only: str | None = None) -> Path:
    """Where the cases' results and ``results.json`` go: one folder per set and weights folder (and ``--only``),
    so that candidates can be scored side by side; ``other_set``: the name of a ``--testset`` other than the
    test set's."""
    return cache_dir() / "eval" / (preset + ("_val" if valset else "") + (f"_set-{other_set}" if other_set else "")
                                   + (f"_{weights.name}" if weights else "") + (f"_only_{only}" if only is not None else ""))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.evaluate", description=__doc__.splitlines()[0])
    ap.add_argument("--testset", type=Path, default=None)
    ap.add_argument("--preset", default="compact")
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--valset", action="store_true",
                    help="the validation cases of nets.evaluation.tune.valset instead of the test set "
                         "(to compare candidate weights)")
    ap.add_argument("--only", default=None, metavar="TEXT",
                    help="only the cases whose names contain TEXT (e.g. val_crouch), in a work folder of their own")
    a = ap.parse_args(argv)
    if a.valset:
        from .tune import valset
        if a.out is None:
            raise SystemExit("--valset needs --out (docs/eval_*.md is the test set's)")
        testset = cache_dir() / "valset"
        cases = [{"name": c.name, "group": "val"} for c in valset()]
        # the list, for reference, written whole under another name and then renamed: two candidate evaluations
        # started together must not read each other's half-written file (one did)
        tmp = testset / f"cases.json.{os.getpid()}"
        tmp.write_text(json.dumps(cases, indent=1))
        os.replace(tmp, testset / "cases.json")
    else:
        testset = a.testset or cache_dir() / "testset"
        if not (testset / "cases.json").exists():
            raise SystemExit(f"no test set at {testset}: run `python -m nets.engine.dataset test` first")
        cases = json.loads((testset / "cases.json").read_text())
    if a.only is not None:
        if not a.only or "/" in a.only or "\\" in a.only:
            raise SystemExit("--only needs some text of a case's name (no slashes)")
        if a.out is None:
            raise SystemExit("--only needs --out (docs/eval_*.md is the whole test set's)")
        cases = [c for c in cases if a.only in c["name"]]
        if not cases:
            raise SystemExit(f"no case name in {testset / 'cases.json'} contains {a.only!r}")
    # per set and weights folder (and --only), so that candidates can be scored side by side
    # (and per --testset folder other than the test set's, whose results.json make eval's readers expect here)
    other = a.testset is not None and not a.valset and a.testset.resolve() != (cache_dir() / "testset").resolve()
    if other and a.out is None:
        raise SystemExit("--testset with another set needs --out (docs/eval_*.md is the test set's)")
    work = work_folder(a.preset, a.weights, a.valset, testset.name if other else None, a.only)
    work.mkdir(parents=True, exist_ok=True)
    results = {c["name"]: evaluate_case(testset / c["name"], a.preset, a.weights, work) for c in cases}
    frames = sum(r["_frames"] for r in results.values())
    wall = sum(r["_wall_s"] for r in results.values())
    swing = max(r["_swing"] for r in results.values())
    after = max(r["_swing_after"] for r in results.values())
    cmd = (f"python -m nets.evaluation.evaluate --preset {a.preset}" + (" --valset" if a.valset else "") +
           (f" --testset {a.testset}" if other else "") +
           (f" --weights {a.weights}" if a.weights else "") + (f" --only {a.only}" if a.only is not None else "") +
           (f" --out {a.out}" if a.out else ""))
    text = (f"## Evaluation, preset `{a.preset}`\n\nMetres, SPEC section 8, means over cases; "
            f"{len(cases)} cases, {frames} frames; retarget command wall time {wall:.1f} s in all "
            f"(file reading included). Command: `{cmd}`. The paper's row is its "
            "own Table 4 (SMPL bodies, Mixamo motions): different data, for reference only."
            + (f" The SMRM rows of the error budget include `runtime.json`'s swing correction (weight {swing})."
               if swing else "")
            + (f" The whole pipeline's rows include `runtime.json`'s swing after the rotation smoother (`swing_after`, "
               f"weight {after})." if after else "")
            + " Of the SMRM rows of the error budget, the two that say *as the runtime passes its rotations on* "
              "include the rotation smoother and the swing after it; the others are SMRM's own rotations."
            + "\n" + table(results, cases))
    out = a.out or Path("docs") / f"eval_{a.preset}.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    (work / "results.json").write_text(json.dumps(results, indent=1))
    print(text)
    print(f"wrote {out}")
    return results


if __name__ == "__main__":
    main()
