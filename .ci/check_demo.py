"""CI: the outputs of `make demo` exist and load (the README's main command cannot silently break).

    .venv/bin/python .ci/check_demo.py out/demo
"""
import os
import sys
from pathlib import Path

import numpy as np

SPEC7 = {"vertices": 3, "joints": 3, "rotations": 3, "root": 2, "rest_joints": 2, "weights": 2,
         "source_joints": 3, "fps": 0}


def main(folder: Path) -> int:
    problems = []
    for name in ("retarget.glb", "retarget.npz", "retarget.blend", "preview.png"):
        if not (folder / name).is_file() or (folder / name).stat().st_size == 0:
            problems.append(f"{name} missing or empty")
    if problems:
        print("demo check FAILED: " + "; ".join(problems))
        return 1
    with np.load(folder / "retarget.npz", allow_pickle=False) as d:
        for k, nd in SPEC7.items():
            if k not in d.files or d[k].ndim != nd:
                problems.append(f"npz key {k} missing or of rank {d[k].ndim if k in d.files else '-'}")
        F = len(d["joints"]) if "joints" in d.files else 0
        if F and not np.isfinite(d["vertices"]).all():
            problems.append("npz vertices not finite")
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=str(folder / "retarget.glb"))
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    meshes = [o for o in bpy.data.objects if o.type == "MESH" and o.vertex_groups
              and any(m.type == "ARMATURE" for m in o.modifiers)]
    if len(arms) != 1 or len(arms[0].data.bones) != 22:
        problems.append(f"GLB re-import: {len(arms)} armatures")
    if not meshes or not meshes[0].vertex_groups:
        problems.append("GLB re-import: no skinned mesh")
    if len(bpy.data.actions) < 1:
        problems.append("GLB re-import: no animation")
    if problems:
        print("demo check FAILED: " + "; ".join(problems))
        return 1
    print(f"demo check ok: npz {F} frames with the SPEC 7 keys; GLB re-imports with 22 bones, "
          f"{len(meshes[0].vertex_groups)} vertex groups, {len(bpy.data.actions)} action(s)")
    return 0


if __name__ == "__main__":
    code = main(Path(sys.argv[1] if len(sys.argv) > 1 else "out/demo"))
    sys.stdout.flush()
    os._exit(code)
