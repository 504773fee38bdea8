"""How well the source's T-pose pelvis height (the scale of SPEC 5's root rule) is estimated, on the validation cases.

    python -m nets.evaluation.root_scale [--weights DIR] [--out docs/root_scale.md]

A posed scan sequence never shows the source in T-pose, so the runtime estimates its pelvis height as the
target's times the ratio of leg lengths (``nets.runtime.retargeter``, a running percentile of the
source's thigh + shin over its first frames), with ``runtime.json``'s ``pelvis_height`` averaged with the
pelvis's own height above the scans' lowest points. This compares that rule with the alternatives a sceptic
would try, each from the runtime's own SKR source joints (``Retargeter.run`` on each case of
``nets.evaluation.tune.valset``) and, to separate the rule from SKR's errors, from the true source joints:

- the leg ratio at other percentiles;
- the stature ratio: the scan's height (highest minus lowest point, a percentile over the frames) over the
  target's, times the target's pelvis height (no joints needed);
- the pelvis's height above the scan's lowest point (a percentile over the frames), its mean with the
  leg ratio, and the larger of the two (the pelvis's height bounds its standing height from below);
- with ``runtime.json``'s ``height_model`` set (``--weights`` of a folder that has one), that model: a ridge
  regression of the log pelvis height on the source's bone lengths as the runtime reads them, fitted on
  fresh sequences the runtime read (``nets.training.height``);
- a regression of the pelvis height on bone lengths (all 21, or the four of the legs), least squares over
  the training pool's bodies (whole phenotype space), the bones a percentile over the frames.

Relative error |estimate / truth - 1|, mean and worst over the cases.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..core.inputs import load_points_file, load_source
from ..core.skeleton import BONES, bone_group_lengths, bone_lengths
from ..runtime import Retargeter
from ..runtime.retargeter import HEIGHT_FRAMES, HEIGHT_QUANTILE, height_features, leg_length
from ..training.height import bones_column
from .tune import valset

LEGS = [BONES.index(b) for b in ((4, 1), (5, 2), (7, 4), (8, 5))]     # thighs and shins


def bone_regression(rest_joints: np.ndarray, bones: list | None = None) -> np.ndarray:
    """Weights (21,) of pelvis height ~ bone lengths (no intercept: a body scaled by k has k times the
    height), least squares over bodies' true rest joints (B, 22, 3); only ``bones`` (indices into
    :data:`BONES`) if given, the others weighted 0."""
    X = bone_lengths(rest_joints.astype(np.float64))
    cols = list(range(X.shape[1])) if bones is None else list(bones)
    w = np.zeros(X.shape[1])
    w[cols] = np.linalg.lstsq(X[:, cols], rest_joints[:, 0, 2].astype(np.float64), rcond=None)[0]
    return w


def estimates(src: np.ndarray, scans: list, rest: np.ndarray, target_height: float, ws: dict,
              runtime_q: float = HEIGHT_QUANTILE, runtime_pelvis: float | None = None, height_model=None,
              height_rule: str = "leg_ratio", height_bias: float = 1.0) -> dict:
    """The source pelvis-height estimates from source joints (T, 22, 3), the scans and the target's rest
    joints and stature, each over the first HEIGHT_FRAMES frames as the runtime's rule (the one the runtime
    uses, with the leg percentile ``runtime_q`` and the pelvis-height percentile ``runtime_pelvis``, is
    marked; with ``height_model`` (the runtime's, :meth:`Retargeter._height_model`) that model too; the bones
    column (``height_rule`` "bones") raw and times ``height_bias``)."""
    J = src[:HEIGHT_FRAMES].astype(np.float64)
    legs = leg_length(J)
    mark = lambda on: " (the runtime)" if on else ""
    ratio = {q: rest[0, 2] * np.percentile(legs, q) / leg_length(rest)
             for q in sorted({50, 75, 85, 90, 95, runtime_q})}
    legs_rule = runtime_pelvis is None and height_model is None and height_rule == "leg_ratio"
    out = {f"leg ratio, {q:g}th percentile{mark(q == runtime_q and legs_rule)}": v for q, v in ratio.items()}
    lows = np.array([s[:, 2].min() for s in scans[:HEIGHT_FRAMES]])     # each scan's lowest point (the floor)
    # the source's own T-pose column: ankle above the floor + thigh + shin + pelvis above the hips
    column = float(bones_column(J[None], lows[None], runtime_q)[0])
    out["bones column, as read"] = column
    out[f"bones column times {height_bias:g} (runtime.json's height_bias)"
        f"{mark(height_rule == 'bones' and runtime_pelvis is None)}"] = height_bias * column
    if height_rule == "bones" and runtime_pelvis is not None:      # the runtime averages it with the pelvis's height
        above_q = float(np.percentile(J[:, 0, 2] - lows, runtime_pelvis))
        out[f"mean of the bones column and the pelvis height ({runtime_pelvis:g}th) (the runtime)"] = \
            0.5 * (height_bias * column + above_q)
    stature = np.array([s[:, 2].max() - s[:, 2].min() for s in scans[:HEIGHT_FRAMES]])
    for q in (90, 100):
        out[f"stature ratio, {q}th percentile"] = rest[0, 2] * np.percentile(stature, q) / target_height
    # the pelvis's own height over the floor (the scan's lowest point, the standing foot): a walk's highest
    # pelvis is near its standing height, whatever the body's proportions
    above = J[:, 0, 2] - lows
    for q in (75, 90, 95, 100):
        out[f"pelvis above the scan's lowest point, {q}th percentile"] = float(np.percentile(above, q))
    # the pelvis's height is a lower bound of its standing height in any pose but a jump: the larger of the two
    for q in (90, 95, 100):
        out[f"larger of the leg ratio ({runtime_q:g}th) and the pelvis height ({q:g}th)"] = \
            max(ratio[runtime_q], float(np.percentile(above, q)))
    for q in sorted({90, 95} | ({runtime_pelvis} if runtime_pelvis is not None else set())):
        name = (f"mean of the leg ratio ({runtime_q:g}th) and the pelvis height ({q:g}th)"
                f"{mark(q == runtime_pelvis and height_model is None and height_rule == 'leg_ratio')}")
        out[name] = 0.5 * (ratio[runtime_q] + np.percentile(above, q))
    if height_model is not None:       # runtime.json's bone-length model (nets.training.height)
        qs, w, b = height_model
        model = float(np.exp(height_features(bone_group_lengths(J), qs) @ w + b))
        out[f"bone-length model (runtime.json's height_model){mark(runtime_pelvis is None)}"] = model
        if runtime_pelvis is not None:  # the runtime averages it with the pelvis's height
            out[f"mean of the bone-length model and the pelvis height ({runtime_pelvis:g}th) (the runtime)"] = \
                0.5 * (model + np.percentile(above, runtime_pelvis))
    for name, w in ws.items():
        for q in (50, 75, 90):
            out[f"regression on {name}, {q}th percentile"] = float(np.percentile(bone_lengths(J), q, axis=0) @ w)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.root_scale", description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("docs/root_scale.md"))
    a = ap.parse_args(argv)
    from ..engine.pool import build_pool        # the training pool's bodies (1,536, the shipped SKR's)
    pool = build_pool(1536, 0, corners=True)["rest_joints"]
    ws = {"all 21 bone lengths": bone_regression(pool), "the legs' 4 bone lengths": bone_regression(pool, LEGS)}
    errs: dict = {}
    for case in valset():
        V, F = load_points_file(case / "target.ply")
        g = np.load(case / "gt.npz")
        ok = g["root"][:, 2] > 0.1      # the true source pelvis height, from the rule root = s root_source
        truth = float(np.median(g["source_joints"][ok, 0, 2] / g["root"][ok, 2])) * float(g["rest_joints"][0, 2])
        scans = load_source(case / "source")
        r = Retargeter(V, F, a.weights)
        src = r.run(scans, vertices=False)["source_joints"]
        height = float(V[:, 2].max() - V[:, 2].min())
        for kind, J, rest in (("SKR", src, r.rest_joints), ("true", g["source_joints"], g["rest_joints"])):
            for k, v in estimates(J, scans, rest.astype(np.float64), height, ws, r.height_quantile,
                                  r.pelvis_height, r.height_model, r.height_rule, r.height_bias).items():
                errs.setdefault(k, {}).setdefault(kind, []).append(abs(v / truth - 1))
    lines = [f"## The source's pelvis height (the root rule's scale) on the validation cases\n",
             f"Command: `python -m nets.evaluation.root_scale{' --weights ' + str(a.weights) if a.weights else ''}`; "
             f"{len(valset())} cases (`cache/valset`); relative error |estimate / truth - 1|. *SKR joints*: the runtime's "
             "source joints and the target's SKR rest joints; *true joints*: both from `gt.npz` (what the rule "
             "itself costs).\n",
             "| estimate | SKR joints: mean | SKR joints: worst | true joints: mean | true joints: worst |",
             "|---|---:|---:|---:|---:|"]
    for k, v in errs.items():
        s, t = np.array(v["SKR"]), np.array(v["true"])
        lines.append(f"| {k} | {s.mean():.4f} | {s.max():.4f} | {t.mean():.4f} | {t.max():.4f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)


if __name__ == "__main__":
    main()
