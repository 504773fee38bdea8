"""Inference speed per frame on this machine, written to a file.

    python -m nets.benchmark [--frames 200] [--out docs/benchmark.md]

For each preset (``compact``, ``paper``; networks with the shipped weights when
present, else freshly initialised, which runs at the same speed): SKR on one
2048-point scan, one SMRM step, FK + LBS of a 14k-vertex target, and the whole
online ``Retargeter.step``; median milliseconds over the frames.
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from ..core.config import PRESETS
from ..models.kinematics import forward_kinematics, linear_blend_skinning
from ..retarget import WEIGHTS_DIR, Retargeter
from ..models.skin import SKIN
from ..models.skr import SKR
from ..models.smrm import SMRM
from ..training.train import save_weights


def _timeit(fn, n):
    fn()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1000 * float(np.median(ts))


def bench_preset(preset: str, frames: int, target: np.ndarray, faces, scans, tmp: Path) -> dict:
    folder = _weights_folder(preset, tmp)
    r = Retargeter(target, faces, folder, preset)
    it = iter(range(10 ** 9))
    with torch.no_grad():
        pts = torch.from_numpy(scans[0][:r.n_points])[None]
        t_skr = _timeit(lambda: r.skr(pts), frames)
        src = r.skr(pts)
        r._retarget(src)  # initialise the state
        t_smrm = _timeit(lambda: r.smrm(src[None], src[:1, 0], r.source_height[None], r.rest_joints[None], r.state),
                         frames)
        q = torch.nn.functional.normalize(torch.randn(1, 22, 4), dim=-1)
        root = r.rest_joints[0][None]

        def fk_lbs():
            J, G = forward_kinematics(q, root, r.rest_joints)
            linear_blend_skinning(r.vertices, r.weights, G, J, r.rest_joints)
        t_lbs = _timeit(fk_lbs, frames)
        r.reset()
        t_step = _timeit(lambda: r.step(scans[next(it) % len(scans)]), frames)
    params = sum(p.numel() for m in (r.skr, r.smrm, r.skin) for p in m.parameters())
    return {"preset": preset, "parameters": params, "skr_ms": t_skr, "smrm_step_ms": t_smrm,
            "fk_lbs_ms": t_lbs, "step_ms": t_step, "frames_per_s": 1000 / t_step, "skr_points": r.n_points}


def bench_preset_numpy(preset: str, frames: int, target: np.ndarray, faces, scans, tmp: Path) -> dict:
    from . import runtime_np as rnp
    folder = _weights_folder(preset, tmp)
    r = rnp.NumpyRetargeter(target, faces, folder, preset)
    it = iter(range(10 ** 9))
    pts = scans[0][:r.n_points][None]
    t_skr = _timeit(lambda: r.skr(pts), frames)
    src = r.skr(pts)
    r._retarget(src)
    h = np.array([r.source_height], np.float32)
    t_smrm = _timeit(lambda: r.smrm(src[None], src[:1, 0], h, r.rest_joints[None], r.state), frames)
    q = np.random.default_rng(0).normal(size=(1, 22, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    root = r.rest_joints[0][None]

    def fk_lbs():
        J, G = rnp.forward_kinematics(q, root, r.rest_joints)
        rnp.linear_blend_skinning(r.vertices, r.weights, G, J, r.rest_joints)
    t_lbs = _timeit(fk_lbs, frames)
    r.reset()
    t_step = _timeit(lambda: r.step(scans[next(it) % len(scans)]), frames)
    params = sum(v.size for n in ("skr", "smrm", "skin") for v in rnp.read_safetensors(folder / f"{n}.safetensors")[0].values())
    return {"preset": preset, "parameters": params, "skr_ms": t_skr, "smrm_step_ms": t_smrm,
            "fk_lbs_ms": t_lbs, "step_ms": t_step, "frames_per_s": 1000 / t_step, "skr_points": r.n_points}


def _weights_folder(preset: str, tmp: Path) -> Path:
    folder = WEIGHTS_DIR / preset
    if not (folder / "skr.safetensors").exists():
        folder = tmp / preset
        folder.mkdir(parents=True, exist_ok=True)
        for name, cls, cfg in zip(("skr", "smrm", "skin"), (SKR, SMRM, SKIN), PRESETS[preset]):
            save_weights(cls(cfg), folder / f"{name}.safetensors", preset)
    return folder


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.benchmark", description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--out", type=Path, default=Path("docs/benchmark.md"))
    ap.add_argument("--runtime", choices=["torch", "numpy"], default="torch")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    from ..engine.bodies import TEST_BODIES, get_bodies
    from ..engine.synth import synthesize_scan
    body = get_bodies([TEST_BODIES["tall_heavy_male"]], ["tall_heavy_male"])[0]
    rng = np.random.default_rng(0)
    scans = [synthesize_scan(body.vertices, body.faces, rng) for _ in range(16)]
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        bench = bench_preset if a.runtime == "torch" else bench_preset_numpy
        rows = [bench(p, a.frames, body.vertices, body.faces, scans, Path(tmp)) for p in ("compact", "paper")]
    info = {"machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads",
            "torch": torch.__version__, "target_vertices": int(len(body.vertices)), "scan_points": 2048}
    lines = [f"## Inference speed per frame ({a.runtime} runtime)\n",
             f"Command: `python -m nets.benchmark{' --runtime numpy' if a.runtime == 'numpy' else ''}`; "
             f"{info['machine']}, torch {info['torch']}, numpy {np.__version__}; "
             f"target {info['target_vertices']} vertices, scans of 2048 points (SKR reads its preset's point count); "
             f"median over {a.frames} frames.\n",
             "| preset | parameters | SKR ms | SMRM step ms | FK + LBS ms | whole step ms | frames/s |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['preset']} | {r['parameters']:,} | {r['skr_ms']:.2f} | {r['smrm_step_ms']:.2f} | "
                     f"{r['fk_lbs_ms']:.2f} | {r['step_ms']:.2f} | {r['frames_per_s']:.0f} |")
    text = "\n".join(lines) + "\n"
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    a.out.with_suffix(".json").write_text(json.dumps({"info": info, "rows": rows}, indent=1))
    print(text)


if __name__ == "__main__":
    main()
