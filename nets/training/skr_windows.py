"""SMRM training windows whose source joints come from a trained SKR (its real errors and jitter).

    python -m nets.training.skr_windows --skr cache/runs/compact/skr_best.safetensors [--windows 600]

Each window: a training clip segment on a pool body (the source), scanned fresh
every frame as at inference (area-weighted samples, sensor noise, some partial
views), read by SKR; and a target body of the pool with its rest joints as SKR
reads them from its T-pose (mean over samples and mirror images, as the runtime
does). Written to ``cache/skr_windows.npz`` for ``nets.training.train smrm --skr-windows``.

With ``--runtime DIR`` the scans are read instead exactly as the numpy runtime reads them with the weights and
``runtime.json`` of DIR (``Retargeter``: its point count, the first choice among the hypotheses, then its
following readings; the target read from its own samples), so that SMRM learns the errors of the readings it
will really get; the lag smoothing is left to ``train smrm --latency``. With ``--runtime DIR --as-smrm-reads``
each window's source joints are instead those the runtime hands SMRM: its readings through its lag smoother
(``runtime.json``'s latency and width), its source refiner (``source_refiner.npz``) and its point refiner
(``point_refiner.npz``), as
``Retargeter.push`` makes them, before any joint filter (``train smrm --joint-filter`` applies that, and should
be given ``runtime.json``'s ``joint_filter``); the file says so (``smoothed``), and ``train smrm`` then smooths only its
synthetic windows.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from ..core.config import SKRConfig, from_dict
from ..core.skeleton import MIRROR
from ..engine.bodies import cache_dir
from ..models.skr import SKR
from .train import load_data


def load_skr(path: Path) -> SKR:
    from safetensors import safe_open
    from safetensors.torch import load_file
    with safe_open(str(path), framework="pt") as f:
        cfg = from_dict(SKRConfig, json.loads(f.metadata()["config"]))
    m = SKR(cfg)
    m.load_state_dict(load_file(str(path)))
    return m.eval()


@torch.no_grad()
def rest_by_skr(skr: SKR, pool, b: torch.Tensor, g, samples: int = 4) -> torch.Tensor:
    """SKR's reading of T-pose bodies b (n,): mean over point samples and their mirror images."""
    V = pool.V[b]
    outs = []
    for _ in range(samples):
        pts = pool.sample_surface(V, skr.cfg.points, g)[0]
        outs.append(skr(pts))
        m = pts * torch.tensor([-1.0, 1, 1])
        outs.append(skr(m)[:, list(MIRROR)] * torch.tensor([-1.0, 1, 1]))
    return torch.stack(outs).mean(0)


@torch.no_grad()
def build(skr: SKR, pool, n: int, T: int, seed: int, points: int | None = None) -> dict:
    """n windows of T + 1 frames; each scan read by SKR from ``points`` surface samples (default: as SKR was
    trained; the runtime reads scans from runtime.json's ``scan_points``)."""
    g = torch.Generator().manual_seed(seed)
    q, root, a, b = pool.windows(n, T, g)
    h = pool.R[a, 0, 2]
    src = torch.empty(n, T + 1, 22, 3)
    for i in range(n):
        verts, _ = pool.pose(a[i].repeat(T + 1), q[i], root[i] * h[i])
        pts, nrm, _, _ = pool.sample_surface(verts, points or skr.cfg.points, g)
        pts = pts + torch.randn(pts.shape, generator=g) * 0.003
        src[i] = skr(pts)
    return {"rotations": q.numpy(), "root": root.numpy(), "a": a.numpy(), "b": b.numpy(),
            "source_skr": src.numpy(), "rest_skr": rest_by_skr(skr, pool, b, g).numpy()}


