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
import math
import os
import re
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
    inputs = {Path(a.target).resolve()}
    src = Path(a.source).resolve()
    try:
        inputs |= set(src.iterdir()) if src.is_dir() else {src}
    except OSError:   # an unreadable source: the import says so
        pass
    inputs = {p.resolve() for p in inputs}
    for key, path in out.items():
        if path.resolve() in inputs:
            raise ValueError(f"--{key.replace('_', '-')} {path} is an input file: choose another name")
        if path.is_dir():
            raise ValueError(f"--{key.replace('_', '-')} {path} is a folder, not a file name")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ValueError(f"cannot create the folder of --{key.replace('_', '-')} {path}: {e.strerror}") from None
    return out


def operator_message(e: BaseException) -> str:
    """The one-line report of a failed operator: the bpy module raises it as ``RuntimeError('Error: ...')``."""
    lines = [line.strip() for line in str(e).strip().splitlines() if line.strip()]
    msg = lines[0] if lines else type(e).__name__
    msg = re.sub(r"^Operator bpy\.ops\.[\w.]+\.poll\(\)\s*", "", msg)   # a poll() refusal, with its message
    return msg[len("Error: "):] if msg.startswith("Error: ") else msg


def run_steps(bpy, steps) -> None:
    """Call the operators in order; a failure raises ``ValueError`` with the operator's own message."""
    for op, args in steps:
        try:
            res = getattr(bpy.ops.scan_retarget, op)(**args)
        except RuntimeError as e:   # the operator reported an error (or its poll failed)
            raise ValueError(operator_message(e)) from None
        if "FINISHED" not in res:
            raise ValueError(f"{op} was cancelled")


def main(argv=None) -> int:
    argv = sys.argv[sys.argv.index("--") + 1:] if argv is None and "--" in sys.argv else (argv or sys.argv[1:])
    ap = argparse.ArgumentParser(prog="ops/headless.py", description="retarget a scan sequence headless")
    ap.add_argument("--source", required=True)
    ap.add_argument("--target", required=True)
    ap.add_argument("--export", required=True, help="out.glb, out.gltf or out.fbx")
    ap.add_argument("--save-npz", default="")
    ap.add_argument("--save-blend", default="")
    ap.add_argument("--preset", default="compact", choices=("compact", "paper"))
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--in-place", action="store_true")
    a = ap.parse_args(argv)
    try:
        outputs = prepare_outputs(a)
        if not (math.isfinite(a.fps) and 1 <= a.fps <= 240):
            raise ValueError(f"--fps {a.fps}: give the frame rate of the scans, 1 to 240")
        try:
            import bpy
        except ImportError:
            raise ValueError("this Python has no bpy module: run it in Blender (blender --background --python "
                             "ops/headless.py -- ...) or in a Python with the bpy package") from None
        load_extension()
        bpy.ops.wm.read_factory_settings(use_empty=True)
        s = bpy.context.scene.scan_retarget
        s.preset, s.in_place = a.preset, a.in_place
        src = str(Path(a.source).resolve())
        kw = {"filepath": src} if src.lower().endswith(".npz") else {"directory": src}
        run_steps(bpy, [("import_scans", dict(kw, fps=a.fps)),
                        ("import_target", {"filepath": str(Path(a.target).resolve())}),
                        ("retarget", {"save_npz": str(outputs.get("save_npz", ""))}),
                        ("export", {"filepath": str(outputs["export"])})])
        if a.save_blend:
            try:
                bpy.ops.wm.save_as_mainfile(filepath=str(outputs["save_blend"]))
            except RuntimeError as e:
                raise ValueError(f"--save-blend {outputs['save_blend']}: {operator_message(e)}") from None
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"exported {a.export}")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)   # the bpy 4.2 module can crash at exit after a glTF export
