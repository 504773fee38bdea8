"""Splits, motion cache, and the training / test set builders.

Commands (each shows a progress bar and prints where it wrote and how long it took)::

    python -m nets.engine.dataset motions              # convert every CMU clip (cached)
    python -m nets.engine.dataset train [--bodies 64]  # training data for SKR, SMRM, SKIN
    python -m nets.engine.dataset test                 # the test set: PLY scans, PLY target, gt.npz

Motion clips are split by CMU subject (``nets/data/splits.json``); training
bodies are drawn from ``ADULT_RANGE`` and the test bodies sit on phenotype
corners outside it (``nets.engine.bodies.TEST_BODIES``, plus a child and an elderly body).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .bodies import (ADULT_RANGE, ALL_AGES_RANGE, EXTRA_TEST_BODIES, TEST_BODIES, Body, cache_dir, save_cached,
                     get_bodies, sample_phenotypes)
from .bvh import load_motion
from .synth import ScanConfig, pose_sequence, retarget_root, sample_surface, synthesize_scans

SPLITS_FILE = Path(__file__).resolve().parent.parent / "data" / "splits.json"
MOCAP_DIR = Path(__file__).resolve().parent.parent.parent.parent / "shared" / "mocap"
SUBJECT_SPLIT = {"train": ["01", "02", "05", "06", "16", "29"], "val": ["03", "08"], "test": ["07", "09", "17"]}
TEST_CLIPS = ["07_01", "09_12", "17_10", "09_01", "07_12", "17_03"]
TEST_FRAMES = 150
BEND_SMOOTH = 3.0   # frames: the Gaussian that smooths bent_legs' lowering of the pelvis: the feet stay within a
                    # centimetre of the clip's lowest point on average, and the pelvis moves as smoothly as in the
                    # upright clip (tests/test_dataset.py measures both)


def mocap_dir() -> Path:
    import os
    d = Path(os.environ.get("SCAN_RETARGET_MOCAP", MOCAP_DIR))
    if not (d / "cmu").is_dir():
        raise FileNotFoundError(f"no CMU mocap at {d}/cmu: set SCAN_RETARGET_MOCAP to the shared/mocap folder")
    return d


def write_splits() -> dict:
    """Write ``nets/data/splits.json`` from the clips in the mocap folder."""
    clips = sorted(p.stem for p in (mocap_dir() / "cmu").glob("*/*.bvh"))
    splits = {name: [c for c in clips if c.split("_")[0] in subjects] for name, subjects in SUBJECT_SPLIT.items()}
    splits["subjects"] = SUBJECT_SPLIT
    SPLITS_FILE.parent.mkdir(exist_ok=True)
    SPLITS_FILE.write_text(json.dumps(splits, indent=1) + "\n")
    return splits


def splits() -> dict:
    return json.loads(SPLITS_FILE.read_text()) if SPLITS_FILE.exists() else write_splits()


def clip_path(clip: str) -> Path:
    return mocap_dir() / "cmu" / clip.split("_")[0] / f"{clip}.bvh"


def motion(clip: str, fps: float = 30.0) -> dict:
    """Converted clip as a dict (rotations, root normalised, fps), cached in ``cache/motions``."""
    f = cache_dir() / "motions" / f"{clip}_{fps:g}fps.npz"
    if not f.exists():
        m = load_motion(clip_path(clip), fps=fps)
        save_cached(f, rotations=m.rotations, root=m.root, fps=np.float32(fps),
                 tpose_joints=m.tpose_joints, pelvis_height=np.float64(m.pelvis_height))
    with np.load(f, allow_pickle=False) as d:
        return {k: d[k] for k in d.files}


def motions(split: str, fps: float = 30.0, progress: bool = True) -> dict[str, dict]:
    names = splits()[split]
    return {c: motion(c, fps) for c in tqdm(names, desc=f"motions {split}", disable=not progress)}


def concat_motions(ms: dict[str, dict]) -> dict[str, np.ndarray]:
    """Concatenate clips: rotations (T, 22, 4), root (T, 3), clip_start (C+1,) offsets."""
    rots = [m["rotations"] for m in ms.values()]
    starts = np.cumsum([0] + [len(r) for r in rots])
    return {"rotations": np.concatenate(rots), "root": np.concatenate([m["root"] for m in ms.values()]),
            "clip_start": starts.astype(np.int64), "clips": np.array(list(ms.keys()))}


def training_bodies(n: int, seed: int, all_ages: bool = False) -> list[Body]:
    rng = np.random.default_rng(seed)
    return get_bodies(sample_phenotypes(n, rng, ALL_AGES_RANGE if all_ages else ADULT_RANGE))


def barycentric_weights(body: Body, fi: np.ndarray, bary: np.ndarray) -> np.ndarray:
    w = (body.weights[body.faces[fi]] * bary[:, :, None]).sum(1)
    return (w / w.sum(1, keepdims=True)).astype(np.float32)


def build_split(split: str, n_bodies: int, seed: int, skr_samples: int, points: int,
                skin_points: int, skin_poses: int, out: Path, all_ages: bool = False,
                max_clips: int | None = None) -> dict:
    """Write ``out/<split>.npz`` with the data of the three stages (``max_clips``: a small set for tests)."""
    rng = np.random.default_rng(seed + 1)
    ms = motions(split)
    if max_clips:
        ms = dict(list(ms.items())[:max_clips])
    ms = concat_motions(ms)
    bodies = training_bodies(n_bodies, seed, all_ages)
    T = len(ms["rotations"])
    # SKR: scan / joints pairs, random body, random frame
    per_body = int(np.ceil(skr_samples / n_bodies))
    skr_pts = np.zeros((per_body * n_bodies, points, 3), np.float16)
    skr_joints = np.zeros((per_body * n_bodies, 22, 3), np.float32)
    # SKIN: T-pose points with GT weights, and the same points posed
    skin_rest = np.zeros((n_bodies, skin_points, 3), np.float32)
    skin_w = np.zeros((n_bodies, skin_points, 22), np.float32)
    skin_rot = np.zeros((n_bodies, skin_poses, 22, 4), np.float32)
    skin_posed = np.zeros((n_bodies, skin_poses, skin_points, 3), np.float32)
    for b, body in enumerate(tqdm(bodies, desc=f"{split}: posing and scanning", disable=max_clips is not None)):
        frames = rng.integers(0, T, per_body)
        seq = pose_sequence(body, ms["rotations"][frames], retarget_root(ms["root"][frames], body))
        scans = synthesize_scans(seq.vertices, body.faces, rng, ScanConfig(points=(points, points)))
        skr_pts[b * per_body:(b + 1) * per_body] = np.stack(scans)
        skr_joints[b * per_body:(b + 1) * per_body] = seq.joints
        pts, fi, bary = sample_surface(body.vertices, body.faces, skin_points, rng, return_barycentric=True)
        skin_rest[b], skin_w[b] = pts, barycentric_weights(body, fi, bary)
        pf = rng.integers(0, T, skin_poses)
        root = np.tile(body.rest_joints[0], (skin_poses, 1))   # poses in place: SKIN sees rotations
        posed_body = Body(pts, body.faces[:0], skin_w[b], body.rest_joints, {})
        skin_rot[b] = ms["rotations"][pf]
        skin_posed[b] = pose_sequence(posed_body, skin_rot[b], root).vertices
    data = dict(
        motion_rotations=ms["rotations"], motion_root=ms["root"], motion_clip_start=ms["clip_start"],
        body_rest_joints=np.stack([b.rest_joints for b in bodies]),
        skr_points=skr_pts, skr_joints=skr_joints,
        skin_rest_points=skin_rest, skin_weights=skin_w, skin_rotations=skin_rot, skin_posed_points=skin_posed,
    )
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / f"{split}.npz", **data)
    return {k: v.shape for k, v in data.items()}


def write_ply(path: Path, points: np.ndarray, faces: np.ndarray | None = None) -> None:
    """Binary little-endian PLY of points (and triangles), in the given vertex order."""
    import trimesh
    if faces is None or len(faces) == 0:
        data = trimesh.PointCloud(points).export(file_type="ply")
    else:
        data = trimesh.Trimesh(points, faces, process=False).export(file_type="ply")
    Path(path).write_bytes(data)


def bent_legs(rotations: np.ndarray, root: np.ndarray, body: Body, degrees: float,
              smooth: float = BEND_SMOOTH) -> tuple[np.ndarray, np.ndarray]:
    """A clip's rotations (T, 22, 4) and normalised root (T, 3) with both legs bent ``degrees`` more at the knee
    (the thighs half that forward at the hips, the feet half that up at the ankles, so the shins lean forward
    and the soles stay level, as in a crouched walk), the root lowered so that the body's lowest point (posed
    on ``body``) stays where the clip had it: by how much that point rose in each frame, smoothed over time
    by a Gaussian of ``smooth`` frames (0: frame by frame). Unsmoothed, the lowering is the difference of two
    minima over the vertices, each with a kink wherever the lowest vertex moves from one foot (or toe, or
    heel) to another, at different frames in the two poses: a pelvis that jolts up and down every few frames
    (its acceleration 2 to 3 times the clip's), which no crouched walk has. Each extra bend turns a joint
    about the body's left-right axis (X, SPEC 2) in its rest frame: R' = R B."""
    import torch
    from scipy.ndimage import gaussian_filter1d
    from .pool import bend_legs         # the bend itself, as SKR's bent-leg training scans have it
    q = torch.from_numpy(np.asarray(rotations, np.float32))
    q = bend_legs(q, torch.full((len(q),), float(degrees))).numpy()
    placed = retarget_root(root, body)
    low = lambda rots: pose_sequence(body, rots, placed).vertices[..., 2].min(1)
    lowered = np.asarray(root, np.float32).copy()
    rise = (low(q) - low(rotations)) / body.pelvis_height
    if smooth:
        rise = gaussian_filter1d(rise, smooth, mode="nearest")
    lowered[:, 2] -= rise.astype(np.float32)
    return q, lowered


def build_test_case(out: Path, clip: str, source: Body, target: Body, frames: int, rng: np.random.Generator,
                    scan_config: ScanConfig = ScanConfig(), speed: float = 1.0, bend: float = 0.0,
                    offset: int = 0) -> None:
    """One case: ``source/NNNN.ply`` scans, ``target.ply`` T-pose mesh, ``gt.npz``; with ``speed`` s, the clip
    played s times as fast (resampled at 30 / s frames a second, the frames then shown at 30); with ``bend``
    degrees, its legs bent that much more at the knees (:func:`bent_legs`, on the source body); with
    ``offset``, the case starts that many frames into the clip (after its calibration frames; frames as
    resampled, so at ``speed`` s each is 1 / (30 / s) s of the clip)."""
    if offset < 0:
        raise ValueError(f"offset must be >= 0 frames, got {offset}")
    m = motion(clip, fps=30.0 / speed)
    # a few CMU files hold more calibration frames (root exactly at the origin, rest pose): not motion
    start = int(np.argmax(np.abs(m["root"]).sum(1) > 0)) + offset
    if start >= len(m["root"]) - 2:
        raise ValueError(f"clip {clip} has {len(m['root'])} frames: none left after offset {offset}")
    rots, root = m["rotations"][start:start + frames], m["root"][start:start + frames]
    if bend:
        rots, root = bent_legs(rots, root, source, bend)
    src = pose_sequence(source, rots, retarget_root(root, source))
    gt = pose_sequence(target, rots, retarget_root(root, target))
    (out / "source").mkdir(parents=True, exist_ok=True)
    for i, scan in enumerate(synthesize_scans(src.vertices, source.faces, rng, scan_config)):
        write_ply(out / "source" / f"{i:04d}.ply", scan)
    write_ply(out / "target.ply", target.vertices, target.faces)
    np.savez_compressed(out / "gt.npz", vertices=gt.vertices, joints=gt.joints, rotations=gt.rotations,
                        root=gt.root, rest_joints=target.rest_joints, weights=target.weights,
                        source_joints=src.joints, fps=np.float32(30.0))
    (out / "case.json").write_text(json.dumps({"clip": clip, "source": source.name, "target": target.name,
                                               "frames": int(len(rots)), "speed": speed,
                                               **({"offset": offset} if offset else {}),
                                               **({"bend": bend, "bend_smooth": BEND_SMOOTH} if bend else {})},
                                              indent=1))


def build_test_set(out: Path, frames: int = TEST_FRAMES, seed: int = 7) -> list[dict]:
    """Cases for every test body as target, with another test body as source, over the test clips."""
    rng = np.random.default_rng(seed)
    adults = get_bodies(list(TEST_BODIES.values()), list(TEST_BODIES))
    extra = get_bodies(list(EXTRA_TEST_BODIES.values()), list(EXTRA_TEST_BODIES))
    cases = []
    for group, targets in (("adult", adults), ("child_elderly", extra)):
        for i, target in enumerate(targets):
            source = adults[(i + 1) % len(adults)]
            clip = TEST_CLIPS[len(cases) % len(TEST_CLIPS)]
            name = f"{group}_{target.name}_{clip}"
            cases.append({"name": name, "group": group, "clip": clip, "source": source.name, "target": target.name})
    for c in tqdm(cases, desc="test cases"):
        src = next(b for b in adults if b.name == c["source"])
        tgt = next(b for b in adults + extra if b.name == c["target"])
        build_test_case(out / c["name"], c["clip"], src, tgt, frames, rng)
    (out / "cases.json").write_text(json.dumps(cases, indent=1) + "\n")
    return cases


def _size(path: Path) -> str:
    n = sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())
    return f"{n / 2**20:.1f} MiB"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.dataset", description="build Scan Retarget data")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("motions", help="convert all CMU clips to the SPEC representation (cached)")
    t = sub.add_parser("train", help="training + validation data for the three networks")
    t.add_argument("--bodies", type=int, default=64)
    t.add_argument("--val-bodies", type=int, default=8)
    t.add_argument("--skr-samples", type=int, default=12800)
    t.add_argument("--points", type=int, default=2048)
    t.add_argument("--skin-points", type=int, default=2048)
    t.add_argument("--skin-poses", type=int, default=16)
    t.add_argument("--all-ages", action="store_true", help="sample children and elderly bodies too")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", type=Path, default=None)
    s = sub.add_parser("test", help="the test set (PLY scans, PLY target, gt.npz per case)")
    s.add_argument("--frames", type=int, default=TEST_FRAMES)
    s.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    t0 = time.time()
    if a.cmd == "motions":
        write_splits()
        for split in ("train", "val", "test"):
            motions(split)
        print(f"converted clips to {cache_dir() / 'motions'} in {time.time() - t0:.0f} s")
    elif a.cmd == "train":
        out = a.out or cache_dir() / "train"
        write_splits()
        build_split("train", a.bodies, a.seed, a.skr_samples, a.points, a.skin_points, a.skin_poses, out, a.all_ages)
        build_split("val", a.val_bodies, a.seed + 1000, max(a.skr_samples // 10, a.val_bodies), a.points,
                    a.skin_points, a.skin_poses // 2 or 1, out, a.all_ages)
        print(f"wrote {out} ({_size(out)}) in {time.time() - t0:.0f} s")
    else:
        out = a.out or cache_dir() / "testset"
        cases = build_test_set(out, a.frames)
        print(f"wrote {len(cases)} cases to {out} ({_size(out)}) in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