def bent_windows(pool, q: torch.Tensor, root: torch.Tensor, a: torch.Tensor, g) -> tuple[torch.Tensor, torch.Tensor]:
    """Windows (n, T + 1, 22, 4), normalised roots (n, T + 1, 3) of source bodies a (n,) with both legs bent
    more, each window by an angle drawn from ``nets.training.height.BEND`` (a crouched walk, run or jump: the
    training clips stand upright), as ``nets.engine.dataset.bent_legs`` bends the crouched validation cases:
    the root lowered by how much the body's lowest point rose, smoothed over time (``BEND_SMOOTH``)."""
    from scipy.ndimage import gaussian_filter1d

    from ..engine.dataset import BEND_SMOOTH
    from ..engine.pool import bend_legs
    from .height import BEND
    q, root = q.clone(), root.clone()
    for i in range(len(q)):
        deg = BEND[0] + (BEND[1] - BEND[0]) * torch.rand(1, generator=g).item()
        h = pool.R[a[i], 0, 2]
        bent = bend_legs(q[i], torch.full((len(q[i]),), deg))
        with torch.no_grad():
            low = lambda rots: pool.pose(a[i].repeat(len(rots)), rots, root[i] * h)[0][..., 2].amin(1).numpy()
            rise = gaussian_filter1d((low(bent) - low(q[i])) / float(h), BEND_SMOOTH, mode="nearest")
        q[i], root[i, :, 2] = bent, root[i, :, 2] - torch.from_numpy(rise.astype(np.float32))
    return q, root


def build_runtime(folder: Path, pool, n: int, T: int, seed: int, scan_points: int = 2048,
                  as_smrm_reads: bool = False, bent: bool = False, margin: int = 0, stride: int = 1) -> dict:
    """As :func:`build`, the scans (``scan_points`` clean surface samples a frame, as SPEC 6's) and the
    targets' T-poses read by the numpy runtime of ``folder`` (``nets.runtime.Retargeter``): its readings
    before its lag smoother or, with ``as_smrm_reads``, the source joints its SMRM reads (through the lag
    smoother, the source refiner and the point refiner); with ``bent``, every window's legs bent more (:func:`bent_windows`).

    With ``margin`` M, each window is read with M more frames on either side and only its middle T + 1 kept:
    inside a sequence the runtime's lag smoother sees ``latency`` frames ahead, its source refiner 8 frames
    back and its first choice among the readings is long made, which a window read alone lacks at its ends.
    With ``stride`` s > 1 the windows are the motion played s times as fast (:meth:`Pool.windows`)."""
    from ..runtime import Retargeter
    g = torch.Generator().manual_seed(seed)
    q, root, a, b = pool.windows(n, T + 2 * margin, g, stride)
    if bent:
        q, root = bent_windows(pool, q, root, a, g)
    keep = slice(margin, margin + T + 1)
    h = pool.R[a, 0, 2]
    faces = pool.faces.numpy()
    src = np.empty((n, T + 1, 22, 3), np.float32)
    rest = np.empty((n, 22, 3), np.float32)
    t0 = time.time()
    for i in range(n):
        r = Retargeter(pool.V[int(b[i])].numpy(), faces, weights_dir=folder)
        with torch.no_grad():
            verts, _ = pool.pose(a[i].repeat(len(q[i])), q[i], root[i] * h[i])
            pts = pool.sample_surface(verts, scan_points, g)[0].numpy()
        J = r._scan_joints(list(pts), flush=True)     # the runtime's own reading, before its lag smoothing
        if as_smrm_reads:        # as Retargeter.push and finish pass them on (the whole window at once)
            J = r._point_refined(r._refined_after(r.smoother.run(r._refined_first(J))))
        src[i] = J[keep]
        rest[i] = r.rest_joints
        if (i + 1) % 25 == 0:
            print(f"  {i + 1}/{n} windows, {time.time() - t0:.0f} s", flush=True)
    return {"rotations": q[:, keep].numpy(), "root": root[:, keep].numpy(), "a": a.numpy(), "b": b.numpy(),
            "source_skr": src, "rest_skr": rest, "smoothed": np.array(as_smrm_reads)}


