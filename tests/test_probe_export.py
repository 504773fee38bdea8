"""The exported glTF read by a reader other than Blender's (an export probe).

pytest runs this file as a script in a bpy subprocess with an isolated user folder and the built zip installed
(as tests/test_blender_behaviour.py does): it retargets 12 demo frames onto the demo target, once as a mesh and
once as a point cloud (its vertices, no faces), exports a GLB of each and writes the run's arrays (``save_npz``).
The tests read the GLBs with numpy alone (the JSON chunk and the binary buffer) and pose each file's own skin by
its own animation (node TRS, linear blend skinning with the file's weights and inverse bind matrices), as an
engine does, and compare with the run's ``vertices`` (SPEC 7).

Found by the probe: a point-cloud target was left out of the GLB (Blender's glTF exporter drops a mesh without
faces unless asked to keep loose vertices: "Mesh has no primitives and will be omitted"), a file with a skeleton
and an animation but no body, reported as exported; and every GLB's animation was named "Animation", not the take.
"""
from __future__ import annotations

import json
import os
import struct
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "nets" / "data" / "demo"
FRAMES = 12


def _bpy_main(zip_path: Path, work: Path) -> None:
    import traceback

    import bpy
    R = {}
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo="user_default", enable_on_install=True)
    import trimesh   # the extension's bundled wheel, where the Python has no trimesh of its own
    ops = bpy.ops.scan_retarget
    src = work / "source"
    src.mkdir()
    for i, f in enumerate(sorted((DEMO / "source").glob("*.ply"))[:FRAMES]):
        (src / f"{i:04d}.ply").write_bytes(f.read_bytes())
    mesh_target = work / "target.ply"
    mesh_target.write_bytes((DEMO / "target.ply").read_bytes())
    points_target = work / "points.ply"
    trimesh.PointCloud(np.asarray(trimesh.load(mesh_target, process=False).vertices)).export(points_target)

    for name, tgt in (("mesh", mesh_target), ("points", points_target)):
        try:
            bpy.ops.wm.read_homefile(use_empty=True)
            assert ops.import_scans(directory=str(src)) == {"FINISHED"}
            assert ops.import_target(filepath=str(tgt)) == {"FINISHED"}
            assert ops.retarget(save_npz=str(work / f"{name}.npz")) == {"FINISHED"}
            rig = bpy.context.scene.scan_retarget.rig
            t = bpy.context.scene.scan_retarget.target
            res = sorted(ops.export(filepath=str(work / f"{name}.glb")))
            R[name] = {"export": res, "action": rig.animation_data.action.name, "faces": len(t.data.polygons),
                       "vertices": len(t.data.vertices), "fps": bpy.context.scene.render.fps}
            if name == "mesh":      # the FBX's take, read back by Blender's importer (it names actions rig|take)
                scene_name = bpy.context.scene.name
                R[name]["fbx_export"] = sorted(ops.export(filepath=str(work / "mesh.fbx")))
                R[name]["scene_name_kept"] = bpy.context.scene.name == scene_name
                bpy.ops.wm.read_homefile(use_empty=True)
                bpy.ops.import_scene.fbx(filepath=str(work / "mesh.fbx"))
                R[name]["fbx_actions"] = sorted(a.name for a in bpy.data.actions)
        except Exception:  # noqa: BLE001
            R[name] = {"exception": traceback.format_exc()}
    print("REPORT " + json.dumps(R))
    sys.stdout.flush()
    os._exit(0)   # the bpy module can crash at interpreter exit after a glTF export


# ------------------------------------------------------------------------------------------------------------
# a glTF reader in numpy (no Blender)
# ------------------------------------------------------------------------------------------------------------

_CT = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}
_NC = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def read_glb(path):
    d = Path(path).read_bytes()
    n = struct.unpack_from("<I", d, 12)[0]
    J = json.loads(d[20:20 + n])
    m = struct.unpack_from("<I", d, 20 + n)[0]
    return J, d[28 + n:28 + n + m]


def accessor(J, B, i):
    a = J["accessors"][i]
    bv = J["bufferViews"][a["bufferView"]]
    dt, nc = np.dtype(_CT[a["componentType"]]), _NC[a["type"]]
    stride = bv.get("byteStride", dt.itemsize * nc)
    off = bv.get("byteOffset", 0) + a.get("byteOffset", 0)
    rows = [np.frombuffer(B, dt, nc, off + k * stride) for k in range(a["count"])] if stride != dt.itemsize * nc \
        else None
    arr = np.stack(rows) if rows is not None else np.frombuffer(B, dt, a["count"] * nc, off).reshape(-1, nc)
    if a.get("normalized"):
        arr = arr.astype(np.float64) / np.iinfo(dt).max
    return arr.astype(np.float64) if arr.dtype.kind == "f" or a.get("normalized") else arr.astype(np.int64)


def _trs(t, r, s):
    x, y, z, w = np.asarray(r, float) / np.linalg.norm(r)
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    M = np.eye(4)
    M[:3, :3] = R * np.asarray(s, float)
    M[:3, 3] = t
    return M


