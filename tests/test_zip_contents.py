"""The extension zip ships only what runs: built with Blender's own tool (as ``make zip`` and
tests/test_blender_extension.py build it), then opened and read.

It must hold no module of the data engine, the torch models, training or evaluation, no dev tool or
test, and no Python file that imports torch, anny or roma (read with ast, lazy imports included);
it must hold the numpy runtime, the shipped weights and the trimesh wheel, and every module that a
shipped module imports relatively must be in it.
"""
import ast
import importlib.util
import subprocess
import sys
import zipfile
from pathlib import Path, PurePosixPath

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXCLUDED = ("nets/models/", "nets/engine/", "nets/training/", "nets/evaluation/", "dev/", "tests/")
HEAVY = {"torch", "anny", "roma"}


def blender_ext_tool() -> Path:
    """Blender's extension tool inside the bpy module's folder, found without importing bpy."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.origin:
        pytest.skip("the bpy module (Blender's extension tool) is not installed")
    tools = sorted(Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not tools:
        pytest.skip("no blender_ext.py in the bpy module")
    return tools[-1]


@pytest.fixture(scope="module")
def zip_files(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    p = subprocess.run([sys.executable, str(blender_ext_tool()), "build", "--source-dir", str(ROOT),
                        "--output-dir", str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    z = next(out.glob("scan_retarget-*.zip"))
    with zipfile.ZipFile(z) as f:
        return {n: f.read(n) for n in f.namelist() if not n.endswith("/")}


def imported_modules(source: str, name: str):
    """(top-level names of absolute imports, (level, module, names) of relative ones), every statement."""
    absolute, relative = set(), []
    for n in ast.walk(ast.parse(source, name)):
        if isinstance(n, ast.Import):
            absolute |= {a.name.split(".")[0] for a in n.names}
        elif isinstance(n, ast.ImportFrom):
            if n.level:
                relative.append((n.level, n.module, [a.name for a in n.names], n.lineno))
            else:
                absolute.add(n.module.split(".")[0])
    return absolute, relative


def test_no_engine_training_evaluation_dev_or_tests(zip_files):
    bad = [n for n in zip_files if n.startswith(EXCLUDED)]
    assert not bad, bad


def test_no_python_file_imports_torch_anny_or_roma(zip_files):
    bad = []
    for n, data in zip_files.items():
        if n.endswith(".py"):
            heavy = imported_modules(data.decode(), n)[0] & HEAVY
            bad += [f"{n} imports {m}" for m in sorted(heavy)]
    assert not bad, "\n".join(bad)
    assert not [n for n in zip_files if n.startswith("wheels/") and any(h in n.lower() for h in HEAVY)]


def test_the_runtime_weights_and_wheel_are_there(zip_files):
    need = ["blender_manifest.toml", "__init__.py", "nets/__init__.py", "nets/retarget.py",
            "nets/runtime/__init__.py", "nets/runtime/networks.py", "nets/runtime/retargeter.py",
            "nets/runtime/weights.py", "nets/runtime/rest_refine.py", "nets/runtime/source_refine.py", "nets/core/quat.py", "nets/core/kinematics.py",
            *(f"nets/weights/compact/{k}.safetensors" for k in ("skr", "smrm", "skin")),
            "nets/weights/compact/runtime.json", "nets/weights/compact/rest_refiner.npz",
            "nets/weights/compact/source_refiner.npz"]
    assert [n for n in need if n not in zip_files] == []
    assert any(n.startswith("wheels/trimesh-") and n.endswith(".whl") for n in zip_files)


def test_every_relative_import_of_a_shipped_module_is_shipped(zip_files):
    """The zip stands alone: what a shipped file imports from the extension's own package is in the zip."""
    def exists(parts):
        p = "/".join(parts)
        return (f"{p}.py" in zip_files) or (f"{p}/__init__.py" if p else "__init__.py") in zip_files

    missing = []
    for n, data in zip_files.items():
        if not n.endswith(".py"):
            continue
        path = PurePosixPath(n)
        pkg = list(path.parent.parts) if path.parent.parts != (".",) else []
        for level, module, names, line in imported_modules(data.decode(), n)[1]:
            if level - 1 > len(pkg):
                missing.append(f"{n}:{line}: relative import above the extension")
                continue
            base = pkg[:len(pkg) - (level - 1)] + (module.split(".") if module else [])
            if not exists(base):
                missing.append(f"{n}:{line}: {'.'.join(base) or '(the extension)'} is not in the zip")
            elif not module:   # from . import x: x is a module of the package or a name in its __init__
                for x in names:
                    src = zip_files.get("/".join(base + ["__init__.py"]), b"").decode()
                    if not exists(base + [x]) and x not in src:
                        missing.append(f"{n}:{line}: {'.'.join(base + [x])} is not in the zip")
    assert not missing, "\n".join(missing)
