"""Fit the point refiner (``point_refiner.npz``, :mod:`nets.runtime.point_refine`) on fresh sequences.

    python -m nets.training.point_refiner --weights nets/weights/compact [--sequences 480] [--bent 120]
        [--jobs 2] [--steps 6000] [--k 32] [--stage 1|2] [--write]

The sequences are drawn as ``nets.training.height`` draws them (the training clips played on fresh bodies
of the whole phenotype space, the test bodies' boxes held out, scanned as SPEC 6 scans are; ``--bent`` more
with the legs bent) and read by the numpy runtime of the weights folder, without a point refiner: each
frame's source joints as SMRM would read them (after the lag smoother and the source refiner) are paired
with the true ones and with the scan's points around them (:func:`nets.runtime.point_refine.inputs`). The
network (:func:`net`, the numpy forward pass's twin) is trained (AdamW, a one-cycle schedule) on the
sequences of four fifths of the training clips to give each joint's error in the skeleton's frame, scored
on the others (every sequence of a clip on one side) against the joints as they were, then trained again
on all of them for the same number of steps, which is the one written (``--write``, tied to the folder's
SKR). The readings are cached (``--data``). The table is printed and written to ``--out``.

``--stage 2`` fits the second refiner (``point_refiner_2.npz``) the same way on the joints the folder's first
one gives (other sequences: seed 41 by default), tied to that first one's file; writing a first one removes a
second fitted after the one before.
"""
from __future__ import annotations

import argparse
import threading
import time
from pathlib import Path

import numpy as np

from ..core.skeleton import JOINT_NAMES, MIRROR
from ..runtime.point_refine import FIRST, POINT_SEED, SECOND, inputs, limited, network, source_key
from ..runtime.rest_refine import skr_key
from ..runtime.retargeter import WEIGHTS_DIR
from .height import BEND, CHUNK, fresh_sequences, map_chunks, weights_id

_INIT = threading.Lock()
K, POINTS = 32, 1024     # the readings: the 32 nearest of 1,024 points; the network reads the nearest --k of them
H1, H2, H3 = 32, 64, 128
GROUPS = {"all joints": list(range(22)),
          "knees, ankles, feet": [JOINT_NAMES.index(f"{s}_{p}") for p in ("knee", "ankle", "foot") for s in ("left", "right")],
          "elbows, wrists": [JOINT_NAMES.index(f"{s}_{p}") for p in ("elbow", "wrist") for s in ("left", "right")]}


def _read_chunk(folder: Path, n: int, seed: int, chunk: int, frames: int, bent: bool, k: int, points: int,
                stage: int = 1) -> dict:
    """``n`` sequences from the random stream (seed, chunk) (``nets.training.height.fresh_sequences``): per frame
    the refiner's inputs, its target (the true joints less the runtime's, in the skeleton's frame and units), the
    runtime's and the true joints. The runtime reads them without a point refiner (``stage`` 1) or with the
    folder's first one and without a second (``stage`` 2)."""
    from ..core.inputs import subsample
    from ..runtime import Retargeter
    out = {k_: [] for k_ in ("N", "x", "target", "joints", "truth", "size", "clip", "seq")}
    for s, (A, B, ci, posed, scans) in enumerate(fresh_sequences(n, seed, chunk, frames, bent)):
        r = Retargeter(B.vertices, B.faces, weights_dir=folder, point_refiner=stage == 2, second_point_refiner=False)
        r.point_smoothing = 1.0     # the second refiner reads the first one's joints, its correction unsmoothed
        src = r.run(scans, vertices=False)["source_joints"].astype(np.float64)
        pts = [subsample(p, points, t + POINT_SEED) for t, p in enumerate(scans)]
        N, x, R, size = inputs(pts, src, k)
        truth = posed.joints.astype(np.float64)
        out["N"].append(N.astype(np.float32))
        out["x"].append(x.astype(np.float32))
        out["target"].append((((truth - src) @ np.swapaxes(R, -1, -2)) / size).astype(np.float32))
        out["joints"].append(src.astype(np.float32))
        out["truth"].append(truth.astype(np.float32))
        out["size"].append(size[:, 0, 0].astype(np.float32))
        out["clip"].append(np.full(len(src), ci))
        out["seq"].append(np.full(len(src), s))
    return {k_: np.concatenate(v) for k_, v in out.items()}