def node_globals(J, over=None):
    """Each node's global matrix, its TRS overridden by ``over`` {node: {path: value}}."""
    over = over or {}
    parent = {c: i for i, n in enumerate(J["nodes"]) for c in n.get("children", [])}
    G = {}

    def g(i):
        if i not in G:
            n = J["nodes"][i]
            if "matrix" in n and i not in over:
                L = np.array(n["matrix"], float).reshape(4, 4).T
            else:
                d = {"translation": n.get("translation", (0, 0, 0)), "rotation": n.get("rotation", (0, 0, 0, 1)),
                     "scale": n.get("scale", (1, 1, 1)), **over.get(i, {})}
                L = _trs(d["translation"], d["rotation"], d["scale"])
            G[i] = (g(parent[i]) if i in parent else np.eye(4)) @ L
        return G[i]
    return [g(i) for i in range(len(J["nodes"]))]


def sample(J, B, anim, t):
    """{node: {path: value}} of ``anim`` at time ``t`` (keys hit exactly: the test asks at key times)."""
    over = {}
    for ch in anim["channels"]:
        s = anim["samplers"][ch["sampler"]]
        T = accessor(J, B, s["input"])[:, 0]
        V = accessor(J, B, s["output"])
        k = int(np.clip(np.searchsorted(T, t + 1e-6) - 1, 0, len(T) - 1))
        over.setdefault(ch["target"]["node"], {})[ch["target"]["path"]] = V[k]
    return over


def posed(J, B, t):
    """The skinned mesh at time ``t`` of the first animation, in Blender's axes (Z up)."""
    mnode = next(i for i, n in enumerate(J["nodes"]) if "skin" in n and "mesh" in n)
    skin = J["skins"][J["nodes"][mnode]["skin"]]
    ibm = accessor(J, B, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    G = node_globals(J, sample(J, B, J["animations"][0], t))
    M = np.stack([G[j] @ ibm[k] for k, j in enumerate(skin["joints"])])
    out = []
    for p in J["meshes"][J["nodes"][mnode]["mesh"]]["primitives"]:
        a = p["attributes"]
        P, W, JI = (accessor(J, B, a[k]) for k in ("POSITION", "WEIGHTS_0", "JOINTS_0"))
        Y = np.einsum("vkab,vk,vb->va", M[JI], W, np.c_[P, np.ones(len(P))])[:, :3]
        out.append(np.c_[Y[:, 0], -Y[:, 2], Y[:, 1]])   # glTF Y up -> Z up
    return np.concatenate(out)


# ------------------------------------------------------------------------------------------------------------
# the tests (pytest side)
# ------------------------------------------------------------------------------------------------------------

if __name__ != "__main__":
    import pytest

    @pytest.fixture(scope="module")
    def run(tmp_path_factory):
        pytest.importorskip("bpy")
        if not (DEMO / "target.ply").exists():
            pytest.skip("the bundled demo data is missing")
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from test_blender_extension import bpy_report
        return bpy_report(Path(__file__), tmp_path_factory.mktemp("probe_export"), timeout=600)

    def case(run, name):
        r, work = run
        assert "exception" not in r[name], r[name]["exception"]
        assert r[name]["export"] == ["FINISHED"]
        J, B = read_glb(work / f"{name}.glb")
        return r[name], J, B, np.load(work / f"{name}.npz")

    @pytest.mark.parametrize("name", ["mesh", "points"])
    def test_glb_poses_as_the_run(run, name):
        """Posed by its own skin and animation, the GLB is the run's ``vertices`` at every frame (a point cloud too:
        it had no mesh, no skin, only the skeleton)."""
        r, J, B, z = case(run, name)
        if name == "points":
            assert r["faces"] == 0
        assert len(J.get("meshes", [])) == 1 and len(J.get("skins", [])) == 1, (J.get("meshes"), J.get("skins"))
        prims = J["meshes"][0]["primitives"]
        if name == "points":
            assert [p.get("mode", 4) for p in prims] == [0]   # POINTS
        ref = z["vertices"].astype(np.float64)
        assert sum(J["accessors"][p["attributes"]["POSITION"]]["count"] for p in prims) == ref.shape[1]
        for p in prims:
            W = accessor(J, B, p["attributes"]["WEIGHTS_0"])
            assert np.abs(W.sum(1) - 1).max() < 1e-5 and "JOINTS_1" not in p["attributes"]
        fps = float(z["fps"])
        T = accessor(J, B, J["animations"][0]["samplers"][0]["input"])[:, 0]
        assert abs(T[0]) < 1e-6 and len(T) == FRAMES and np.abs(np.diff(T) - 1 / fps).max() < 1e-5
        for i in (0, FRAMES // 2, FRAMES - 1):
            err = np.abs(posed(J, B, i / fps) - ref[i]).max()
            assert err < 1e-3, (name, i, err)

    def test_glb_animation_named_after_the_take(run):
        for name in ("mesh", "points"):
            r, J, B, _ = case(run, name)
            assert [a.get("name") for a in J["animations"]] == [r["action"]], (J["animations"][0].get("name"), r)

    def test_fbx_take_named_after_the_take(run):
        """The FBX's take was named after the scene ("Scene": a Unity clip or an Unreal animation so named, the same
        in every file); now after the rig's action, the scene keeping its name."""
        r = run[0]["mesh"]
        assert r["fbx_export"] == ["FINISHED"] and r["scene_name_kept"], r
        assert any(a.endswith("|" + r["action"]) for a in r["fbx_actions"]), r


if __name__ == "__main__":
    _bpy_main(*(Path(a) for a in sys.argv[sys.argv.index("--") + 1:][:2]))
