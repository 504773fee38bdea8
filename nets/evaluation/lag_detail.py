"""What the lag smoother takes off the true motion, and whether SKR's readings hold it: a measurement.

    python -m nets.evaluation.lag_detail [--weights nets/weights/compact] [--sequences 320] [--bent 80] [--jobs 2]

The runtime smooths SKR's chosen readings over a fixed lag (``runtime.json``'s ``latency``: a local quadratic
fit over the frames t - latency .. t + latency, :class:`nets.core.filters.LagSmoother`). The fit takes SKR's
jitter off, and with it the fast part of the true motion (a foot strike, a hand's turn): passing the true
joints through the runtime's smoothers already costs the adults' test cases most of their Acc
(``docs/eval_compact.md``, the error budget). Could a learned smoother give that part back? Only if the raw
readings of the window still carry it. This measures that, on fresh sequences (the training clips played on
fresh bodies of the whole phenotype space, scanned as SPEC 6 scans are and read by the numpy runtime of the
weights folder, :func:`nets.training.height.fresh_sequences`, each frame's chosen reading taken as it enters
the lag smoother, with the true joints):

- the *detail* d_t = x_t - fit(x)_t of the true joints x (what the fit removes from the truth), in the fitted
  skeleton's own frame (pelvis at the origin, facing turned away, divided by its RMS joint distance);
- predicted from the raw readings of the same window (2 latency + 1 frames, each less the fitted frame, in that
  frame: nothing later than the runtime already waits for) by a ridge map and by an MLP (torch, AdamW, a
  one-cycle schedule), both fitted with every frame also mirrored, on the sequences of four fifths of the
  training clips and scored on the others (every sequence of a clip on one side);
- the share of the detail's variance each leaves unexplained on the held-out sequences, and the joints'
  root-relative Acc and MPJPE there: the fit of the readings as the runtime has it, with each prediction added,
  and with the true detail added (what a perfect predictor would reach).

The table is printed and written to ``--out``. The readings are cached (``--data``, reused while the folder's
weights and settings, ``--sequences`` and ``--seed`` are the same).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ..core.filters import LagSmoother
from ..core.skeleton import MIRROR
from ..runtime.source_refine import canonical
from .metrics import acc_error, mpjpe
from ..training.height import BEND, map_chunks

CHUNK = 8           # sequences drawn from one random stream (as nets.training.height's)
FRAMES = 120        # frames of each sequence at most


def _read_chunk(folder: Path, n: int, seed: int, chunk: int, frames: int, bent: bool) -> dict:
    """``n`` sequences of the random stream (seed, chunk): the readings entering the lag smoother (T, 22, 3) and
    the true joints, NaN after a short clip's end."""
    from ..runtime import Retargeter
    from ..training.height import fresh_sequences
    out = {"raw": [], "truth": [], "clip": []}
    pad = lambda a: np.concatenate([a, np.full((frames - len(a),) + a.shape[1:], np.nan)])
    for A, B, ci, posed, scans in fresh_sequences(n, seed, chunk, frames, bent):
        r = Retargeter(B.vertices, B.faces, weights_dir=folder)
        r.reset()
        seen, push = [], r.smoother.push
        r.smoother.push = lambda f: (seen.append(np.array(f, np.float64).reshape(-1, 22, 3)), push(f))[1]
        r.push(scans)
        r.finish(vertices=False)
        raw = np.concatenate(seen)
        if len(raw) != len(scans):
            raise RuntimeError(f"{len(raw)} readings for {len(scans)} scans")
        out["raw"].append(pad(raw))
        out["truth"].append(pad(posed.joints.astype(np.float64)))
        out["clip"].append(ci)
    return {k: np.asarray(v) for k, v in out.items()}


def readings(folder: Path, n: int, seed: int, jobs: int = 1, bent: bool = False, frames: int = FRAMES) -> dict:
    chunks = [(folder, min(CHUNK, n - s), seed, c, frames, bent) for c, s in enumerate(range(0, n, CHUNK))]
    parts = map_chunks(_read_chunk, chunks, jobs, lambda parts: sum(len(p["clip"]) for p in parts), n)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def cached(path: Path, folder: Path, n: int, seed: int, jobs: int, bent: bool) -> dict:
    """The readings from ``path`` if it holds these (weights, settings, n, seed, bent), else read and saved."""
    from ..training.height import weights_id
    key = f"{weights_id(folder)}_{n}_{seed}_{FRAMES}" + (f"_bent{BEND[0]:g}-{BEND[1]:g}" if bent else "")
    if path.exists():
        with np.load(path, allow_pickle=False) as f:
            d = {k: f[k] for k in f.files}
        if str(d.get("key")) == key:
            return d
        print(f"{path} holds other readings ({d.get('key')}): reading again ({key})")
    t0 = time.time()
    d = readings(folder, n, seed, jobs, bent)
    d["key"], d["build_s"] = np.array(key), np.float64(time.time() - t0)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **d)
    return d


