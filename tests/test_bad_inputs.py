"""Issue 13, the command side: bad and awkward inputs to ``python -m nets.retarget``.

One test per case of the issue's list that belongs to the command (items 1, 2, 3, 7, 8, 10 and the
threads of 9). A refusal is exit code 2 and one line ``error: ...`` naming the problem, with no
traceback, no numpy warning and nothing written; the cases that must work (``.NPZ``, unicode paths,
a point-cloud target, a stray ``._0000.ply``, the fixes by option) succeed and say what they did.
The command runs in-process through ``nets.retarget.main`` (a subprocess only for the entry
module's thread setting). Synthetic data: the bundled demo and trimesh primitives.
"""
import os
import pickle
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

from nets.core.checks import InputError, prepare_target
from nets.core.inputs import check_target, load_points_file
from nets.retarget import main
from nets.runtime import cli
from nets.runtime.retargeter import WEIGHTS_DIR, Retargeter

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "nets" / "data" / "demo"


# ----------------------------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def demo():
    files = sorted((DEMO / "source").glob("*.ply"))
    scans = np.stack([load_points_file(f)[0] for f in files])          # (40, 1024, 3)
    V, F = load_points_file(DEMO / "target.ply")
    return scans, V, F


@pytest.fixture(scope="module")
def weights(demo, tmp_path_factory):
    """The shipped weights if they fit this code (they are retrained now and then), else seeded random
    weights of the compact preset: these tests are about inputs, not about accuracy."""
    scans, V, F = demo
    try:
        Retargeter(V, F, WEIGHTS_DIR / "compact").step(scans[0])
        return WEIGHTS_DIR / "compact"
    except Exception:
        pass
    import torch
    from nets.core.config import PRESETS
    from nets.models.skin import SKIN
    from nets.models.skr import SKR
    from nets.models.smrm import SMRM
    from nets.training.train import save_weights
    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("weights")
    for name, cls, cfg in zip(("skr", "smrm", "skin"), (SKR, SMRM, SKIN), PRESETS["compact"]):
        save_weights(cls(cfg).eval(), folder / f"{name}.safetensors", "compact")
    return folder


@pytest.fixture
def work(tmp_path, demo):
    """A small job: src.npz (6 demo frames), frames/ (the same as PLY files), target.ply (the demo target)."""
    scans, V, F = demo
    np.savez(tmp_path / "src.npz", points=scans[:6])
    (tmp_path / "frames").mkdir()
    for i in range(6):
        trimesh.PointCloud(scans[i]).export(tmp_path / "frames" / f"{i:04d}.ply")
    (tmp_path / "target.ply").write_bytes((DEMO / "target.ply").read_bytes())
    return tmp_path


def run(capsys, weights, *args):
    """(exit code, stderr) of the command, asserting the stderr contract: no traceback, no numpy warning,
    and on a refusal exactly one line ``error: ...``."""
    argv = [str(a) for a in args]
    if "--weights" not in argv:
        argv += ["--weights", str(weights)]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rc = main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]
    errors = [l for l in err.splitlines() if l.startswith("error:")]
    assert len(errors) == (1 if rc else 0), err
    return rc, err


def refused(capsys, weights, *args, match: str):
    rc, err = run(capsys, weights, *args)
    assert rc == 2, err
    line = next(l for l in err.splitlines() if l.startswith("error:"))
    assert match.lower() in line.lower(), line
    return line


def left_over(folder: Path) -> list:
    return sorted(p.name for p in folder.rglob("*") if p.name.endswith(".part"))


def job(work, out="out.npz", source="src.npz", target="target.ply"):
    return ("--source", work / source, "--target", work / target, "--out", work / out)


def ok(capsys, weights, *args, frames=6, vertices=13718):
    rc, err = run(capsys, weights, *args)
    assert rc == 0, err
    out = Path(args[list(args).index("--out") + 1])
    with np.load(out) as d:
        assert d["vertices"].shape == (frames, vertices, 3) and d["joints"].shape == (frames, 22, 3)
        assert np.isfinite(d["vertices"]).all()
    assert not left_over(out.parent)
    return err


def save_target(path, V, F=None):
    (trimesh.Trimesh(V, F, process=False) if F is not None else trimesh.PointCloud(V)).export(path)
    return path


# ----------------------------------------------------------------------------------------------- 1. data loss

def test_out_is_the_source_npz(capsys, weights, work):
    before = (work / "src.npz").read_bytes()
    refused(capsys, weights, *job(work, out="src.npz"), match="is the input file")
    assert (work / "src.npz").read_bytes() == before


