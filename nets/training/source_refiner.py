"""Fit the source refiner (``source_refiner.npz``, :mod:`nets.runtime.source_refine`) on fresh sequences.

    python -m nets.training.source_refiner --weights nets/weights/compact [--sequences 1440] [--bent 480] [--jobs 2] [--write]

The sequences are those of ``nets.training.height`` (:func:`nets.training.height.readings`): the training
clips played on fresh bodies of the whole phenotype space (the test bodies' boxes held out), scanned as
SPEC 6 scans are and read by the numpy runtime of the weights folder, without a source refiner; each frame's
smoothed SKR joints (what the refiner reads: after the lag smoother, before any joint filter) are paired with
the true ones. The refiner's MLP is trained (torch, AdamW, a cosine schedule, dropout) to give the
root-relative error in the skeleton's own frame (:func:`nets.runtime.source_refine.canonical`), each frame
also mirrored left to right (the refiner should not prefer a side). It is first fitted on the sequences of
four fifths of the training clips and scored on the others (every sequence of a clip on one side), with the
runtime's limit on the move, against SKR's joints as they are; then fitted again on all of them, which is the
one written. The refiner is tied to the SKR weights; it was fitted on the readings of the folder's
``runtime.json`` (latency, its width, scan points, readings), so a change there calls for a refit. The
readings are cached (``--data``, reused while the folder's weights and settings, ``--sequences`` and
``--seed`` are the same); ``--write`` puts the model in the weights folder, tied to its SKR (the runtime
refuses it otherwise). The table is printed and written to ``--out``.

``--window 1 2 4 8`` fits a temporal refiner: beside each frame's smoothed joints it reads those of the
frames 1, 2, 4 and 8 before it (each skeleton's joints less the frame's own, in the frame's turn and units:
:func:`nets.runtime.source_refine.canonical`), so it sees how the body moves as well as where it is, with no
more latency (the frames are already out of the lag smoother). The table's Acc column is the refined joints'
acceleration error, measured from the pelvis.

``--join A.npz B.npz`` fits nothing: it writes into the weights folder one refiner whose correction is the
mean of those files' (all fitted for the folder's SKR), an ensemble of a per-frame and a temporal refiner,
say; the runtime averages the MLPs' corrections.

``--bent N`` adds N more sequences whose legs are bent more (``nets.training.height.BEND``; a crouched walk,
run or jump, which the training clips hardly show and SKR reads with the knees too straight), read into a
second file (``--data``'s name + ``_bent``, seed ``--seed`` + 1); they are split by clip with the others, and
the table shows the held-out clips' upright and bent sequences apart.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from ..core.skeleton import JOINT_NAMES, MIRROR
from ..runtime.point_refine import FIRST, SECOND
from ..runtime.rest_refine import skr_key
from ..runtime.retargeter import WEIGHTS_DIR
from ..runtime.source_refine import IN, SourceRefiner, canonical, correct, past_frames
from .height import cached_readings

GROUPS = {"all joints": list(range(22)),
          "knees, ankles, feet": [JOINT_NAMES.index(f"{s}_{p}") for p in ("knee", "ankle", "foot") for s in ("left", "right")],
          "elbows, wrists": [JOINT_NAMES.index(f"{s}_{p}") for p in ("elbow", "wrist") for s in ("left", "right")]}
HIDDEN, EPOCHS, DROPOUT, LR, DECAY, BATCH = 512, 40, 0.2, 1e-3, 1e-4, 256


def frames_of(d: dict, window=()) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The readings' frames that are there (not NaN padding): SKR's smoothed joints and the true ones
    (n, 22, 3), each frame's clip (n,), and the smoothed joints ``window`` frames before each frame of its
    sequence as a temporal refiner reads them (:func:`nets.runtime.source_refine.past_frames`; (k, n, 22, 3)),
    and each frame's sequence (n,; a sequence's frames in order, one after another)."""
    S, T = np.asarray(d["smoothed"], np.float64), np.asarray(d["truth"], np.float64)
    ok = np.isfinite(S).all((2, 3)) & np.isfinite(T).all((2, 3))
    clip = np.broadcast_to(np.asarray(d["clip"])[:, None], ok.shape)
    # a sequence's frames are there from its first on (the padding is at the end), so its earlier frames are too
    P = np.concatenate([past_frames(S[i], window)[:, ok[i]] for i in range(len(S))], 1) if len(window) \
        else np.empty((0, int(ok.sum()), 22, 3))
    seq = np.broadcast_to(np.arange(len(S))[:, None], ok.shape)
    return S[ok], T[ok], clip[ok], P, seq[ok]