def merge(files: list[Path], out: Path) -> dict:
    """Windows files with the same keys -> one file holding all their training and validation windows (their
    ``smoothed`` flags must agree; ``margin`` lists each file's, a merged file's own list in its place)."""
    parts = [dict(np.load(f, allow_pickle=False)) for f in files]
    flags = {bool(p.get("smoothed", False)) for p in parts}
    if len(flags) > 1:
        raise ValueError("cannot merge windows smoothed as SMRM reads them with windows that are not")
    extra = {"smoothed", "margin", "stride"}        # per-file records, not per-window arrays
    keys = set(parts[0]) - extra
    if any(set(p) - extra != keys for p in parts):
        raise ValueError("the windows files do not hold the same arrays")
    w = {k: np.concatenate([p[k] for p in parts]) for k in sorted(keys)}
    np.savez(out, **w, smoothed=np.array(flags.pop()),
             margin=np.concatenate([np.atleast_1d(p.get("margin", 0)).astype(int) for p in parts]),
             stride=np.concatenate([np.atleast_1d(p.get("stride", 1)).astype(int) for p in parts]))
    return w


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.training.skr_windows", description=__doc__.splitlines()[0])
    ap.add_argument("--skr", type=Path, default=None, help="the torch SKR (.safetensors) that reads the scans")
    ap.add_argument("--runtime", type=Path, default=None,
                    help="a weights folder: read the scans through the numpy runtime with its weights and settings")
    ap.add_argument("--windows", type=int, default=600)
    ap.add_argument("--context", type=int, default=60)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--points", type=int, default=None,
                    help="points SKR reads per scan (default: as trained); with --runtime, the surface samples of "
                         "each scan (default 2048), which the runtime subsamples as it does any scan")
    ap.add_argument("--as-smrm-reads", action="store_true",
                    help="with --runtime: the source joints as the runtime hands them to SMRM (after its lag "
                         "smoother and source refiner) rather than its readings before them")
    ap.add_argument("--bent", type=int, default=0,
                    help="with --runtime: this many more windows with the legs bent more (a tenth as many more for "
                         "validation)")
    ap.add_argument("--margin", type=int, default=0,
                    help="with --runtime: read each window with this many more frames on either side and keep its "
                         "middle (the lag smoother's look-ahead and the source refiner's history as inside a sequence)")
    ap.add_argument("--stride", type=int, default=1,
                    help="with --runtime: every this-many-th frame of the clips, the motion played that many times "
                         "as fast (the windows of SMRM's fast motions)")
    ap.add_argument("--seed", type=int, default=0,
                    help="the windows' random stream (the training windows use this seed, validation seed + 1, the "
                         "bent ones those + 100): another seed gives other windows to add to a file")
    ap.add_argument("--merge", type=Path, nargs="+", default=None,
                    help="write the windows of these files into --out as one file (nothing is read)")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    if a.merge:
        if a.out is None:
            ap.error("--merge needs --out")
        w = merge(a.merge, a.out)
        print(f"wrote {a.out}: {len(w['a'])} windows and {len(w['val_a'])} for validation from {len(a.merge)} files")
        return
    torch.set_num_threads(a.threads)
    t0 = time.time()
    if (a.skr is None) == (a.runtime is None):
        ap.error("give one of --skr and --runtime")
    if (a.as_smrm_reads or a.bent or a.margin or a.stride != 1) and a.runtime is None:
        ap.error("--as-smrm-reads, --bent, --margin and --stride need --runtime")
    if a.stride < 1:
        ap.error(f"--stride must be 1 or more, got {a.stride}")
    data = load_data(None)
    out = a.out or cache_dir() / "skr_windows.npz"
    if a.runtime is not None:
        def read(pool, n, seed, bent):
            w = build_runtime(a.runtime, pool, n, a.context, seed, a.points or 2048, a.as_smrm_reads,
                              margin=a.margin, stride=a.stride)
            if bent:      # the bent windows from a stream of their own (seed + 100), after the upright ones
                more = build_runtime(a.runtime, pool, bent, a.context, seed + 100, a.points or 2048, a.as_smrm_reads,
                                     bent=True, margin=a.margin, stride=a.stride)
                w = {key: v if key == "smoothed" else np.concatenate([v, more[key]]) for key, v in w.items()}
            return w
    else:
        skr = load_skr(a.skr)
        read = lambda pool, n, seed, bent: build(skr, pool, n, a.context, seed, a.points)
    tr = read(data["train"], a.windows, a.seed, a.bent)
    va = read(data["val"], max(32, a.windows // 10), a.seed + 1, max(4, a.bent // 10) if a.bent else 0)
    tr.pop("smoothed", None)
    va.pop("smoothed", None)
    np.savez(out, **tr, **{f"val_{k}": v for k, v in va.items()}, smoothed=np.array(a.as_smrm_reads),
             margin=np.array(a.margin), stride=np.array(a.stride))
    print(f"wrote {out}: {len(tr['a'])} windows of {a.context + 1} frames ({a.bent} of them bent) and "
          f"{len(va['a'])} for validation in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
