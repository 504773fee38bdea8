"""The built extension zip in a real bpy session with an isolated Blender user folder:
install, enable, the four operators on a small synthetic case, export FBX/GLB and re-import,
bad input, unregister."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nets.core.skeleton import JOINT_NAMES, PARENTS

ROOT = Path(__file__).resolve().parent.parent
FRAMES = 12
# the Python whose bpy module runs the sessions: this one, or another bpy version (`make test-blender-4.2`)
BPY_PYTHON = os.environ.get("SCAN_RETARGET_BPY_PYTHON") or sys.executable
BPY_VERSION = os.environ.get("SCAN_RETARGET_BPY_VERSION", "")


def build_zip(out: Path) -> Path:
    import bpy  # the module carries Blender's extension tool
    tool = Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
    out.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, str(tool), "build", "--source-dir", str(ROOT), "--output-dir", str(out)],
                   check=True, capture_output=True, timeout=300)
    z = next(out.glob("scan_retarget-*.zip"))
    subprocess.run([sys.executable, str(tool), "validate", str(z)], check=True, capture_output=True, timeout=300)
    return z


def isolated_env(tmp: Path) -> dict:
    return {**os.environ, "BLENDER_USER_CONFIG": str(tmp / "config"), "BLENDER_USER_SCRIPTS": str(tmp / "scripts"),
            "BLENDER_USER_RESOURCES": str(tmp / "resources"), "BLENDER_USER_EXTENSIONS": str(tmp / "extensions"),
            "BLENDER_USER_DATAFILES": str(tmp / "datafiles")}


def bpy_report(script: Path, tmp: Path, *args, timeout: int = 900) -> tuple[dict, Path]:
    """Run ``script`` in a bpy subprocess with an isolated user folder, as ``script -- ZIP [ARGS] WORK`` (the built
    zip, a fresh work folder): the JSON of the ``REPORT`` line it prints, and the work folder."""
    z = build_zip(tmp / "dist")
    work = tmp / "work"
    work.mkdir()
    p = subprocess.run([BPY_PYTHON, str(script), "--", str(z), *map(str, args), str(work)], cwd=tmp,
                       env=isolated_env(tmp), capture_output=True, text=True, timeout=timeout)
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("REPORT ")), None)
    assert line, p.stdout[-3000:] + p.stderr[-3000:]
    return json.loads(line[7:]), work


def scenario(report: dict, name: str) -> dict:
    """One scenario's record of a :func:`bpy_report`, which must not have raised."""
    if name not in report and os.environ.get("SCAN_RETARGET_SCENARIOS"):
        pytest.skip(f"scenario {name} not run (SCAN_RETARGET_SCENARIOS)")
    r = report[name]
    assert "exception" not in r, r["exception"]
    return r


@pytest.fixture(scope="module")
def session(tmp_path_factory, mid_body):
    pytest.importorskip("bpy")
    tmp = tmp_path_factory.mktemp("blender")
    from nets.engine.dataset import build_test_case
    build_test_case(tmp / "case", "07_01", mid_body, mid_body, FRAMES, np.random.default_rng(0))
    z = build_zip(tmp / "dist")
    (tmp / "work").mkdir()
    p = subprocess.run([BPY_PYTHON, str(ROOT / "tests" / "blender_session.py"), "--", str(z), str(tmp / "case"),
                        str(tmp / "work")], cwd=tmp, env=isolated_env(tmp), capture_output=True, text=True, timeout=900)
    line = next((l for l in p.stdout.splitlines() if l.startswith("REPORT ")), None)
    assert line, p.stdout[-3000:] + p.stderr[-3000:]
    report = json.loads(line[7:])
    assert "exception" not in report, report["exception"]
    return report, tmp


def test_bpy_version(session):
    """The sessions ran on the bpy module asked for (CI runs this file on 5.0 and on 4.2 LTS)."""
    r, _ = session
    if BPY_VERSION:
        assert ".".join(map(str, r["blender_version"])).startswith(BPY_VERSION), r["blender_version"]
    assert tuple(r["blender_version"]) >= (4, 2)


def test_installed_operators(session):
    r, _ = session
    assert r["operators"] == ["export", "import_scans", "import_target", "retarget"]
    assert not r["torch_loaded_at_enable"]
    assert not r["torch_loaded_after_retarget"]   # the networks run in numpy