def targets(S: np.ndarray, T: np.ndarray, P: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The MLP's inputs (n, 63 + 66 k) and targets (n, 63): SKR's joints (and the earlier frames' ``P``, (k, n,
    22, 3)) and the root-relative error (the true joints from the true pelvis, minus SKR's from its pelvis), both
    in the frame and units of SKR's skeleton."""
    x, R, size = canonical(S, P)
    err = (T - T[:, :1]) - (S - S[:, :1])
    y = np.einsum("nij,nkj->nki", R, err[:, 1:]) / size
    return x, y.reshape(len(S), IN)


def mirrored(a: np.ndarray) -> np.ndarray:
    """(n, 63 + 66 k) of joints 1..21 in the skeleton's frame (left-right axis +X), then k blocks of all 22
    joints' moves (:func:`canonical`) -> their mirror image (x -> -x, left and right swapped); the mirrored
    skeleton's left-right axis is +X again."""
    flip = [-1.0, 1.0, 1.0]
    if not len(a):
        return a.copy()
    j = np.concatenate([np.zeros((len(a), 1, 3)), a[:, :IN].reshape(-1, 21, 3)], 1)[:, list(MIRROR)] * flip
    moves = a[:, IN:].reshape(len(a), -1, 22, 3)[:, :, list(MIRROR)] * flip
    return np.concatenate([j[:, 1:].reshape(len(a), IN), moves.reshape(len(a), -1)], 1)


def train(S: np.ndarray, T: np.ndarray, seed: int = 0, hidden: int = HIDDEN, epochs: int = EPOCHS,
          dropout: float = DROPOUT, log=print, P: np.ndarray | None = None) -> list:
    """The refiner's layers [(weight (in, out), bias (out,))] fitted to the frames S, T (n, 22, 3) (and, for a
    temporal refiner, their earlier frames P, (k, n, 22, 3))."""
    import torch
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    x, y = targets(S, T, P)
    x, y = np.concatenate([x, mirrored(x)]), np.concatenate([y, mirrored(y)])
    X, Y = torch.tensor(x, dtype=torch.float32), torch.tensor(y, dtype=torch.float32)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], hidden), torch.nn.ReLU(), torch.nn.Dropout(dropout),
                              torch.nn.Linear(hidden, hidden), torch.nn.ReLU(), torch.nn.Dropout(dropout),
                              torch.nn.Linear(hidden, IN))
    with torch.no_grad():       # it starts as no correction at all
        net[-1].weight.zero_()
        net[-1].bias.zero_()
    opt = torch.optim.AdamW(net.parameters(), LR, weight_decay=DECAY)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    t0 = time.time()
    for ep in range(epochs):
        net.train()
        order = torch.from_numpy(rng.permutation(len(X)))
        total = 0.0
        for b in range(0, len(X), BATCH):
            i = order[b:b + BATCH]
            loss = ((net(X[i]) - Y[i]) ** 2).sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(i)
        sched.step()
        if ep % 10 == 9 or ep == epochs - 1:
            log(f"  epoch {ep + 1}/{epochs}: loss {total / len(X):.5f}, {time.time() - t0:.0f} s")
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    return [(m.weight.detach().double().numpy().T.copy(), m.bias.detach().double().numpy().copy()) for m in lin]


def errors(S: np.ndarray, T: np.ndarray, seq: np.ndarray | None = None) -> dict:
    """Mean root-relative joint error (m) over each group of joints, and with ``seq`` (each frame's sequence,
    a sequence's frames one after another, in order) the root-relative joints' Acc error (m/frame^2, SPEC 8's
    Acc of every joint measured from the pelvis)."""
    rel, true = S - S[:, :1], T - T[:, :1]
    e = np.linalg.norm(rel - true, axis=-1)
    out = {g: float(e[:, js].mean()) for g, js in GROUPS.items()}
    if seq is None:
        return out
    acc = lambda x: x[2:] - 2 * x[1:-1] + x[:-2]
    inside = seq[2:] == seq[:-2]
    out["Acc"] = float(np.linalg.norm(acc(rel) - acc(true), axis=-1)[inside].mean())
    return out