def test_out_is_a_link_to_the_target(capsys, weights, work):
    before = (work / "target.ply").read_bytes()
    (work / "link.npz").symlink_to(work / "target.ply")
    refused(capsys, weights, *job(work, out="link.npz"), match="is the input file")
    os.link(work / "target.ply", work / "hard.npz")
    refused(capsys, weights, *job(work, out="hard.npz"), match="is the input file")
    assert (work / "target.ply").read_bytes() == before


def test_out_is_a_hard_link_to_a_source_frame(capsys, weights, work):
    os.link(work / "frames" / "0003.ply", work / "frame.npz")
    refused(capsys, weights, *job(work, out="frame.npz", source="frames"), match="is the input file")


# ----------------------------------------------------------------------------------------------- 2. nonsense

def test_source_in_millimetres_is_scaled_or_refused(capsys, weights, work, demo):
    np.savez(work / "mm.npz", points=demo[0][:6] * 1000)
    err = ok(capsys, weights, *job(work, source="mm.npz"))
    assert "read as mm" in err
    refused(capsys, weights, *job(work, source="mm.npz"), "--units", "m", match="m across read in m")


def test_source_in_centimetres(capsys, weights, work, demo):
    np.savez(work / "cm.npz", points=demo[0][:6] * 100)
    assert "read as cm" in ok(capsys, weights, *job(work, source="cm.npz"))


def test_source_flattened(capsys, weights, work, demo):
    flat = demo[0][:6].copy()
    flat[..., 2] = 0
    np.savez(work / "flat.npz", points=flat)
    refused(capsys, weights, *job(work, source="flat.npz"), match="flat")


def test_source_y_up_is_turned(capsys, weights, work, demo):
    yup = demo[0][:6][..., [0, 2, 1]] * np.float32([1, 1, -1])       # Z-up -> Y-up
    np.savez(work / "yup.npz", points=yup)
    assert "read as Y-up" in ok(capsys, weights, *job(work, source="yup.npz"))
    with np.load(work / "out.npz") as d:
        sj = d["source_joints"]
    assert np.ptp(sj[..., 2], axis=1).mean() > np.ptp(sj[..., 1], axis=1).mean()    # tall along Z again


def test_source_frame_jumps_metres(capsys, weights, work, demo):
    s = demo[0][:6].copy()
    s[3] += np.float32([0, 0, 3.0])
    for i in range(6):
        trimesh.PointCloud(s[i]).export(work / "frames" / f"{i:04d}.ply")
    refused(capsys, weights, *job(work, source="frames"), match="0003.ply: the body jumps 3.0")


def test_target_with_a_far_island(capsys, weights, work, demo):
    _, V, F = demo
    island = V[F[:50].ravel()].reshape(-1, 3) + np.float32([0, 0, 4])
    V2 = np.concatenate([V, island])
    F2 = np.concatenate([F, len(V) + np.arange(150).reshape(-1, 3)])
    save_target(work / "island.ply", V2, F2)
    refused(capsys, weights, *job(work, target="island.ply"), match="--keep-largest-island")
    err = ok(capsys, weights, *job(work, target="island.ply"), "--keep-largest-island")
    assert "dropped 1 stray part" in err


def test_target_lying_on_its_side(capsys, weights, work, demo):
    _, V, F = demo
    save_target(work / "side.ply", V[:, [2, 1, 0]], F)
    refused(capsys, weights, *job(work, target="side.ply"), match="not standing in T-pose")


def test_target_y_up_is_turned(capsys, weights, work, demo):
    _, V, F = demo
    save_target(work / "yup.ply", V[:, [0, 2, 1]] * np.float32([1, 1, -1]), F)
    assert "read as Y-up" in ok(capsys, weights, *job(work, target="yup.ply"))
    refused(capsys, weights, *job(work, target="yup.ply"), "--up", "z", match="not standing upright")


@pytest.mark.parametrize("shape", ["cube", "sphere", "pole"])
def test_target_not_a_human(capsys, weights, work, shape):
    m = {"cube": trimesh.creation.box((1.7, 1.7, 1.7)).subdivide().subdivide().subdivide(),
         "sphere": trimesh.creation.icosphere(3, 0.85),
         "pole": trimesh.creation.cylinder(0.05, 1.7, sections=48)}[shape]
    save_target(work / f"{shape}.ply", m.vertices + [0, 0, 0.85], m.faces)
    refused(capsys, weights, *job(work, target=f"{shape}.ply"), match="does not look like a human")


def test_target_all_faces_degenerate(capsys, weights, work, demo):
    _, V, F = demo
    save_target(work / "degenerate.ply", V, np.c_[F[:, 0], F[:, 0], F[:, 1]])
    refused(capsys, weights, *job(work, target="degenerate.ply"), match="every face has zero area")


def test_target_posed_body(capsys, weights, work, demo):
    save_target(work / "posed.ply", demo[0][10])                      # a walking frame of the source
    refused(capsys, weights, *job(work, target="posed.ply"), match="not in T-pose")