def test_armature_vertex_groups_keyframes(session):
    r, _ = session
    assert sorted(r["bones"]) == sorted(JOINT_NAMES)
    parents = dict(zip(r["bones"], r["parents"]))
    assert parents == {n: (JOINT_NAMES[p] if p >= 0 else None) for n, p in zip(JOINT_NAMES, PARENTS)}
    assert r["rotation_modes"] == ["QUATERNION"]
    assert sorted(r["vertex_groups"]) == sorted(JOINT_NAMES)
    assert abs(r["weight_sum_min"] - 1) < 1e-4 and abs(r["weight_sum_max"] - 1) < 1e-4
    assert r["max_influences"] <= 4
    assert r["fcurves"] == 22 * 4 + 3 and r["keyframes"] == FRAMES * (22 * 4 + 3)
    assert r["frame_range"] == [1, FRAMES] and r["frames"] == FRAMES
    assert r["modifier"] == ["ARMATURE"] and r["parent"] == "target_rig"
    assert r["scan_frame3_points"] == 2048


def test_deformed_mesh_matches_headless_vertices(session):
    r, _ = session
    assert max(r["max_vertex_error_m"].values()) < 1e-3


def test_reimport_keeps_bones_weights_animation(session):
    r, _ = session
    for ext in ("glb", "fbx"):
        im = r[f"reimport_{ext}"]
        assert im["armatures"] == 1, ext
        assert set(JOINT_NAMES) <= set(im["bones"]), ext
        assert im["mesh_vertex_groups"] >= r["nonempty_groups"], ext   # exporters drop empty groups
        # the animation lasts (FRAMES - 1) / 30 s, whatever frame rate the importer's scene has
        seconds = (im["frame_range"][1] - im["frame_range"][0]) / im["fps"]
        assert abs(seconds - (FRAMES - 1) / 30) < 1.01 / 30, (ext, im)
        assert 1.0 < im["height"] < 2.5, ext   # metres, not centimetres


def test_bad_input_reports_and_keeps_scene(session):
    r, _ = session
    for key in ("bad_empty_folder", "bad_corrupt_file", "bad_one_frame", "bad_three_point_target",
                "bad_retarget_without_input", "bad_export_format"):
        assert r[key]["cancelled"], key
        assert r[key]["message"], key
        assert r[key]["scene_unchanged"], key
    assert "no" in r["bad_empty_folder"]["message"]


def test_unregister(session):
    assert session[0]["unregistered"]


def test_glb_passes_khronos_validator(session):
    _, tmp = session
    npm = shutil.which("npm")
    if npm is None:
        pytest.skip("npm is not installed")
    tools = tmp / "validator"
    tools.mkdir()
    subprocess.run([npm, "install", "--silent", "--prefix", str(tools), "gltf-validator@2.0.0-dev.3.10"],
                   check=True, capture_output=True, timeout=600)
    script = ("const v=require('gltf-validator');const fs=require('fs');"
              "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[1])))"
              ".then(r=>console.log(JSON.stringify(r.issues)));")
    out = subprocess.run(["node", "-e", script, str(tmp / "work" / "out.glb")], cwd=tools, env={
        **os.environ, "NODE_PATH": str(tools / "node_modules")}, capture_output=True, text=True, check=True, timeout=300)
    issues = json.loads(out.stdout)
    assert issues["numErrors"] == 0, issues["messages"][:5]


def test_stock_blender_without_torch(session, mid_body):
    """The same zip where `import torch` fails: it retargets and exports; the result is the same."""
    _, tmp = session
    z = next((tmp / "dist").glob("scan_retarget-*.zip"))
    work = tmp / "no_torch"
    work.mkdir()
    env = isolated_env(tmp / "no_torch_user")
    p = subprocess.run([BPY_PYTHON, str(ROOT / "tests" / "blender_no_torch.py"), "--", str(z), str(tmp / "case"),
                        str(work)], cwd=tmp, env=env, capture_output=True, text=True, timeout=900)
    line = next((l for l in p.stdout.splitlines() if l.startswith("REPORT ")), None)
    assert line, p.stdout[-3000:] + p.stderr[-3000:]
    r = json.loads(line[7:])
    assert "exception" not in r, r["exception"]
    assert r["retarget"] == ["FINISHED"] and r["export"] == ["FINISHED"]
    assert r["frames"] == FRAMES and r["glb_bytes"] > 10000
    assert not r["torch_imported"]
    # the same result as in the session where torch could be imported
    a, b = np.load(work / "numpy.npz"), np.load(tmp / "work" / "blender.npz")
    for k in ("joints", "rotations", "vertices", "weights", "rest_joints"):
        assert np.abs(a[k] - b[k]).max() < 1e-4, k


def test_zip_bundles_trimesh_wheel(session):
    import zipfile
    _, tmp = session
    z = next((tmp / "dist").glob("scan_retarget-*.zip"))
    names = zipfile.ZipFile(z).namelist()
    assert any(n.startswith("wheels/trimesh-") and n.endswith(".whl") for n in names)
    assert not any(n.startswith(("tests/", "docs/", "cache/")) for n in names)
    assert "nets/weights/compact/skr.safetensors" in names