def member_arrays(layers: list, window=(), prefix: str = "") -> dict:
    """One MLP's arrays as a refiner file names them (``prefix`` + w0 ... b2, and window for a temporal one)."""
    out = {f"{prefix}{k}{i}": a.astype(np.float32) for i, wb in enumerate(layers) for k, a in zip("wb", wb)}
    if len(window):
        out[f"{prefix}window"] = np.asarray(window, np.int64)
    return out


def save(path: Path, layers: list, skr_file: Path, window=()) -> None:
    np.savez(path, skr=np.array(skr_key(skr_file)), **member_arrays(layers, window))
    drop_point_refiner(Path(path).parent)


def drop_point_refiner(folder: Path) -> None:
    """A new source refiner in ``folder``: the point refiner there read the one before (the runtime would refuse
    it), so it is removed, with a word on fitting it again."""
    for pr, stage in ((folder / FIRST, ""), (folder / SECOND, " --stage 2")):
        if pr.exists():
            pr.unlink()
            print(f"removed {pr} (fitted after the source refiner replaced): python -m nets.training.point_refiner "
                  f"--weights {folder}{stage} --write fits it again")


def join(paths: list, out: Path, skr_file: Path) -> int:
    """Write to ``out`` one source refiner whose correction is the mean of the MLPs of the refiner files
    ``paths`` (each fitted for ``skr_file``'s SKR; all read before ``out`` is written, so it may be one of
    them); the number of MLPs."""
    arrays, n = {}, 0
    for path in paths:
        for layers, window in SourceRefiner(path, skr_file).members:
            arrays.update(member_arrays(layers, window, f"m{n}_" if n else ""))
            n += 1
    out = Path(out)
    part = out.with_name(out.stem + ".part.npz")       # written and checked beside it, then moved over it, so
    try:                                                # a failure leaves the refiner that was there
        np.savez(part, skr=np.array(skr_key(skr_file)), **arrays)
        SourceRefiner(part, skr_file)           # it loads
        os.replace(part, out)
        drop_point_refiner(out.parent)
    finally:
        part.unlink(missing_ok=True)
    return n


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.training.source_refiner", description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=WEIGHTS_DIR / "compact")
    ap.add_argument("--sequences", type=int, default=1440)
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--jobs", type=int, default=1, help="processes reading the sequences")
    ap.add_argument("--epochs", type=int, default=EPOCHS)
    ap.add_argument("--hidden", type=int, default=HIDDEN)
    ap.add_argument("--data", type=Path, default=Path("cache/source_readings.npz"),
                    help="the readings (.npz; built once, reused while the folder's weights, settings, "
                         "--sequences and --seed are the same; the --bent ones likewise, in a file of their own)")
    ap.add_argument("--bent", type=int, default=480,
                    help="this many more sequences with the legs bent more (nets.training.height.BEND), read into "
                         "--data's name + _bent (seed --seed + 1)")
    ap.add_argument("--window", type=int, nargs="*", default=[],
                    help="a temporal refiner: the offsets (frames, >= 1) of the earlier smoothed frames it reads "
                         "beside each frame (none: each frame alone)")
    ap.add_argument("--join", type=Path, nargs="+", default=None, metavar="NPZ",
                    help="fit nothing: write into the weights folder one refiner whose correction is the mean of "
                         "these refiner files' (each fitted for the folder's SKR)")
    ap.add_argument("--write", action="store_true", help="write source_refiner.npz into the weights folder")
    ap.add_argument("--out", type=Path, default=None, help="the report (markdown); default: print only")
    a = ap.parse_args(argv)
    if a.data.suffix != ".npz":
        ap.error("--data must name an .npz file")
    if a.sequences < 10:
        ap.error("--sequences must be at least 10 (clips on both sides of the held-out split)")
    if a.epochs < 1 or a.hidden < 1:
        ap.error("--epochs and --hidden must be at least 1")
    if a.bent < 0:
        ap.error("--bent must be 0 or more")
    if any(not 1 <= w <= 1000 for w in a.window) or len(set(a.window)) < len(a.window):
        ap.error("--window offsets must be distinct, from 1 to 1000")
    window = sorted(a.window)
    if a.join:
        path = a.weights / "source_refiner.npz"
        n = join(a.join, path, a.weights / "skr.safetensors")
        print(f"wrote {path}: the mean of {n} MLPs ({', '.join(map(str, a.join))})")
        return
    import torch
    torch.set_num_threads(1)
    t0 = time.time()
    read = lambda path, n, seed, bent=False: cached_readings(path, a.weights, n, seed, a.jobs, source_refiner=False,
                                                             need=("truth", "smoothed", "clip"), bent=bent)
    d, cached = read(a.data, a.sequences, a.seed)
    S, T, clip, P, seq = frames_of(d, window)
    bent = np.zeros(len(S), bool)
    if a.bent:      # the crouched sequences, of the same clips (a clip's on the same side of the split)
        b, bent_cached = read(a.data.with_name(a.data.stem + "_bent.npz"), a.bent, a.seed + 1, bent=True)
        Sb, Tb, cb, Pb, qb = frames_of(b, window)
        S, T, clip, P = np.concatenate([S, Sb]), np.concatenate([T, Tb]), np.concatenate([clip, cb]), \
            np.concatenate([P, Pb], 1)
        seq = np.concatenate([seq, qb + seq.max() + 1])
        bent = np.concatenate([bent, np.ones(len(Sb), bool)])
        d["build_s"] = np.float64(d["build_s"]) + np.float64(b["build_s"])
        cached = cached and bent_cached
    held = np.unique(clip, return_inverse=True)[1] % 5 == 0         # a fifth of the clips, held out
    print(f"{len(S)} frames of {len(np.unique(clip))} clips; fitting on {int((~held).sum())} frames, "
          f"scoring on {int(held.sum())} of {len(np.unique(clip[held]))} held-out clips")
    layers = train(S[~held], T[~held], a.seed, a.hidden, a.epochs, P=P[:, ~held])
    R_held = S[held] + correct(layers, S[held], P[:, held])
    print(f"fitting on all {len(S)} frames")
    layers = train(S, T, a.seed, a.hidden, a.epochs, P=P)
    if a.write:
        path = a.weights / "source_refiner.npz"
        save(path, layers, a.weights / "skr.safetensors", window)
        SourceRefiner(path, a.weights / "skr.safetensors")          # it loads
        print(f"wrote {path}")
    rows = [("SKR's joints as smoothed (held-out clips)", errors(S[held], T[held], seq[held])),
            ("refined, fitted on the other clips (held-out clips)", errors(R_held, T[held], seq[held]))]
    hb = bent[held]
    for name, part in (("upright", ~hb), ("legs bent", hb)):   # the held-out rows split, when both are there
        if a.bent and part.any():
            rows += [(f"SKR's joints as smoothed (held-out clips, {name})",
                      errors(S[held][part], T[held][part], seq[held][part])),
                     (f"refined, fitted on the other clips (held-out clips, {name})",
                      errors(R_held[part], T[held][part], seq[held][part]))]
    rows += [("SKR's joints as smoothed (all clips)", errors(S, T, seq)),
             ("refined, fitted on all clips (all clips: training error)", errors(S + correct(layers, S, P), T, seq))]
    cols = list(GROUPS) + ["Acc"]
    lines = ["## The source refiner (source_refiner.npz) on fresh sequences", "",
             f"Command: `python -m nets.training.source_refiner --weights {a.weights} --sequences {a.sequences} "
             f"--seed {a.seed} --epochs {a.epochs} --hidden {a.hidden} --bent {a.bent}"
             f"{' --window ' + ' '.join(map(str, window)) if window else ''}"
             f"{' --write' if a.write else ''}`; "
             f"SKR `{skr_key(a.weights / 'skr.safetensors')[:16]}`; {len(S)} frames of {a.sequences + a.bent} sequences "
             f"{f'({a.bent} of them with the legs bent more) ' if a.bent else ''}"
             f"of {len(np.unique(clip))} clips (reading them took {float(d['build_s']):.0f} s with {int(d['jobs'])} "
             f"processes{', cached from an earlier run' if cached else ''}), {time.time() - t0:.0f} s in all. "
             f"Mean root-relative joint error (m), source scale, and the root-relative joints' Acc error (m/frame^2); "
             f"{f'a temporal refiner reading the frames {window} before each beside it; ' if window else ''}held out: the {len(np.unique(clip[held]))} clips "
             f"of every fifth clip index ({int(held.sum())} frames), the MLP fitted on the others for that row.", "",
             "| reading | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    lines += [f"| {r} | " + " | ".join(f"{e[c]:.4f}" for c in cols) + " |" for r, e in rows]
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out:
        a.out.write_text(text)


if __name__ == "__main__":
    main()