def a_pose(V, degrees):
    """The demo target with its arms turned down by ``degrees`` about the shoulders."""
    V = np.array(V, np.float64)
    zs = np.median(V[np.abs(V[:, 0]) > 0.5 * np.abs(V[:, 0]).max(), 2])
    xs = 0.12 * np.ptp(V[:, 0])
    t = np.radians(degrees)
    for s in (1, -1):
        m = s * V[:, 0] > xs
        dx, dz = s * V[m, 0] - xs, V[m, 2] - zs
        V[m, 0], V[m, 2] = s * (xs + dx * np.cos(t) + dz * np.sin(t)), zs - dx * np.sin(t) + dz * np.cos(t)
    return V.astype(np.float32)


def test_target_a_pose(capsys, weights, work, demo):
    _, V, F = demo
    save_target(work / "apose.ply", a_pose(V, 35), F)
    refused(capsys, weights, *job(work, target="apose.ply"), match="an A-pose")
    check_target(a_pose(V, 10), F)                                      # within the tolerance


def test_target_off_the_floor_is_moved_onto_it(capsys, weights, work, demo):
    _, V, F = demo
    save_target(work / "lifted.ply", V + np.float32([0, 0, 1.0]), F)
    assert "moved -1 m along Z" in ok(capsys, weights, *job(work, target="lifted.ply"))


# ----------------------------------------------------------------------------------------------- 3. point clouds

def test_point_cloud_target(capsys, weights, work, demo):
    _, V, F = demo
    save_target(work / "points.ply", V)
    assert load_points_file(work / "points.ply")[1] is None
    check_target(V)
    ok(capsys, weights, *job(work, target="points.ply"))


# ----------------------------------------------------------------------------------------------- 7. tracebacks

def test_out_is_a_folder(capsys, weights, work):
    (work / "dir.npz").mkdir()
    refused(capsys, weights, *job(work, out="dir.npz"), match="is a folder")
    refused(capsys, weights, "--source", work / "src.npz", "--target", work / "target.ply", "--out", f"{work}/sub/",
            match="is a folder")
    assert not left_over(work)


def test_out_folder_not_writable(capsys, weights, work):
    ro = work / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if os.access(ro, os.W_OK):                     # root writes anyway: take a folder no one can write in
            ro = Path("/proc/1")
        refused(capsys, weights, *job(work, out=ro / "out.npz"), match="cannot")
    finally:
        (work / "ro").chmod(0o755)


def test_out_long_names(capsys, weights, work):
    name = "r" * 248 + ".npz"                          # 252 bytes: valid
    ok(capsys, weights, *job(work, out=name))
    refused(capsys, weights, *job(work, out="r" * 300 + ".npz"), match="file name is 304 bytes")


def test_pickle_named_npz(capsys, weights, work):
    (work / "evil.npz").write_bytes(pickle.dumps({"points": np.zeros((3, 100, 3))}))
    refused(capsys, weights, *job(work, source="evil.npz"), match="evil.npz: cannot read it as an .npz (pickled")


def test_text_named_npz(capsys, weights, work):
    (work / "text.npz").write_text("points = 1, 2, 3\n")
    refused(capsys, weights, *job(work, source="text.npz"), match="text.npz: cannot read it as an .npz")


def test_npz_without_points(capsys, weights, work, demo):
    np.savez(work / "other.npz", vertices=demo[0][:3])
    refused(capsys, weights, *job(work, source="other.npz"), match="needs a 'points' array")


def test_npz_with_empty_points(capsys, weights, work):
    np.savez(work / "empty.npz", points=np.zeros((0, 1024, 3), np.float32))
    refused(capsys, weights, *job(work, source="empty.npz"), match="holds no frames")
    np.savez(work / "nopoints.npz", points=np.zeros((5, 0, 3), np.float32))
    refused(capsys, weights, *job(work, source="nopoints.npz"), match="nopoints.npz frame 0: only 0 points")


def test_target_face_indices_out_of_range(capsys, weights, work, demo):
    _, V, F = demo
    F = F.copy()
    F[7, 1] = len(V) + 500
    save_target(work / "broken.ply", V, F)
    refused(capsys, weights, *job(work, target="broken.ply"), match="face indices out of range")


def test_no_temp_file_left_on_failure_or_interrupt(capsys, weights, work, monkeypatch):
    calls = []

    def boom(self, what, i, n):
        if what == "retarget":
            calls.append(i)
            raise KeyboardInterrupt

    monkeypatch.setattr(cli.Reporter, "progress", boom)
    rc, err = run(capsys, weights, *job(work, out="new/out.npz"))
    assert rc == 130 and calls and "interrupted" in err
    assert not (work / "new").exists() and not left_over(work)


# ----------------------------------------------------------------------------------------------- 8. found late

