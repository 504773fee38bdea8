"""Fit the source pelvis-height estimate of the root rule on fresh sequences read by the runtime.

    python -m nets.training.height --runtime nets/weights/compact [--sequences 600] [--write]

SPEC 5's root rule scales the source's root by the ratio of T-pose pelvis heights, and a posed scan
sequence never shows the source's. The runtime's default reads it from the leg ratio (the target's pelvis
height times the source's thigh + shin over the target's), which assumes the source has the target's
proportions. Two estimates that read the source's own body are fitted here, on sequences of the training clips
played on fresh bodies of the whole phenotype space, scanned as SPEC 6 scans are and read by the numpy runtime
with its weights and settings (:func:`readings`):

- the bones column (``runtime.json``'s ``height_rule`` "bones"): the source's T-pose column bottom to top, its
  lower ankle's height above the scan's lowest point, thigh + shin and the pelvis above the hips (running
  percentiles over the first frames, :func:`bones_column`), times one factor (``height_bias``) for what the
  runtime's joints read short or long;
- a ridge regression of the log pelvis height on the logs of the source's bone lengths as the runtime reads
  them (13 bones, the left/right pairs averaged; two running percentiles over the frames, as the leg ratio's;
  ``height_model``).

Bone lengths read the body, not the motion, so neither needs the source to stand up (the pelvis's height above
the floor did, ``docs/root_scale.md``).

The runtime's contact scale (``runtime.json``'s ``contact_scale``, where set) then turns whichever estimate is
used toward the floor-contact ratio; the table shows each estimate alone and so turned (the runtime's whole
rule, at its final values; the contact ratios are those read with the leg ratio's heights, which SMRM's input
and the contact rule's threshold depend on a little), and the estimate is chosen on the whole rule. With
``--write`` the chosen one goes to ``runtime.json`` (``height_rule`` and ``height_bias``, or ``height_model``);
the table is printed and written to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import hashlib

from ..core.filters import RootFilter
from ..core.skeleton import BONE_GROUPS, bone_group_lengths
from ..runtime.retargeter import (ANKLE_QUANTILE, CONTACT_RANGE, CONTACT_WEIGHT, HEIGHT_FRAMES, HEIGHT_QUANTILE,
                                  column_ends, height_features, leg_length)

QUANTILES = (85, 50)


def features(src: np.ndarray, quantiles=QUANTILES) -> np.ndarray:
    """Source joints (n, T, 22, 3) -> (n, 13 * len(quantiles)) logs of the bone-group lengths' percentiles
    over each sequence's frames (frames that are NaN, after a short sequence's end, left out)."""
    src = np.asarray(src, np.float64)
    return np.stack([height_features(bone_group_lengths(s[np.isfinite(s).all((1, 2))]), quantiles) for s in src])


def bones_column(src: np.ndarray, floors: np.ndarray, quantile: float, frames: int = HEIGHT_FRAMES) -> np.ndarray:
    """Source joints (n, T, 22, 3) and each scan's lowest point (n, T) -> (n,) the runtime's ``height_rule``
    "bones" column (before ``height_bias``) as it stands once the first ``frames`` frames are read
    (``Retargeter._source_heights``): the ``quantile`` percentile of thigh + shin, the median of the pelvis's
    height above the hips' midpoint and the ANKLE_QUANTILE percentile of the lower ankle's height above the
    scan's lowest point, over those frames (NaN frames, after a short sequence's end, left out)."""
    out = np.empty(len(src))
    for i, (s, f) in enumerate(zip(np.asarray(src, np.float64), np.asarray(floors, np.float64))):
        ok = np.isfinite(s).all((1, 2)) & np.isfinite(f)
        s, f = s[ok][:frames], f[ok][:frames]
        drop, ankle = column_ends(s, f)
        out[i] = np.percentile(leg_length(s), quantile) + np.median(drop) + np.percentile(ankle, ANKLE_QUANTILE)
    return out


def bias_cross_validated(column: np.ndarray, h: np.ndarray, folds: int = 5) -> np.ndarray:
    """Each sequence's column times the factor exp(mean log(h / column)) fitted on the other folds (one
    sequence a body, so no body is both fitted and predicted)."""
    out = np.empty(len(h))
    fold = np.arange(len(h)) % folds
    for f in range(folds):
        out[fold == f] = column[fold == f] * np.exp(np.mean(np.log(h[fold != f] / column[fold != f])))
    return out


def with_contact(heights: np.ndarray, contacts: np.ndarray, target_heights: np.ndarray, percentile,
                 weight: float = CONTACT_WEIGHT) -> np.ndarray:
    """Source pelvis-height estimates (n,) as the runtime's contact scale turns them (``Retargeter.
    _contact_factor``, at the end of each sequence's first HEIGHT_FRAMES frames): the root scale s = target
    height / estimate times clip(c / s, 1 / CONTACT_RANGE, CONTACT_RANGE) ** ``weight``, c the contact ratios'
    ``percentile`` (None: unchanged; a sequence without contact ratios, NaN padded, keeps its estimate)."""
    if percentile is None:
        return heights
    out = np.asarray(heights, np.float64).copy()
    for i, c in enumerate(contacts):
        c = c[np.isfinite(c)]
        if len(c):
            s = target_heights[i] / heights[i]
            out[i] = target_heights[i] / (s * np.clip(np.percentile(c, percentile) / s,
                                                      1 / CONTACT_RANGE, CONTACT_RANGE) ** weight)
    return out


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


CHUNK = 8     # sequences drawn from one random stream (np.random.default_rng([seed, chunk])): the same
              # readings for any number of jobs
BEND = (15.0, 45.0)     # with bent=True, each sequence's extra knee bend (degrees, uniform; nets.engine.dataset.bent_legs)


def readings(folder: Path, n: int, seed: int, frames: int = HEIGHT_FRAMES, jobs: int = 1,
             source_refiner: bool = True, bent: bool = False) -> dict:
    """n sequences of up to ``frames`` frames of the training clips, each played on a fresh body (the arcsine
    law over the whole phenotype space, the test bodies' boxes held out: ``nets.engine.pool.
    sample_phenotypes``), scanned as SPEC 6 scans are (``nets.engine.synth.synthesize_scans``) and retargeted
    onto another fresh body by the numpy runtime of ``folder`` (``Retargeter.run``); with the source joints as
    the runtime smooths them (NaN after a short clip's last frame), the contact ratios it read, its leg ratio's
    heights, the true source pelvis heights, the true source joints (NaN padded likewise), the joints that the
    source refiner reads (``smoothed``: the lag smoother's, before the refiner and the joint filter; SKR's chosen
    readings before the smoother where ``runtime.json`` sets ``refine_first``) and each
    sequence's clip (its index in the training split). With ``source_refiner`` False the runtime is built without
    the folder's source refiner (``nets.runtime.source_refine``; to fit it again, when the one there was fitted for
    other SKR weights). Fresh bodies rather than the SKR pool's, for the reason the T-pose refiner has
    (``nets.training.rest_refiner``): SKR reads the bodies it was trained on better. ``jobs`` > 1 reads chunks of
    :data:`CHUNK` sequences in that many processes. With ``bent``, every sequence has its legs bent more by an
    angle drawn from :data:`BEND` (a crouched walk, run or jump: the training clips stand upright)."""
    chunks = [(folder, min(CHUNK, n - s), seed, c, frames, source_refiner, bent)
              for c, s in enumerate(range(0, n, CHUNK))]
    parts = map_chunks(_read_chunk, chunks, jobs, lambda parts: sum(len(p["height"]) for p in parts), n)
    d = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    d["runtime"] = np.array(weights_id(folder))
    return d


def map_chunks(fn, chunks: list, jobs: int, count, n: int) -> list:
    """``fn`` over the argument tuples ``chunks`` in order (in ``jobs`` processes when more than one), printing
    after each the sequences read so far (``count`` of the parts) of ``n``; the parts."""
    t0, parts = time.time(), []
    if jobs > 1:
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(jobs) as ex:
            done = ex.map(fn, *zip(*chunks))
            for part in done:
                parts.append(part)
                print(f"  {count(parts)}/{n} sequences, {time.time() - t0:.0f} s", flush=True)
        return parts
    for c in chunks:
        parts.append(fn(*c))
        print(f"  {count(parts)}/{n} sequences, {time.time() - t0:.0f} s", flush=True)
    return parts


class _RefinerInput:
    """Stands in for the runtime's source refiner: keeps the joints it is given, then refines them as the
    refiner would (or passes them through, without one)."""

    def __init__(self, inner):
        self.inner, self.seen = inner, []

    def reset(self):
        if self.inner is not None:
            self.inner.reset()

    def __call__(self, joints):
        self.seen.append(np.array(joints, np.float64))
        return joints if self.inner is None else self.inner(joints)


def fresh_sequences(n: int, seed: int, chunk: int, frames: int, bent: bool = False):
    """The ``n`` sequences of the random stream (seed, chunk) that :func:`readings` (and
    ``nets.training.point_refiner``'s) are read from: for each, the source body A, the target body B (both fresh,
    the arcsine law over the whole phenotype space), the clip's index in the training split, A posed
    (``nets.engine.synth.pose_sequence``; with ``bent``, the legs bent more) and its scans; up to ``frames``
    frames of the clip from a random start, all drawn from the one stream in this order."""
    from ..engine.bodies import make_bodies
    from ..engine.dataset import bent_legs, motion, splits
    from ..engine.pool import sample_phenotypes
    from ..engine.synth import pose_sequence, retarget_root, synthesize_scans
    rng = np.random.default_rng([seed, chunk])
    clips = splits()["train"]
    bodies = make_bodies(sample_phenotypes(2 * n, rng, corners=True))
    for A, B in zip(bodies[0::2], bodies[1::2]):
        ci = int(rng.integers(len(clips)))
        m = motion(clips[ci])
        start = int(np.argmax(np.abs(m["root"]).sum(1) > 0))     # as nets.engine.dataset.build_test_case
        T = min(frames, len(m["rotations"]) - start)
        start += int(rng.integers(len(m["rotations"]) - start - T + 1))
        rots, root = m["rotations"][start:start + T], m["root"][start:start + T]
        if bent:
            rots, root = bent_legs(rots, root, A, float(rng.uniform(*BEND)))
        posed = pose_sequence(A, rots, retarget_root(root, A))
        yield A, B, ci, posed, synthesize_scans(posed.vertices, A.faces, rng)


def _read_chunk(folder: Path, n: int, seed: int, chunk: int, frames: int, source_refiner: bool = True,
                bent: bool = False) -> dict:
    """``n`` sequences of :func:`readings` from the random stream (seed, chunk) (:func:`fresh_sequences`)."""
    from ..runtime import Retargeter
    settings = json.loads((folder / "runtime.json").read_text())
    jf = tuple(settings.get("joint_filter", (1.0, 0.0)))
    out = {k: [] for k in ("source", "smoothed", "truth", "clip", "contacts", "leg_rule", "height", "target_height",
                           "floors")}
    for A, B, ci, posed, scans in fresh_sequences(n, seed, chunk, frames, bent):
        # (without the source refiner, to fit it again, without the point refiner after it too)
        r = Retargeter(B.vertices, B.faces, weights_dir=folder, source_refiner=source_refiner,
                       point_refiner=source_refiner)
        r.height_model, r.height_rule = None, "leg_ratio"   # the leg ratio's heights, as the readings' key
                                                           # (weights_id) assumes
        r.source_refiner = _RefinerInput(r.source_refiner)
        # the runtime's source joints come out of its lag smoother and its source refiner; its _retarget then
        # applies the joint filter if one is set
        src = r.run(scans, vertices=False)["source_joints"]
        if jf[0] < 1:
            src = RootFilter(*jf).run(src)
        pad = lambda a: np.concatenate([a, np.full((frames - len(a),) + a.shape[1:], np.nan)])
        out["source"].append(pad(src.astype(np.float64)))
        out["smoothed"].append(pad(np.concatenate(r.source_refiner.seen)))
        out["truth"].append(pad(posed.joints.astype(np.float64)))
        out["clip"].append(ci)
        out["contacts"].append(pad(np.asarray(r.contacts, np.float64)[:frames]))
        out["floors"].append(pad(np.array([float(s[:, 2].min()) for s in scans])))     # each scan's lowest point
        out["leg_rule"].append(r.rest_joints[0, 2] * r.leg / r.rest_leg)
        out["height"].append(A.rest_joints[0, 2])
        out["target_height"].append(r.rest_joints[0, 2])
    return {k: np.asarray(v) for k, v in out.items()}


def cached_readings(path: Path, folder: Path, n: int, seed: int, jobs: int = 1, source_refiner: bool = True,
                    need=(), bent: bool = False) -> tuple[dict, bool]:
    """The :func:`readings` of ``folder`` (n sequences, ``seed``, ``bent``), from ``path`` if it holds those (the
    same :func:`weights_id`, n, seed and bent, and the arrays named in ``need``), else read and saved there with
    their key, the seconds they took and the processes; and whether they came from the file."""
    from ..engine.dataset import BEND_SMOOTH      # bent readings of another bent_legs smoothing are not these
    key = f"{weights_id(folder, source_refiner)}_{n}_{seed}" + (
        f"_bent{BEND[0]:g}-{BEND[1]:g}_smooth{BEND_SMOOTH:g}" if bent else "")
    if path.exists():
        with np.load(path, allow_pickle=False) as f:
            d = {k: f[k] for k in f.files}
        if str(d.get("key")) == key and set(need) <= set(d):
            return d, True
        print(f"{path} holds other readings ({d.get('key')}): reading again ({key})")
    t0 = time.time()
    d = readings(folder, n, seed, jobs=jobs, source_refiner=source_refiner, bent=bent)
    d["key"], d["build_s"], d["jobs"] = np.array(key), np.float64(time.time() - t0), np.int64(jobs)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **d)
    return d, False


def weights_id(folder: Path, source_refiner: bool = True, point_refiner: bool | None = None,
               second_point_refiner: bool | None = None) -> str:
    """What the readings depend on: the folder's networks and refiners (the source refiner only with
    ``source_refiner``; the point refiner, which reads the source refiner's joints, only with ``point_refiner``,
    by default as ``source_refiner``; the second point refiner only with ``second_point_refiner``, by default as
    ``point_refiner``), and the runtime's settings (the height rule's aside: the readings use the
    leg ratio's heights; ``point_smoothing`` only with both point refiners: without them it does nothing, and the
    second one's fit reads the first unsmoothed)."""
    point_refiner = source_refiner if point_refiner is None else point_refiner
    second_point_refiner = point_refiner if second_point_refiner is None else second_point_refiner
    settings = json.loads((folder / "runtime.json").read_text())
    for k in ("height_model", "height_rule", "height_bias"):     # the readings are made with the leg ratio
        settings.pop(k, None)
    if not (point_refiner and second_point_refiner):
        settings.pop("point_smoothing", None)
    h = hashlib.sha256()
    for f in sorted(list(folder.glob("*.safetensors")) + list(folder.glob("*.npz"))):
        if (f.name == "source_refiner.npz" and not source_refiner) or (f.name == "point_refiner.npz" and not point_refiner) \
                or (f.name == "point_refiner_2.npz" and not second_point_refiner):
            continue        # the readings are made without it
        h.update(f.name.encode() + f.read_bytes())
    h.update(json.dumps(settings, sort_keys=True).encode())
    return h.hexdigest()[:16]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.training.height", description=__doc__.splitlines()[0])
    ap.add_argument("--runtime", type=Path, default=Path("nets/weights/compact"))
    ap.add_argument("--sequences", type=int, default=600)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--jobs", type=int, default=1, help="processes reading the sequences")
    ap.add_argument("--lam", type=float, nargs="+", default=[0.1, 0.3, 1.0, 3.0, 10.0])
    ap.add_argument("--data", type=Path, default=Path("cache/height_readings.npz"),
                    help="the readings (.npz; built once, reused while the folder's weights, settings, "
                         "--sequences and --seed are the same)")
    ap.add_argument("--out", type=Path, default=Path("docs/height_model.md"))
    ap.add_argument("--write", action="store_true", help="write the chosen model to the folder's runtime.json")
    a = ap.parse_args(argv)
    if a.data.suffix != ".npz":
        ap.error("--data must name an .npz file")
    if a.sequences < 10:
        ap.error("--sequences must be at least 10 (five folds of cross-validation)")
    d, _ = cached_readings(a.data, a.runtime, a.sequences, a.seed, a.jobs, need=("floors",))
    h, hb = d["height"].astype(np.float64), d["target_height"].astype(np.float64)
    settings = json.loads((a.runtime / "runtime.json").read_text())
    q = settings.get("height_quantile", HEIGHT_QUANTILE)
    contact = settings.get("contact_scale")
    turned = lambda est: with_contact(est, d["contacts"], hb, contact, settings.get("contact_weight", CONTACT_WEIGHT))
    rel = lambda e: np.abs(e / h - 1)
    X, y = features(d["source"]), np.log(h)
    rule = d["leg_rule"].astype(np.float64)
    rows = [(f"leg ratio, {q:g}th percentile (the runtime without a model)", rel(rule), None)]
    if contact is not None:
        rows.append((f"the leg ratio, then the contact scale ({contact:g}th percentile): the runtime without a model",
                     rel(turned(rule)), None))

    def add(name, est, choice):
        """A row of the estimate alone and, with a contact scale in the settings, one of it so turned; the
        ``choice`` goes with the row of the runtime's whole rule."""
        rows.append((name, rel(est), None if contact is not None else choice))
        if contact is not None:
            rows.append((f"{name}, then the contact scale", rel(turned(est)), choice))
    if "floors" in d:       # (readings of an earlier version lack the scans' lowest points)
        column = bones_column(d["source"], d["floors"], q)
        rows.append(("bones column: ankle above the floor + thigh + shin + pelvis above the hips, as read",
                     rel(column), None))
        add("bones column, times a factor fitted on the other folds (5-fold cross-validated)",
            bias_cross_validated(column, h), ("bones", None))
    for lam in a.lam:
        cv = np.exp(cross_validated(X, y, lam))      # one sequence a body: folds by body
        add(f"bone-length model, ridge {lam:g} (5-fold cross-validated)", cv, ("ridge", lam))
    best = min((r for r in rows if r[2] is not None), key=lambda r: r[1].mean())
    lines = ["## The source pelvis-height model (root rule scale) on fresh sequences\n",
             f"Command: `python -m nets.training.height --runtime {a.runtime} --sequences {len(h)} --seed {a.seed}`; "
             f"{len(h)} sequences of up to {d['source'].shape[1]} frames of the training clips, each on a fresh "
             "body (the whole phenotype space) scanned as SPEC 6 scans are and retargeted onto another by the runtime "
             f"(weights and settings `{d['key']}`); relative error |estimate / truth - 1| of the source's T-pose "
             "pelvis height. Features: the logs of the 85th and 50th "
             f"percentiles of {len(BONE_GROUPS)} bone lengths (left/right averaged) over the frames.\n",
             "| estimate | mean | 95th percentile | worst |", "|---|---:|---:|---:|"]
    for name, e, _ in rows:
        lines.append(f"| {name} | {e.mean():.4f} | {np.percentile(e, 95):.4f} | {e.max():.4f} |")
    kind, lam = best[2]
    if kind == "bones":
        bias = float(np.exp(np.mean(np.log(h / column))))
        if not 0.8 <= bias <= 1.25:         # the runtime's range for height_bias
            raise SystemExit(f"the bones column's factor {bias:.4f} is outside 0.8 to 1.25: the runtime would refuse it")
        chosen = {"height_rule": "bones", "height_bias": round(bias, 5)}
        what = f"the bones column times {bias:.4f}"
    else:
        w, b = fit(X, y, lam)
        chosen = {"height_model": {"quantiles": list(QUANTILES), "weights": [round(float(v), 6) for v in w],
                                   "bias": round(b, 6)}}
        what = f"ridge {lam:g}"
    lines.append(f"\nChosen: {what} (the lowest mean of the runtime's whole rule), fitted on all "
                 f"{len(h)} sequences (the readings, `{a.data}`, took {float(d.get('build_s', np.nan)):.0f} s to build in "
                 f"{int(d.get('jobs', 1))} processes, `--jobs`).")
    now = ("the bones column" if settings.get("height_rule") == "bones" else "the bone-length model"
           if "height_model" in settings else "the leg ratio")
    lines.append(f"{'Written to' if a.write else 'Not written to (no `--write`)'} `{a.runtime / 'runtime.json'}`, "
                 f"which {'now reads' if a.write else 'reads'} the source's pelvis height by "
                 f"{what if a.write else now}.")
    text = "\n".join(lines) + "\n"
    print(text)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    if a.write:
        for k in ("height_model", "height_rule", "height_bias"):
            settings.pop(k, None)
        settings.update(chosen)
        (a.runtime / "runtime.json").write_text(json.dumps(settings) + "\n")
        print(f"wrote {', '.join(chosen)} to {a.runtime / 'runtime.json'}")
    else:
        print(json.dumps(chosen))


if __name__ == "__main__":
    main()