def readings(folder: Path, n: int, seed: int, jobs: int, bent: bool, frames: int = 90, k: int = K,
             points: int = POINTS, stage: int = 1) -> dict:
    """n sequences of :func:`_read_chunk`, :data:`CHUNK` to a random stream, in ``jobs`` processes."""
    chunks = [(folder, min(CHUNK, n - s), seed, c, frames, bent, k, points, stage)
              for c, s in enumerate(range(0, n, CHUNK))]
    parts = map_chunks(_read_chunk, chunks, jobs, lambda parts: sum(len(np.unique(p["seq"])) for p in parts), n)
    for i, p in enumerate(parts):       # sequence numbers unique over the chunks
        p["seq"] = p["seq"] + i * CHUNK + (10 ** 6 if bent else 0)
    return {k_: np.concatenate([p[k_] for p in parts]) for k_ in parts[0]}


def cached(path: Path, folder: Path, n: int, seed: int, jobs: int, bent: bool, stage: int = 1) -> dict:
    """:func:`readings`, from ``path`` if it holds these (the same weights, settings, n, seed, bent, stage),
    else read and saved there."""
    key = f"{weights_id(folder, point_refiner=stage == 2, second_point_refiner=False)}_{n}_{seed}_k{K}_p{POINTS}" + \
        (f"_bent{BEND[0]:g}-{BEND[1]:g}" if bent else "") + (f"_stage{stage}" if stage != 1 else "")
    if path.exists():
        with np.load(path, allow_pickle=False) as f:
            if str(f["key"]) == key:
                return {k_: f[k_] for k_ in f.files}
        print(f"{path} holds other readings: reading again ({key})")
    t0 = time.time()
    d = readings(folder, n, seed, jobs, bent, stage=stage)
    d["key"], d["build_s"] = np.array(key), np.float64(time.time() - t0)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **d)
    return d


def net(torch):
    """The torch twin of :func:`nets.runtime.point_refine.network`."""
    nn = torch.nn

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            self.p0, self.p1 = nn.Linear(3, H1, bias=False), nn.Linear(H1, H2)
            self.e0 = nn.Parameter(torch.zeros(22, H1))
            self.h0, self.s0 = nn.Linear(H2, H3, bias=False), nn.Linear(63, H3, bias=False)
            self.f0 = nn.Parameter(torch.zeros(22, H3))
            self.h1 = nn.Linear(H3, 3)
            nn.init.zeros_(self.h1.weight)
            nn.init.zeros_(self.h1.bias)            # starts as no move

        def forward(self, N, x):
            h = torch.relu(self.p0(N) + self.e0[:, None])
            h = torch.relu(self.p1(h)).amax(-2)
            g = torch.relu(self.h0(h) + self.f0 + self.s0(x)[:, None])
            return self.h1(g)

        def arrays(self) -> dict:
            t = lambda a: a.detach().cpu().numpy().astype(np.float32)
            return {"p0": t(self.p0.weight.T), "e0": t(self.e0), "p1": t(self.p1.weight.T), "c1": t(self.p1.bias),
                    "h0": t(self.h0.weight.T), "f0": t(self.f0), "s0": t(self.s0.weight.T), "h1": t(self.h1.weight.T),
                    "c2": t(self.h1.bias)}
    return Net


