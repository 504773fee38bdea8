"""Run in a bpy process where ``import torch`` fails (blocked before anything imports it):
install the zip, enable, import, retarget, export GLB; print a JSON report."""
import importlib.abc
import sys


class _BlockTorch(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ImportError("torch is blocked for this test")
        return None


sys.meta_path.insert(0, _BlockTorch())

import json  # noqa: E402
from pathlib import Path  # noqa: E402

import bpy  # noqa: E402
import numpy as np  # noqa: E402

zip_path, case, work = (Path(a) for a in sys.argv[sys.argv.index("--") + 1:][:3])
R = {}
try:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo="user_default", enable_on_install=True)
    bpy.ops.scan_retarget.import_scans(directory=str(case / "source"))
    bpy.ops.scan_retarget.import_target(filepath=str(case / "target.ply"))
    R["retarget"] = list(bpy.ops.scan_retarget.retarget(save_npz=str(work / "numpy.npz")))
    R["export"] = list(bpy.ops.scan_retarget.export(filepath=str(work / "numpy.glb")))
    R["glb_bytes"] = (work / "numpy.glb").stat().st_size
    R["frames"] = int(len(np.load(work / "numpy.npz")["vertices"]))
except Exception as e:  # noqa: BLE001
    import traceback
    R["exception"] = traceback.format_exc()
R["torch_imported"] = any(m == "torch" or m.startswith("torch.") for m in sys.modules)
print("REPORT " + json.dumps(R))
sys.stdout.flush()
import os  # noqa: E402
os._exit(0)   # the bpy 4.2 module can crash at interpreter exit after a glTF export
