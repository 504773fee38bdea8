"""Headless retargeting in Blender (or plain Python with the ``bpy`` module).

    blender --background --python ops/headless.py -- --source S --target T --export out.glb \
        [--save-npz out.npz] [--save-blend out.blend] [--preset compact] [--in-place]
    python ops/headless.py --source S --target T --export out.fbx

It loads this checkout as the ``scan_retarget`` package (or uses the installed
extension), registers it, and drives the same operators as the sidebar.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from pathlib import Path


def load_extension():
    """The registered extension package: the installed one, or this checkout as ``scan_retarget``."""
    import addon_utils  # noqa: F401  (Blender's own module, present with bpy)
    import bpy
    if hasattr(bpy.ops.scan_retarget, "retarget") and "scan_retarget" in sys.modules:
        return sys.modules["scan_retarget"]
    root = Path(__file__).resolve().parent.parent
    spec = importlib.util.spec_from_file_location("scan_retarget", root / "__init__.py",
                                                  submodule_search_locations=[str(root)])
    pkg = importlib.util.module_from_spec(spec)
    sys.modules["scan_retarget"] = pkg
    spec.loader.exec_module(pkg)
    pkg.register()
    return pkg


EXPORT_SUFFIXES = (".glb", ".gltf", ".fbx")


def prepare_outputs(a) -> dict:
    """Check every output path and create its folder before any work (a fresh clone has no ``out/``)."""
    out = {"export": Path(a.export).resolve()}
    if out["export"].suffix.lower() not in EXPORT_SUFFIXES:
        raise ValueError(f"--export {a.export}: the file must end in {', '.join(EXPORT_SUFFIXES)}")
    if a.save_npz:
        out["save_npz"] = Path(a.save_npz).resolve()
    if a.save_blend:
        out["save_blend"] = Path(a.save_blend).resolve()
    for key, path in out.items():
        if path.is_dir():
            raise ValueError(f"--{key.replace('_', '-')} {path} is a folder, not a file name")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ValueError(f"cannot create the folder of --{key.replace('_', '-')} {path}: {e.strerror}") from None
    return out


def main(argv=None) -> int:
    argv = sys.argv[sys.argv.index("--") + 1:] if argv is None and "--" in sys.argv else (argv or sys.argv[1:])
    ap = argparse.ArgumentParser(prog="ops/headless.py", description="retarget a scan sequence headless")
    ap.add_argument("--source", required=True)
    ap.add_argument("--target", required=True)
    ap.add_argument("--export", required=True, help="out.glb, out.gltf or out.fbx")
    ap.add_argument("--save-npz", default="")
    ap.add_argument("--save-blend", default="")
    ap.add_argument("--preset", default="compact")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--in-place", action="store_true")
    a = ap.parse_args(argv)
    try:
        outputs = prepare_outputs(a)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import bpy
    load_extension()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    s = bpy.context.scene.scan_retarget
    s.preset, s.in_place = a.preset, a.in_place
    src = str(Path(a.source).resolve())
    kw = {"filepath": src} if src.endswith(".npz") else {"directory": src}
    steps = [("import_scans", dict(kw, fps=a.fps)), ("import_target", {"filepath": str(Path(a.target).resolve())}),
             ("retarget", {"save_npz": str(outputs.get("save_npz", ""))}),
             ("export", {"filepath": str(outputs["export"])})]
    for op, args in steps:
        if "FINISHED" not in getattr(bpy.ops.scan_retarget, op)(**args):
            print(f"error: {op} failed", file=sys.stderr)
            return 2
    if a.save_blend:
        bpy.ops.wm.save_as_mainfile(filepath=str(outputs["save_blend"]))
    print(f"exported {a.export}")
    return 0


if __name__ == "__main__":
    code = main()
    if code:
        sys.exit(code)