def mirrored(torch, N, x, y):
    """A batch of the readings' inputs and targets (torch tensors N (B, 22, k, 3), x (B, 63), y (B, 22, 3)) as the
    mirror image of its scans and joints would give them: x -> -x in the skeleton's frame, the sides swapped."""
    m = torch.tensor([-1.0, 1.0, 1.0], dtype=N.dtype)
    perm = torch.as_tensor(MIRROR)
    skel = torch.cat([torch.zeros(len(x), 1, 3, dtype=x.dtype), x.reshape(-1, 21, 3)], 1)[:, perm] * m
    return N[:, perm] * m, skel[:, 1:].reshape(-1, 63), y[:, perm] * m


def train(d: dict, sel: np.ndarray, steps: int, seed: int = 0, batch: int = 128, lr: float = 1e-3,
          log=print, mirror: bool = True):
    """The network trained on the frames ``sel`` of the readings ``d`` for ``steps`` steps (half the batches
    mirrored left to right with ``mirror``: the refiner should not prefer a side); its arrays."""
    import torch
    torch.set_num_threads(1)
    with _INIT:                     # the global seed and the first weights together (two fits may run in threads)
        torch.manual_seed(seed)
        model = net(torch)()
    N, x, y = (torch.from_numpy(d[k_][sel]) for k_ in ("N", "x", "target"))
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=steps, pct_start=0.05)
    g = torch.Generator().manual_seed(seed)
    t0, run = time.time(), 0.0
    for step in range(steps):
        i = torch.randint(len(N), (batch,), generator=g)
        Ni, xi, yi = N[i], x[i], y[i]
        if mirror and torch.rand((), generator=g) < 0.5:       # mirrored left to right
            Ni, xi, yi = mirrored(torch, Ni, xi, yi)
        loss = (model(Ni, xi) - yi).norm(dim=-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        run = loss.item() if step == 0 else 0.98 * run + 0.02 * loss.item()
        if step % 500 == 0 or step == steps - 1:
            log(f"  step {step}/{steps}: loss {run:.4f} ({time.time() - t0:.0f} s)")
    return model.arrays()


def scored(d: dict, sel: np.ndarray, arrays: dict) -> dict:
    """Joint errors (m) of the frames ``sel``: as the runtime had them and moved by the refiner ``arrays``."""
    from ..runtime.point_refine import PointRefiner
    mv = limited(network({k_: np.asarray(v, np.float32) for k_, v in arrays.items()}, d["N"][sel], d["x"][sel]))
    before = np.linalg.norm(d["target"][sel], axis=-1) * d["size"][sel, None]
    after = np.linalg.norm(d["target"][sel] - mv, axis=-1) * d["size"][sel, None]
    return {g: (float(before[:, j].mean()), float(after[:, j].mean())) for g, j in GROUPS.items()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", type=Path, default=WEIGHTS_DIR / "compact")
    ap.add_argument("--sequences", type=int, default=480)
    ap.add_argument("--bent", type=int, default=120)
    ap.add_argument("--seed", type=int, default=None, help="the sequences' random stream (31 for the first "
                    "refiner, 41 for the second: other sequences)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--k", type=int, default=32, help="neighbours the network reads (at most 32)")
    ap.add_argument("--stage", type=int, choices=(1, 2), default=1,
                    help="1: the point refiner (point_refiner.npz); 2: the second, after the folder's first")
    ap.add_argument("--data", type=Path, default=None,
                    help="the readings (default cache/point_readings.npz, cache/point_readings_2.npz for --stage 2)")
    ap.add_argument("--out", type=Path, default=None,
                    help="the table (default docs/point_refiner.md, docs/point_refiner_2.md for --stage 2)")
    ap.add_argument("--write", action="store_true")
    a = ap.parse_args(argv)
    if not 1 <= a.k <= K:
        ap.error(f"--k must be 1 to {K} (the readings hold the {K} nearest points)")
    if a.steps < 1 or a.sequences < 1 or a.bent < 0:
        ap.error("--steps and --sequences must be at least 1, --bent 0 or more")
    second = a.stage == 2
    if second and not (a.weights / FIRST).exists():
        ap.error(f"--stage 2 fits the refiner after the first: {a.weights / FIRST} is missing")
    a.seed = (41 if second else 31) if a.seed is None else a.seed
    a.data = Path(f"cache/point_readings{'_2' if second else ''}.npz") if a.data is None else a.data
    a.out = Path(f"docs/point_refiner{'_2' if second else ''}.md") if a.out is None else a.out
    t0 = time.time()
    parts = [cached(a.data, a.weights, a.sequences, a.seed, a.jobs, False, a.stage)]
    if a.bent:
        parts.append(cached(a.data.with_name(a.data.stem + "_bent.npz"), a.weights, a.bent, a.seed + 1, a.jobs, True,
                            a.stage))
    read_s = sum(float(p["build_s"]) for p in parts)
    d = {k_: np.concatenate([p[k_] for p in parts]) for k_ in ("N", "x", "target", "size", "clip", "seq")}
    d["N"] = np.ascontiguousarray(d["N"][:, :, :a.k])          # nearest first: the nearest k
    clips = np.unique(d["clip"])
    held = np.random.default_rng(a.seed).choice(clips, max(1, len(clips) // 5), replace=False)
    test = np.isin(d["clip"], held)
    print(f"{len(d['N'])} frames ({test.sum()} of held-out clips), read in {read_s:.0f} s")
    t1 = time.time()
    full = None
    if a.write and a.jobs > 1:      # the held-out fit and the one written side by side (torch leaves the GIL)
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(2) as ex:
            held_fit = ex.submit(train, d, np.flatnonzero(~test), a.steps)
            all_fit = ex.submit(train, d, np.arange(len(d["N"])), a.steps, log=lambda *_: None)
            fit, full = held_fit.result(), all_fit.result()
    else:
        fit = train(d, np.flatnonzero(~test), a.steps)
    fit_s = time.time() - t1
    res = scored(d, np.flatnonzero(test), fit)
    which = "the second point refiner" if second else "the point refiner"
    lines = [f"## {which[0].upper() + which[1:]} on fresh sequences of held-out clips",
             "",
             f"Command: `python -m nets.training.point_refiner --weights {a.weights} --sequences {a.sequences} "
             f"--bent {a.bent} --seed {a.seed} --steps {a.steps} --k {a.k} --jobs {a.jobs}" + (" --stage 2" if second else "")
             + (" --write" if a.write else "") + f"`; {len(d['N'])} frames of "
             f"{len(np.unique(d['seq']))} sequences read by the runtime (its source joints, after the source "
             f"refiner{' and the first point refiner' if second else ''}), {test.sum()} of them of {len(held)} "
             f"held-out clips; read in {read_s:.0f} s, fitted in "
             f"{fit_s:.0f} s (one thread" + (", beside the fit on all of them" if full is not None else "") +
             "). Mean joint error (m) of the held-out frames.",
             "", f"| joints | the runtime's source joints{' (after the first point refiner)' if second else ''} | "
             f"moved by {which} |", "|---|---:|---:|"]
    lines += [f"| {g} | {b:.4f} | {f:.4f} |" for g, (b, f) in res.items()]
    text = "\n".join(lines) + "\n"
    print(text)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    if a.write:
        full = train(d, np.arange(len(d["N"])), a.steps) if full is None else full
        out = a.weights / (SECOND if second else FIRST)
        np.savez(out, **full, k=np.int64(a.k), points=np.int64(POINTS),
                 skr=np.array(skr_key(a.weights / "skr.safetensors")),
                 source=np.array(source_key(src if (src := a.weights / "source_refiner.npz").exists() else None)),
                 **({"after": np.array(source_key(a.weights / FIRST))} if second else {}))
        print(f"wrote {out} ({time.time() - t0:.0f} s in all)")
        if not second and (a.weights / SECOND).exists():      # fitted after the first one replaced
            (a.weights / SECOND).unlink()
            print(f"removed {a.weights / SECOND} (fitted after the first point refiner replaced): "
                  f"python -m nets.training.point_refiner --weights {a.weights} --stage 2 --write fits it again")


if __name__ == "__main__":
    main()
