"""Fit the source refiner (``source_refiner.npz``, :mod:`nets.runtime.source_refine`) on fresh sequences.

    python -m nets.training.source_refiner --weights nets/weights/compact [--sequences 480] [--jobs 2] [--write]

The sequences are those of ``nets.training.height`` (:func:`nets.training.height.readings`): the training
clips played on fresh bodies of the whole phenotype space (the test bodies' boxes held out), scanned as
SPEC 6 scans are and read by the numpy runtime of the weights folder, without a source refiner; each frame's
smoothed SKR joints (what the refiner reads: after the lag smoother, before any joint filter) are paired with
the true ones. The refiner's two (22, 22) matrices are a ridge regression of the root-relative error on the
root-relative joints (x and y rows together, z rows apart), for each ridge weight given, scored by 5-fold
cross-validation over the training clips (every sequence of a clip in one fold) with the runtime's limit on
the move; the best is refitted on all of them. The refiner is tied to the SKR weights; it was fitted on the
readings of the folder's ``runtime.json`` (latency, scan points, readings), so a change there calls for a
refit. The readings are cached (``--data``, reused while the folder's weights and settings, ``--sequences``
and ``--seed`` are the same); ``--write`` puts the model in the weights folder, tied to its SKR (the runtime
refuses it otherwise). The table is printed and
written to ``--out``.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ..core.skeleton import JOINT_NAMES
from ..runtime.rest_refine import skr_key
from ..runtime.retargeter import WEIGHTS_DIR
from ..runtime.source_refine import SourceRefiner, correct
from .height import cached_readings

LAMBDAS = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2)
GROUPS = {"all joints": list(range(22)),
          "knees, ankles, feet": [JOINT_NAMES.index(f"{s}_{p}") for p in ("knee", "ankle", "foot") for s in ("left", "right")],
          "elbows, wrists": [JOINT_NAMES.index(f"{s}_{p}") for p in ("elbow", "wrist") for s in ("left", "right")]}


def frames_of(d: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The readings' frames that are there (not NaN padding): SKR's smoothed joints and the true ones
    (n, 22, 3), and each frame's clip (n,)."""
    S, T = np.asarray(d["smoothed"], np.float64), np.asarray(d["truth"], np.float64)
    ok = np.isfinite(S).all((2, 3)) & np.isfinite(T).all((2, 3))
    clip = np.broadcast_to(np.asarray(d["clip"])[:, None], ok.shape)
    return S[ok], T[ok], clip[ok]


def fit(S: np.ndarray, T: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Ridge regression of the root-relative error on the root-relative joints -> H, Z (22, 22): d_i = sum_k
    H_ik rel_k for x and y, Z for z (:func:`nets.runtime.source_refine.correct`); ``lam`` per row of data."""
    rel = S - S[:, :1]
    err = (T - T[:, :1]) - rel
    out = []
    for axes in ((0, 1), (2,)):
        A = rel[..., axes].transpose(0, 2, 1).reshape(-1, 22)           # (frames x axes, 22 joints)
        B = err[..., axes].transpose(0, 2, 1).reshape(-1, 22)
        C = np.linalg.solve(A.T @ A + lam * len(A) * np.eye(22), A.T @ B).T     # (i, k)
        C[0] = 0                                                        # the pelvis is not moved
        out.append(C)
    return out[0], out[1]


def errors(S: np.ndarray, T: np.ndarray) -> dict:
    """Mean root-relative joint error (m) over each group of joints."""
    e = np.linalg.norm((S - S[:, :1]) - (T - T[:, :1]), axis=-1)
    return {g: float(e[:, js].mean()) for g, js in GROUPS.items()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.training.source_refiner", description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=WEIGHTS_DIR / "compact")
    ap.add_argument("--sequences", type=int, default=480)
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--jobs", type=int, default=1, help="processes reading the sequences")
    ap.add_argument("--lambdas", type=float, nargs="+", default=list(LAMBDAS))
    ap.add_argument("--data", type=Path, default=Path("cache/source_readings.npz"),
                    help="the readings (.npz; built once, reused while the folder's weights, settings, "
                         "--sequences and --seed are the same)")
    ap.add_argument("--write", action="store_true", help="write source_refiner.npz into the weights folder")
    ap.add_argument("--out", type=Path, default=None, help="the report (markdown); default: print only")
    a = ap.parse_args(argv)
    if a.data.suffix != ".npz":
        ap.error("--data must name an .npz file")
    if a.sequences < 10:
        ap.error("--sequences must be at least 10 (five folds of cross-validation)")
    t0 = time.time()
    d, cached = cached_readings(a.data, a.weights, a.sequences, a.seed, a.jobs, source_refiner=False,
                                need=("truth", "smoothed", "clip"))
    S, T, clip = frames_of(d)
    fold = np.unique(clip, return_inverse=True)[1] % 5
    cv = {}
    for lam in a.lambdas:
        R = np.empty_like(S)
        for f in range(5):
            H, Z = fit(S[fold != f], T[fold != f], lam)
            R[fold == f] = S[fold == f] + correct(H, Z, S[fold == f])
        cv[lam] = R
    best = min(cv, key=lambda lam: errors(cv[lam], T)["all joints"])
    H, Z = fit(S, T, best)
    if a.write:
        path = a.weights / "source_refiner.npz"
        np.savez(path, horizontal=H, vertical=Z, skr=np.array(skr_key(a.weights / "skr.safetensors")))
        SourceRefiner(path, a.weights / "skr.safetensors")          # it loads
        print(f"wrote {path}")
    rows = [("SKR's joints as smoothed", errors(S, T))]
    rows += [(f"refined, ridge {lam:g} (5-fold over the clips)", errors(R, T)) for lam, R in cv.items()]
    cols = list(GROUPS)
    lines = ["## The source refiner (source_refiner.npz) on fresh sequences", "",
             f"Command: `python -m nets.training.source_refiner --weights {a.weights} --sequences {a.sequences} "
             f"--seed {a.seed} --lambdas {' '.join(f'{x:g}' for x in a.lambdas)}{' --write' if a.write else ''}`; "
             f"SKR `{skr_key(a.weights / 'skr.safetensors')[:16]}`; {len(S)} frames of {a.sequences} sequences "
             f"of {len(np.unique(clip))} clips (reading them took {float(d['build_s']):.0f} s with {int(d['jobs'])} processes"
             f"{', cached from an earlier run' if cached else ''}), {time.time() - t0:.0f} s in all. "
             f"Mean root-relative joint error (m), source scale. Chosen: ridge {best:g} (the smallest "
             f"cross-validated error over all joints).", "",
             "| reading | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    lines += [f"| {r} | " + " | ".join(f"{e[c]:.4f}" for c in cols) + " |" for r, e in rows]
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out:
        a.out.write_text(text)


if __name__ == "__main__":
    main()
