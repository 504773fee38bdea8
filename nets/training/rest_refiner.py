"""Fit the T-pose refiner (``rest_refiner.npz``, :mod:`nets.runtime.rest_refine`) on fresh Anny bodies.

    python -m nets.training.rest_refiner --weights nets/weights/compact [--bodies 1600] [--write]

Fresh bodies are drawn from the whole phenotype space (the arcsine law of the SKR pool's ``--corners``, a
seed of their own, the test bodies' boxes held out: ``nets.engine.pool.sample_phenotypes``) and read as the
runtime reads a target: ``target_samples`` samples of ``target_points`` points (``runtime.json``), surface
samples of the mesh for a share of the bodies and bare vertex subsets (a point-cloud target) for the rest,
through SKR without a refiner. A ridge regression of SKR's error (in units of the body's height, in the frame
the skeleton faces) on the T-pose features is fitted for each ridge weight given, scored by 5-fold
cross-validation over the bodies, and the best is refitted on all of them. It is scored on the validation
cases' targets too (``cache/valset``, as the runtime reads them; skipped when there are none). The readings are
cached (``cache/rest_readings_<SKR hash>_<points>x<samples>_<bodies>_<seed>_<surface share>.npz``); ``--write``
puts the model in the weights folder, tied to that SKR and that reading (the runtime refuses it otherwise).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ..core.inputs import load_points_file
from ..runtime import networks
from ..runtime.rest_refine import FEATURES, RestRefiner, corrections, skr_key, tpose_features
from ..runtime.retargeter import TARGET_SAMPLES, WEIGHTS_DIR, leg_length, skeleton_of, target_clouds
from ..runtime.weights import load

LAMBDAS = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0)


def _settings(folder: Path) -> tuple[int, int]:
    s = json.loads((folder / "runtime.json").read_text()) if (folder / "runtime.json").exists() else {}
    P, cfg = load(folder, "skr")
    return int(s.get("target_points", cfg["points"])), int(s.get("target_samples", TARGET_SAMPLES))


def read_target(skr, V, faces, n_points: int, samples: int) -> tuple:
    """One T-pose read as the runtime reads a target: (features, height, turn, SKR's joints)."""
    clouds = target_clouds(V, faces, n_points, samples)
    J = skeleton_of(skr, clouds)
    x, _, h, R = tpose_features(np.concatenate(clouds), J)
    return x, h, R, J


def read_bodies(folder: Path, n: int, seed: int, surface_share: float = 0.5) -> dict:
    """n fresh bodies read by SKR as the runtime reads a target: features (n, FEATURES), heights (n,), turns
    (n, 2, 2), SKR's joints and the true ones (n, 22, 3), and which were read from surface samples (n,)."""
    from ..engine.bodies import cache_dir, make_bodies
    from ..engine.pool import sample_phenotypes
    n_points, samples = _settings(folder)
    key = skr_key(folder / "skr.safetensors")[:16]
    f = cache_dir() / f"rest_readings_{key}_{n_points}x{samples}_{n}_{seed}_{surface_share}.npz"
    if f.exists():
        with np.load(f, allow_pickle=False) as d:
            return {**{k: d[k] for k in d.files}, "cached": True}
    skr = networks.SKR(*load(folder, "skr"))
    rng = np.random.default_rng(seed)
    ph = sample_phenotypes(n, rng, corners=True)
    surface = rng.random(n) < surface_share
    out = {k: [] for k in ("features", "heights", "turns", "skr", "true")}
    t0 = time.time()
    for s in range(0, n, 16):
        for i, b in enumerate(make_bodies(ph[s:s + 16]), s):
            for k, v in zip(out, (*read_target(skr, b.vertices, b.faces if surface[i] else None, n_points, samples),
                                  b.rest_joints)):
                out[k].append(v)
        print(f"  {min(s + 16, n)}/{n} bodies read, {time.time() - t0:.0f} s", flush=True)
    d = {k: np.asarray(v) for k, v in out.items()}
    d["surface"] = surface
    d["seconds"] = np.array(time.time() - t0)
    np.savez(f, **d)
    return {**d, "cached": False}


def targets(d: dict) -> np.ndarray:
    """SKR's errors (n, 66) in units of each body's height, turned into the frame its skeleton faces."""
    e = (d["true"] - d["skr"]).astype(np.float64) / d["heights"][:, None, None]
    xy = np.einsum("nij,nkj->nki", d["turns"], e[..., :2])
    return np.concatenate([xy, e[..., 2:]], -1).reshape(len(e), 66)


def fit(X: np.ndarray, Y: np.ndarray, lam: float) -> dict:
    """Ridge regression on standardised features (the bias not penalised) -> the arrays of rest_refiner.npz."""
    mean, scale = X.mean(0), X.std(0) + 1e-6
    Z = (X - mean) / scale
    W = np.linalg.solve(Z.T @ Z + lam * np.eye(X.shape[1]), Z.T @ (Y - Y.mean(0)))
    return {"mean": mean, "scale": scale, "weights": W, "bias": Y.mean(0)}


def refined(model: dict, d: dict, idx=slice(None)) -> np.ndarray:
    """The refined joints (n, 22, 3) of readings d (what :class:`RestRefiner` computes, from its features)."""
    return d["skr"][idx] + corrections(model, d["features"][idx], d["heights"][idx], d["turns"][idx])


def errors(J: np.ndarray, T: np.ndarray) -> dict:
    e = np.linalg.norm(J - T, axis=-1)
    return {"rest joints: mean (m)": float(e.mean()), "rest joints: worst joint, mean over bodies (m)": float(e.max(1).mean()),
            "leg length: relative error": float(np.abs(leg_length(J) / leg_length(T) - 1).mean()),
            "pelvis height: relative error": float(np.abs(J[:, 0, 2] / T[:, 0, 2] - 1).mean())}


def valset_targets(folder: Path) -> tuple[dict, list[str]]:
    """The validation cases' targets read as the runtime reads them (their .ply meshes), with their truth."""
    from ..engine.bodies import cache_dir
    skr = networks.SKR(*load(folder, "skr"))
    n_points, samples = _settings(folder)
    out = {k: [] for k in ("features", "heights", "turns", "skr", "true")}
    names = []
    folder_v = cache_dir() / "valset"
    for case in sorted(p for p in (folder_v.iterdir() if folder_v.exists() else []) if (p / "target.ply").exists()):
        V, F = load_points_file(case / "target.ply")
        with np.load(case / "gt.npz") as g:
            T = g["rest_joints"]
        for k, v in zip(out, (*read_target(skr, V, F, n_points, samples), T)):
            out[k].append(v)
        names.append(case.name)
    return {k: np.asarray(v) for k, v in out.items()}, names


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.training.rest_refiner", description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=WEIGHTS_DIR / "compact", help="the weights folder (its SKR)")
    ap.add_argument("--bodies", type=int, default=1600)
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--surface-share", type=float, default=0.5, help="bodies read from surface samples (the rest "
                    "from vertex subsets)")
    ap.add_argument("--lambdas", type=float, nargs="+", default=list(LAMBDAS))
    ap.add_argument("--write", action="store_true", help="write rest_refiner.npz into the weights folder")
    ap.add_argument("--out", type=Path, default=None, help="the report (markdown); default: print only")
    a = ap.parse_args(argv)
    t0 = time.time()
    d = read_bodies(a.weights, a.bodies, a.seed, a.surface_share)
    assert d["features"].shape[1] == FEATURES
    X, Y = d["features"], targets(d)
    folds = np.array_split(np.random.default_rng(0).permutation(len(X)), 5)
    cv = {}
    for lam in a.lambdas:
        J = np.empty_like(d["skr"], dtype=np.float64)
        for te in folds:
            tr = np.setdiff1d(np.arange(len(X)), te)
            J[te] = refined(fit(X[tr], Y[tr], lam), d, te)
        cv[lam] = J
    best = min(cv, key=lambda lam: errors(cv[lam], d["true"])["rest joints: mean (m)"])
    model = fit(X, Y, best)
    if a.write:
        n_points, samples = _settings(a.weights)
        np.savez(a.weights / "rest_refiner.npz", **{k: np.asarray(v, np.float64) for k, v in model.items()},
                 skr=np.array(skr_key(a.weights / "skr.safetensors")), points=np.array(n_points),
                 samples=np.array(samples))
        RestRefiner(a.weights / "rest_refiner.npz", a.weights / "skr.safetensors", (n_points, samples))   # it loads
        print(f"wrote {a.weights / 'rest_refiner.npz'}")
    v, names = valset_targets(a.weights)
    rows = [("SKR alone", "fresh bodies", errors(d["skr"], d["true"]))]
    for kind, sel in (("surface samples", d["surface"]), ("vertex subsets", ~d["surface"])):
        rows.append(("SKR alone", f"fresh bodies, {kind}", errors(d["skr"][sel], d["true"][sel])))
    for lam, J in cv.items():
        rows.append((f"refined, ridge {lam:g} (5-fold cross-validated)", "fresh bodies", errors(J, d["true"])))
        if lam == best:
            for kind, sel in (("surface samples", d["surface"]), ("vertex subsets", ~d["surface"])):
                rows.append((f"refined, ridge {lam:g} (5-fold cross-validated)", f"fresh bodies, {kind}",
                             errors(J[sel], d["true"][sel])))
    if names:
        rows.append(("SKR alone", f"validation targets ({len(names)})", errors(v["skr"], v["true"])))
        rows.append((f"refined, ridge {best:g} (fitted on all fresh bodies)", f"validation targets ({len(names)})",
                     errors(refined(model, v), v["true"])))
    key = skr_key(a.weights / "skr.safetensors")[:16]
    cols = list(rows[0][2])
    lines = ["## The T-pose refiner (rest_refiner.npz) on fresh bodies and the validation targets", "",
             f"Command: `python -m nets.training.rest_refiner --weights {a.weights} --bodies {a.bodies} --seed {a.seed} "
             f"--surface-share {a.surface_share} --lambdas {' '.join(f'{x:g}' for x in a.lambdas)}"
             f"{' --write' if a.write else ''}`; SKR `{key}`; {a.bodies} fresh bodies "
             f"({int(d['surface'].sum())} read from surface samples, the rest from vertex subsets; reading them "
             f"took {float(d.get('seconds', np.nan)):.0f} s{', cached from an earlier run' if d['cached'] else ''}), "
             f"{time.time() - t0:.0f} s in all. Chosen: ridge {best:g} (the smallest cross-validated mean rest-joint error).", "",
             "| reading | bodies | " + " | ".join(cols) + " |", "|---|---|" + "---:|" * len(cols)]
    lines += [f"| {r} | {b} | " + " | ".join(f"{e[c]:.4f}" for c in cols) + " |" for r, b, e in rows]
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out:
        a.out.write_text(text)


if __name__ == "__main__":
    main()
