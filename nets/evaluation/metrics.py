"""The metrics of SPEC section 8, in metres, and a command that scores a run.

Over frames t and joints/vertices i, prediction x^ and ground truth x (F, N, 3):

- MPJPE: mean ||x^_ti - x_ti||; PA-MPJPE after a per-frame similarity
  Procrustes alignment (rotation, translation, scale) of x^_t onto x_t.
- Acc: mean ||a^_ti - a_ti||, a_t = x_{t+1} - 2 x_t + x_{t-1}; PA-Acc on aligned frames.
- MPVD / PA-MPVD: MPJPE / PA-MPJPE over the target's vertices.
- MDEL: each ground-truth point of a frame joined to its 6 nearest neighbours in
  that frame; mean |predicted edge length - ground-truth edge length|.

Usage: ``python -m nets.evaluation.metrics PRED.npz GT.npz [--label NAME]`` prints a
Markdown table row (keys ``joints`` and ``vertices`` of SPEC section 7).
"""
from __future__ import annotations

import argparse

import numpy as np

COLUMNS = ("MPJPE", "PA-MPJPE", "Acc", "PA-Acc", "MPVD", "PA-MPVD", "MDEL")


def _check(pred, gt):
    pred, gt = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    if pred.shape != gt.shape or pred.ndim != 3 or pred.shape[-1] != 3:
        raise ValueError(f"prediction {pred.shape} and ground truth {gt.shape} must both be (F, N, 3)")
    return pred, gt


def procrustes_align(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Per-frame similarity alignment (Umeyama) of pred (F, N, 3) onto gt (F, N, 3)."""
    pred, gt = _check(pred, gt)
    mp, mg = pred.mean(1, keepdims=True), gt.mean(1, keepdims=True)
    X, Y = pred - mp, gt - mg
    K = np.einsum("fni,fnj->fij", Y, X)              # (F, 3, 3) cross-covariance
    U, S, Vt = np.linalg.svd(K)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones_like(S)
    D[:, 2] = d
    Rm = U @ (D[:, :, None] * Vt)                     # rotation taking X to Y
    var = (X ** 2).sum((1, 2))
    s = (S * D).sum(1) / np.maximum(var, 1e-12)
    return s[:, None, None] * np.einsum("fij,fnj->fni", Rm, X) + mg


def mpjpe(pred, gt) -> float:
    pred, gt = _check(pred, gt)
    return float(np.linalg.norm(pred - gt, axis=-1).mean())


def pa_mpjpe(pred, gt) -> float:
    return mpjpe(procrustes_align(pred, gt), gt)


def acceleration(x: np.ndarray) -> np.ndarray:
    """(F, N, 3) -> (F-2, N, 3) second differences x_{t+1} - 2 x_t + x_{t-1}."""
    return x[2:] - 2 * x[1:-1] + x[:-2]


def acc_error(pred, gt) -> float:
    pred, gt = _check(pred, gt)
    if len(pred) < 3:
        return float("nan")
    return float(np.linalg.norm(acceleration(pred) - acceleration(gt), axis=-1).mean())


def pa_acc_error(pred, gt) -> float:
    return acc_error(procrustes_align(pred, gt), gt)


def mdel(pred, gt, k: int = 6) -> float:
    """Mean absolute edge-length difference over each GT frame's k-NN graph."""
    from scipy.spatial import cKDTree
    pred, gt = _check(pred, gt)
    errs = []
    for p, g in zip(pred, gt):
        _, nn = cKDTree(g).query(g, k=k + 1)
        nn = nn[:, 1:]                                 # drop the point itself
        lg = np.linalg.norm(g[:, None] - g[nn], axis=-1)
        lp = np.linalg.norm(p[:, None] - p[nn], axis=-1)
        errs.append(np.abs(lp - lg).mean())
    return float(np.mean(errs))


def score(pred_joints, gt_joints, pred_vertices=None, gt_vertices=None) -> dict[str, float]:
    """All seven metrics; the vertex ones are NaN without vertices."""
    out = {"MPJPE": mpjpe(pred_joints, gt_joints), "PA-MPJPE": pa_mpjpe(pred_joints, gt_joints),
           "Acc": acc_error(pred_joints, gt_joints), "PA-Acc": pa_acc_error(pred_joints, gt_joints)}
    if pred_vertices is not None and gt_vertices is not None:
        out.update({"MPVD": mpjpe(pred_vertices, gt_vertices),
                    "PA-MPVD": pa_mpjpe(pred_vertices, gt_vertices),
                    "MDEL": mdel(pred_vertices, gt_vertices)})
    else:
        out.update({"MPVD": float("nan"), "PA-MPVD": float("nan"), "MDEL": float("nan")})
    return out


def table_header() -> str:
    return "| case | " + " | ".join(COLUMNS) + " |\n|---|" + "---:|" * len(COLUMNS)


def table_row(label: str, values: dict[str, float]) -> str:
    return f"| {label} | " + " | ".join(f"{values[c]:.4f}" for c in COLUMNS) + " |"


def score_files(pred_path, gt_path) -> dict[str, float]:
    with np.load(pred_path, allow_pickle=False) as p, np.load(gt_path, allow_pickle=False) as g:
        for key in ("joints", "vertices"):
            if key not in p or key not in g:
                raise KeyError(f"both files need the key {key!r} (SPEC section 7)")
        return score(p["joints"], g["joints"], p["vertices"], g["vertices"])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.metrics", description=__doc__.splitlines()[0])
    ap.add_argument("pred")
    ap.add_argument("gt")
    ap.add_argument("--label", default=None)
    ap.add_argument("--header", action="store_true", help="print the table header first")
    a = ap.parse_args(argv)
    if a.header:
        print(table_header())
    print(table_row(a.label or a.pred, score_files(a.pred, a.gt)))


if __name__ == "__main__":
    main()
