"""Fit the source pelvis-height model of the root rule on readings of the training pool.

    python -m nets.training.height --runtime nets/weights/compact [--windows 400] [--write]

SPEC 5's root rule scales the source's root by the ratio of T-pose pelvis heights, and a posed scan
sequence never shows the source's. The runtime's default reads it from the leg ratio (the target's pelvis
height times the source's thigh + shin over the target's). This fits a second estimate: a ridge regression
of the log pelvis height on the logs of the source's bone lengths as the runtime reads them (13 bones, the
left/right pairs averaged; two running percentiles over the frames, as the leg ratio's), on windows of the
training clips played on bodies of the whole phenotype space (the SKR training pool), each scan read by the
numpy runtime with its weights and settings (``nets.training.skr_windows.build_runtime``) and lag-smoothed
as the runtime smooths it. Bone lengths read the body, not the motion, so the estimate does not need the
source to stand up (the pelvis's height above the floor did, ``docs/root_scale.md``).

The model is written to ``runtime.json`` (``height_model``) with ``--write``; the fit's own cross-validated
error and the leg ratio's on the same windows are printed and written to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import hashlib

from ..core.filters import LagSmoother, RootFilter
from ..core.skeleton import BONE_GROUPS, bone_group_lengths
from ..runtime.retargeter import HEIGHT_FRAMES, HEIGHT_QUANTILE, height_features, leg_length

QUANTILES = (85, 50)


def features(src: np.ndarray, quantiles=QUANTILES) -> np.ndarray:
    """Source joints (..., T, 22, 3) -> (..., 13 * len(quantiles)) logs of the bone-group lengths'
    percentiles over the T frames."""
    return height_features(bone_group_lengths(np.asarray(src, np.float64)), quantiles)


def fit(X: np.ndarray, y: np.ndarray, lam: float) -> tuple[np.ndarray, float]:
    """Ridge regression y ~ X w + b on standardised columns (the bias not penalised); returns w, b for the
    raw columns."""
    mu, sd = X.mean(0), X.std(0) + 1e-9
    Xs = (X - mu) / sd
    A = np.c_[Xs, np.ones(len(X))]
    w = np.linalg.solve(A.T @ A + lam * np.diag(np.r_[np.ones(X.shape[1]), 0.0]), A.T @ y)
    return w[:-1] / sd, float(w[-1] - (w[:-1] / sd) @ mu)


def cross_validated(X: np.ndarray, y: np.ndarray, lam: float, folds: int = 5, groups=None) -> np.ndarray:
    """Each sample's prediction by the model fitted on the other folds; with ``groups`` (n,) (the source
    bodies), every sample of a group in one fold, so that no body is both fitted and predicted."""
    out = np.empty(len(y))
    ids = np.arange(len(y)) if groups is None else np.unique(np.asarray(groups), return_inverse=True)[1]
    fold = ids % folds
    for f in range(folds):
        w, b = fit(X[fold != f], y[fold != f], lam)
        out[fold == f] = X[fold == f] @ w + b
    return out


def readings(folder: Path, n: int, seed: int, bodies: int = 1536) -> dict:
    """n windows of HEIGHT_FRAMES frames of the training clips on the pool's bodies, read and lag-smoothed
    as the runtime of ``folder`` does; with the true source pelvis heights and the targets' rest readings."""
    from .skr_windows import build_runtime
    from .train import load_data
    pool = load_data(None, bodies=bodies, corners=True)["train"]
    w = build_runtime(folder, pool, n, HEIGHT_FRAMES - 1, seed)
    settings = json.loads((folder / "runtime.json").read_text())
    lag = int(settings.get("latency", 0))
    # as the runtime's _retarget: the lag smoother, then the joint filter if one is set (each window's last
    # frames are smoothed one-sided, as a stream's are only at its end)
    src = np.stack([LagSmoother(lag).run(s) for s in w["source_skr"]])
    jf = tuple(settings.get("joint_filter", (1.0, 0.0)))
    if jf[0] < 1:
        src = np.stack([RootFilter(*jf).run(s) for s in src])
    return {"source": src.astype(np.float32), "rest": w["rest_skr"], "height": pool.R[w["a"], 0, 2].numpy(),
            "target_height": pool.R[w["b"], 0, 2].numpy(), "body": np.asarray(w["a"]),
            "runtime": np.array(weights_id(folder))}