def test_output_checked_before_reading_the_source(capsys, weights, work):
    (work / "frames" / "0002.ply").write_text("not a ply")
    refused(capsys, weights, *job(work, out="out.bin", source="frames"), match="must be an .npz")


def test_out_folder_is_created(capsys, weights, work):
    ok(capsys, weights, *job(work, out="a/b/c/out.npz"))


def test_stray_apple_double_file(capsys, weights, work):
    (work / "frames" / "._0000.ply").write_bytes(b"\x00\x05\x16\x07 AppleDouble")
    (work / "frames" / ".DS_Store").write_bytes(b"\x00")
    err = ok(capsys, weights, *job(work, source="frames"))
    assert "skipped 2 hidden file(s)" in err and "._0000.ply" in err


# ----------------------------------------------------------------------------------------------- 9. threads

def test_threads_capped_unless_set(work):
    code = ("import os, runpy, sys; sys.argv = ['nets.retarget', '--source', 'x', '--target', 'y', '--out', 'z', "
            "'--fps', '0']\ntry:\n    runpy.run_module('nets.retarget', run_name='__main__')\nexcept SystemExit:\n"
            "    print(*(os.environ[v + '_NUM_THREADS'] for v in ('OMP', 'OPENBLAS', 'MKL')))")
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    got = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True).stdout.split()
    assert got == ["1"] * 3          # BLAS single-threaded: the runtime spreads frame batches over the cores itself
    env["OMP_NUM_THREADS"] = "3"
    got = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True).stdout.split()
    assert got == ["3", "1", "1"]    # the caller's setting is kept


# ----------------------------------------------------------------------------------------------- 10. minor

def test_one_frame_refused(capsys, weights, work, demo):
    np.savez(work / "one.npz", points=demo[0][:1])
    refused(capsys, weights, *job(work, source="one.npz"), match="a motion needs at least 2")


@pytest.mark.parametrize("fps", ["0", "-30", "nan", "inf"])
def test_bad_fps(capsys, weights, work, fps):
    refused(capsys, weights, *job(work), "--fps", fps, match="--fps")


def test_upper_case_npz_and_unicode_paths(capsys, weights, work):
    (work / "données").mkdir()
    (work / "src.npz").rename(work / "données" / "séquence.NPZ")
    (work / "target.ply").rename(work / "données" / "cible😀.ply")
    ok(capsys, weights, *job(work, source="données/séquence.NPZ", target="données/cible😀.ply",
                             out="结果/RÉSULTAT.NPZ"))


def test_wrong_extension(capsys, weights, work):
    refused(capsys, weights, *job(work, out="x.bin"), match="must be an .npz")
    assert not (work / "x.bin").exists() and not (work / "x.bin.npz").exists()


def test_errors_name_the_file(capsys, weights, work, demo):
    few = demo[0][5][:20]
    trimesh.PointCloud(few).export(work / "frames" / "0005.ply")
    refused(capsys, weights, *job(work, source="frames"), match="0005.ply: only 20 points")
    (work / "frames" / "0004.ply").write_text("garbage")
    refused(capsys, weights, *job(work, source="frames"), match="0004.ply: cannot read it")


def test_folder_as_target(capsys, weights, work):
    refused(capsys, weights, *job(work, target="frames"), match="is a folder; give one mesh or point-cloud file")


def test_error_starts_its_own_line_after_progress(work):
    class Tty:
        def __init__(self):
            self.text = ""

        def write(self, s):
            self.text += s

        def flush(self):
            pass

        def isatty(self):
            return True

    t = Tty()
    say = cli.Reporter(t)
    say.progress("retarget", 3, 10)
    say.line("error: boom")
    assert t.text.endswith("\nerror: boom\n")


def test_no_numpy_warning_for_overflowing_coordinates(capsys, weights, work, demo):
    huge = demo[0][:6].astype(np.float64)
    huge[2, :5] = 1e300                                   # beyond float32
    np.savez(work / "huge.npz", points=huge)
    refused(capsys, weights, *job(work, source="huge.npz"),
            match="huge.npz frame 2: contains NaN, infinite or too large")


def test_checks_are_shared_with_blender_side(demo):
    """The same checks raise the same InputError outside the command (the operators call them)."""
    _, V, F = demo
    with pytest.raises(InputError, match="mm"):
        check_target(V * 1000, F)
    assert prepare_target(V * 1000, F).fix.scale == 0.001


def test_newborn_sized_body_is_read_in_metres():
    """An Anny body of age 0 is under half a metre tall: metres still, not refused and not read as centimetres."""
    from nets.core.checks import units_scale
    assert units_scale(0.45, "source")[0] == 1.0
    assert units_scale(45.0, "source")[0] == 0.01
    with pytest.raises(InputError):
        units_scale(0.2, "source")