def windows(raw: np.ndarray, truth: np.ndarray, lag: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sequences (n, T, 22, 3) (NaN after each one's end) -> the windows (m, 2 lag + 1, 22, 3) of the readings and
    of the truth around every frame that has a whole window, and (m, 2) its sequence and frame."""
    X, Y, meta = [], [], []
    for s in range(len(raw)):
        T = int(np.isfinite(raw[s]).all((1, 2)).sum())
        for t in range(lag, T - lag):
            X.append(raw[s, t - lag:t + lag + 1])
            Y.append(truth[s, t - lag:t + lag + 1])
            meta.append((s, t))
    return np.asarray(X), np.asarray(Y), np.asarray(meta).reshape(-1, 2)


def canonical_windows(Xw: np.ndarray, Yw: np.ndarray, coef: np.ndarray) -> dict:
    """The fit of each window's readings and of its truth at the middle frame (``coef``, the lag smoother's
    weights), the fitted skeleton's frame (turn R (m, 3, 3), size (m, 1, 1)), the readings less the fit in it
    (x (m, 2 lag + 1, 22, 3)) and the truth's detail in it (y (m, 22, 3)) and in metres, world frame (detail)."""
    fit = np.tensordot(coef, Xw, axes=([0], [1]))
    detail = Yw[:, len(coef) // 2] - np.tensordot(coef, Yw, axes=([0], [1]))
    _, R, size = canonical(fit)        # the source refiner's frame: the facing turned away, the RMS joint distance
    Rt = np.swapaxes(R, 1, 2)
    x = ((Xw - fit[:, None]) @ Rt[:, None]) / size[:, None]
    return {"fit": fit, "R": R, "size": size, "x": x, "y": (detail @ Rt) / size, "detail": detail,
            "truth": Yw[:, len(coef) // 2]}


def mirrored(a: np.ndarray) -> np.ndarray:
    """Skeletons (..., 22, 3) in their own frame (left-right along X) mirrored: X negated, left and right swapped."""
    a = a[..., list(MIRROR), :].copy()
    a[..., 0] *= -1
    return a


def ridge(X: np.ndarray, Y: np.ndarray, lam: float) -> np.ndarray:
    """The least-squares map (with a column of ones) of X (m, k) to Y (m, o), ridge ``lam`` per sample."""
    Xo = np.concatenate([X, np.ones((len(X), 1))], 1)
    return np.linalg.solve(Xo.T @ Xo + lam * len(X) * np.eye(Xo.shape[1]), Xo.T @ Y)


def mlp(X: np.ndarray, Y: np.ndarray, hidden: int, epochs: int, seed: int = 0):
    """An MLP (two hidden ReLU layers) fitted to Y from X (torch, AdamW, one-cycle schedule, inputs scaled by
    their spread); returns the function that predicts."""
    import torch
    torch.manual_seed(seed)
    Xt, Yt = torch.tensor(X, dtype=torch.float32), torch.tensor(Y, dtype=torch.float32)
    scale = Xt.std(0, keepdim=True) + 1e-6
    net = torch.nn.Sequential(torch.nn.Linear(X.shape[1], hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, hidden),
                              torch.nn.ReLU(), torch.nn.Linear(hidden, Y.shape[1]))
    batch = 256
    steps = epochs * max(1, len(Xt) // batch)
    opt = torch.optim.AdamW(net.parameters(), 1e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 1e-3, total_steps=steps)
    for _ in range(epochs):
        perm = torch.randperm(len(Xt))
        for i in range(max(1, len(Xt) // batch)):
            b = perm[i * batch:(i + 1) * batch]
            loss = ((net(Xt[b] / scale) - Yt[b]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()

    def predict(Xq):
        with torch.no_grad():
            return net(torch.tensor(Xq, dtype=torch.float32) / scale).numpy().astype(np.float64)
    return predict


def scores(c: dict, meta: np.ndarray, y_hat: np.ndarray) -> tuple[float, float, float]:
    """The unexplained share of the detail's variance, and the mean over sequences of the root-relative Acc and the
    MPJPE of the fit plus the predicted detail y_hat (m, 22, 3) (in the fitted skeleton's frame)."""
    unexplained = float(((c["y"] - y_hat) ** 2).sum() / (c["y"] ** 2).sum())
    joints = (y_hat * c["size"]) @ c["R"] + c["fit"]
    rel = lambda a: a - a[:, :1]
    acc, err = [], []
    for s in np.unique(meta[:, 0]):
        sel = meta[:, 0] == s
        if sel.sum() >= 3:
            acc.append(acc_error(rel(joints[sel]), rel(c["truth"][sel])))
            err.append(mpjpe(joints[sel], c["truth"][sel]))
    return unexplained, float(np.mean(acc)), float(np.mean(err))


def measure(data: dict, lag: int, width: float | None, held_share: float = 0.2, seed: int = 0, lam: float = 1e-3,
            hidden: int = 256, epochs: int = 20) -> tuple[list, dict]:
    """The table's rows (name, unexplained share, Acc, MPJPE) on the held-out clips' sequences of ``data`` (the
    readings of one or more files, concatenated), and the sample counts."""
    coef = LagSmoother(lag, width=width).coefficients(lag, lag)
    Xw, Yw, meta = windows(data["raw"], data["truth"], lag)
    c = canonical_windows(Xw, Yw, coef)
    clips = np.unique(data["clip"])
    held = np.random.default_rng(seed).choice(clips, max(1, int(round(held_share * len(clips)))), replace=False)
    te = np.isin(data["clip"][meta[:, 0]], held)
    tr = ~te
    X = c["x"].reshape(len(Xw), -1)
    Xtr = np.concatenate([X[tr], mirrored(c["x"][tr]).reshape(int(tr.sum()), -1)])
    Ytr = np.concatenate([c["y"][tr].reshape(-1, 66), mirrored(c["y"][tr]).reshape(-1, 66)])
    ct = {k: v[te] for k, v in c.items()}
    Xte = np.concatenate([X[te], np.ones((int(te.sum()), 1))], 1)
    rows = [("the fit of the readings (the runtime's lag smoother)", *scores(ct, meta[te], np.zeros_like(ct["y"]))),
            ("the fit plus the ridge map's detail", *scores(ct, meta[te], (Xte @ ridge(Xtr, Ytr, lam)).reshape(-1, 22, 3))),
            ("the fit plus the MLP's detail", *scores(ct, meta[te], mlp(Xtr, Ytr, hidden, epochs, seed)(X[te]).reshape(-1, 22, 3))),
            ("the fit plus the true detail (a perfect predictor)", *scores(ct, meta[te], ct["y"]))]
    counts = {"train": int(tr.sum()), "held": int(te.sum()), "held_sequences": int(len(np.unique(meta[te, 0]))),
              "held_clips": int(len(held)), "clips": int(len(clips)),
              "detail_rms_m": float(np.sqrt((ct["detail"] ** 2).sum(-1).mean()))}
    return rows, counts


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.evaluation.lag_detail", description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=Path("nets/weights/compact"))
    ap.add_argument("--sequences", type=int, default=320)
    ap.add_argument("--bent", type=int, default=80)
    ap.add_argument("--seed", type=int, default=31)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--data", type=Path, default=Path("cache/lag_readings.npz"))
    ap.add_argument("--out", type=Path, default=Path("docs/lag_detail.md"))
    ap.add_argument("--read-only", action="store_true", help="read (or find) the readings, fit nothing")
    a = ap.parse_args(argv)
    up = cached(a.data, a.weights, a.sequences, a.seed, a.jobs, False)
    bent = cached(a.data.with_name(a.data.stem + "_bent.npz"), a.weights, a.bent, a.seed + 1, a.jobs, True) \
        if a.bent else None
    print(f"readings: {len(up['clip'])} sequences ({float(up['build_s']):.0f} s)"
          + (f", {len(bent['clip'])} bent ({float(bent['build_s']):.0f} s)" if bent is not None else ""), flush=True)
    if a.read_only:
        return
    settings = json.loads((a.weights / "runtime.json").read_text())
    lag, width = int(settings.get("latency", 0)), settings.get("latency_width")
    if lag < 1:
        raise SystemExit(f"{a.weights / 'runtime.json'}: latency {lag}: no lag smoother to measure")
    sets = [("upright sequences", up)] + ([("bent-leg sequences", bent)] if bent is not None else [])
    if bent is not None:       # both files together (a clip's upright and bent sequences on one side), then each
                               # file alone, each set split by clip on its own (the same seed)
        both = {k: np.concatenate([up[k], bent[k]]) for k in ("raw", "truth", "clip")}
        sets = [("all sequences", both)] + sets
    lines = [f"## The detail the lag smoother takes off the true motion, and the readings\n",
             f"Command: `python -m nets.evaluation.lag_detail --weights {a.weights} --sequences {a.sequences} "
             f"--bent {a.bent} --seed {a.seed}`; the lag smoother of `runtime.json` (latency {lag}, width {width}); "
             "held-out clips: a fifth of each set's training clips (seed 0; each set split on its own), every sequence of a clip "
             "on one side; the maps "
             "fitted on the others' frames, each also mirrored. *Unexplained*: the share of the true detail's variance "
             "(x_t - fit(x)_t, in the fitted skeleton's frame) left after adding the prediction; Acc and MPJPE: the "
             "joints' root-relative Acc and their MPJPE (metres), means over the held-out sequences.\n"]
    for name, d in sets:
        t0 = time.time()
        rows, n = measure(d, lag, width)
        lines += [f"### {name}: {n['held_sequences']} held-out sequences ({n['held']} frames with a whole window, "
                  f"{n['held_clips']} of {n['clips']} clips), fitted on {n['train']} frames; the true detail's RMS "
                  f"{n['detail_rms_m']:.4f} m a joint\n",
                  "| joints | unexplained | Acc | MPJPE |", "|---|---:|---:|---:|"]
        lines += [f"| {r[0]} | {r[1]:.3f} | {r[2]:.5f} | {r[3]:.5f} |" for r in rows]
        lines.append("")
        print("\n".join(lines[-len(rows) - 4:]) + f"({time.time() - t0:.0f} s)", flush=True)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