def weights_id(folder: Path) -> str:
    """What the readings depend on: the SKR weights and the runtime's settings (a height_model aside)."""
    settings = json.loads((folder / "runtime.json").read_text())
    settings.pop("height_model", None)
    h = hashlib.sha256((folder / "skr.safetensors").read_bytes())
    h.update(json.dumps(settings, sort_keys=True).encode())
    return h.hexdigest()[:16]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.training.height", description=__doc__.splitlines()[0])
    ap.add_argument("--runtime", type=Path, default=Path("nets/weights/compact"))
    ap.add_argument("--windows", type=int, default=400)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--lam", type=float, nargs="+", default=[0.1, 1.0, 10.0, 100.0])
    ap.add_argument("--data", type=Path, default=Path("cache/height_readings.npz"),
                    help="the readings (.npz; built once, reused while the folder's SKR, settings and --windows "
                         "are the same)")
    ap.add_argument("--out", type=Path, default=Path("docs/height_model.md"))
    ap.add_argument("--write", action="store_true", help="write the chosen model to the folder's runtime.json")
    a = ap.parse_args(argv)
    t0 = time.time()
    if a.data.suffix != ".npz":
        ap.error("--data must name an .npz file")
    d = dict(np.load(a.data)) if a.data.exists() else None
    key = weights_id(a.runtime)
    if d is not None and (str(d.get("runtime")) != key or len(d["height"]) != a.windows):
        print(f"{a.data} holds other readings (weights {d.get('runtime')}, {len(d['height'])} windows): "
              f"reading again with {a.runtime} ({key})")
        d = None
    if d is None:
        d = readings(a.runtime, a.windows, a.seed)
        d["build_s"] = np.float64(time.time() - t0)
        a.data.parent.mkdir(parents=True, exist_ok=True)
        np.savez(a.data, **d)
    src, rest, h = d["source"].astype(np.float64), d["rest"].astype(np.float64), d["height"].astype(np.float64)
    settings = json.loads((a.runtime / "runtime.json").read_text())
    q = settings.get("height_quantile", HEIGHT_QUANTILE)
    rel = lambda e: np.abs(e / h - 1)
    rule = rest[:, 0, 2] * np.percentile(leg_length(src), q, axis=1) / leg_length(rest)
    X, y = features(src), np.log(h)
    rows = [(f"leg ratio, {q:g}th percentile (the runtime without a model)", rel(rule), None)]
    for lam in a.lam:
        cv = cross_validated(X, y, lam, groups=d.get("body", h))
        rows.append((f"bone-length model, ridge {lam:g} (5-fold cross-validated, folds by body)", rel(np.exp(cv)), lam))
    best = min(rows[1:], key=lambda r: r[1].mean())
    lines = ["## The source pelvis-height model (root rule scale) on the training pool's readings\n",
             f"Command: `python -m nets.training.height --runtime {a.runtime} --windows {len(h)}`; {len(h)} windows "
             f"of {src.shape[1]} frames (weights `{d['runtime']}`; the training clips on {len(np.unique(d.get('body', h)))} bodies of the SKR training pool), "
             "read by the runtime; relative error |estimate / truth - 1|. Features: the logs of the 85th and 50th "
             f"percentiles of {len(BONE_GROUPS)} bone lengths (left/right averaged) over the frames.\n",
             "| estimate | mean | 95th percentile | worst |", "|---|---:|---:|---:|"]
    for name, e, _ in rows:
        lines.append(f"| {name} | {e.mean():.4f} | {np.percentile(e, 95):.4f} | {e.max():.4f} |")
    w, b = fit(X, y, best[2])
    model = {"quantiles": list(QUANTILES), "weights": [round(float(v), 6) for v in w], "bias": round(b, 6)}
    lines.append(f"\nChosen: ridge {best[2]:g}, fitted on all {len(h)} windows (the readings, `{a.data}`, took "
                 f"{float(d.get('build_s', np.nan)):.0f} s to build, one thread).")
    text = "\n".join(lines) + "\n"
    print(text)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    if a.write:
        settings["height_model"] = model
        (a.runtime / "runtime.json").write_text(json.dumps(settings) + "\n")
        print(f"wrote height_model to {a.runtime / 'runtime.json'}")
    else:
        print(json.dumps(model))


if __name__ == "__main__":
    main()
