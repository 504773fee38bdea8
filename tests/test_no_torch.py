"""The shipped part runs where torch cannot be imported (a stock Blender's Python has numpy only).

``python -m nets.retarget`` runs in a Python whose import system refuses torch, roma, anny and scipy,
writes the same file as the Retargeter, and leaves none of them imported; importing the runtime
(with torch available) does not import torch either.
"""
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "nets" / "data" / "demo"
BLOCKED = ("torch", "roma", "anny", "scipy")
FLOAT32_ROUNDING = 2e-5     # the command against the Retargeter in this process (see tests/test_runtime.py)

RUN_BLOCKED = '''
import importlib.abc, runpy, sys
BLOCKED = set({blocked!r})

class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(name + " is blocked for this test")
        return None

sys.meta_path.insert(0, Block())
try:
    import torch
except ImportError:
    pass
else:
    raise SystemExit("the blocker does not work")
sys.argv = ["nets.retarget"] + {argv!r}
code = 0
try:
    runpy.run_module("nets.retarget", run_name="__main__", alter_sys=True)
except SystemExit as e:
    code = e.code
loaded = sorted({{m.split(".")[0] for m in sys.modules}} & BLOCKED)
print("LOADED", loaded)
sys.exit(code if not loaded else 3)
'''


def test_command_runs_without_torch_roma_anny_scipy(random_weights, tmp_path):
    from nets.core.inputs import load_points_file, load_source
    from nets.runtime.retargeter import Retargeter
    folder, _ = random_weights
    scans = load_source(DEMO / "source")[:5]
    src = tmp_path / "source"
    src.mkdir()
    import trimesh
    for i, s in enumerate(scans):       # a folder of PLY frames, as a user gives it
        (src / f"frame_{i}.ply").write_bytes(trimesh.PointCloud(s).export(file_type="ply"))
    out = tmp_path / "out.npz"
    argv = ["--source", str(src), "--target", str(DEMO / "target.ply"), "--out", str(out), "--weights", str(folder)]
    p = subprocess.run([sys.executable, "-c", RUN_BLOCKED.format(blocked=BLOCKED, argv=argv)], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    assert "LOADED []" in p.stdout
    V, F = load_points_file(DEMO / "target.ply")
    r = Retargeter(V, F, folder)
    ref = {**r.run(load_source(src)), **r.static_outputs()}
    with np.load(out) as d:
        assert set(d.files) == set(ref) | {"fps"}
        for k, v in ref.items():
            assert np.abs(d[k] - v).max() < FLOAT32_ROUNDING, k


def test_importing_the_runtime_imports_no_torch():
    code = ("import sys, nets, nets.retarget, nets.runtime, nets.runtime.cli, nets.runtime.networks, "
            "nets.runtime.weights, nets.core.canonical, nets.core.config, nets.core.filters, nets.core.ik, "
            "nets.core.inputs, nets.core.kinematics, nets.core.quat, nets.core.skeleton\n"
            f"print(sorted({{m.split('.')[0] for m in sys.modules}} & {set(BLOCKED)!r}))")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.strip() == "[]", p.stdout
