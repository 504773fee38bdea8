"""Frames whose source skeleton does not fit the scan (``nets.core.checks.reading_fit``, ``misread_frames``): the
command names them in a note, so that a user knows where the motion is likely wrong (SKR reads a body upside
down as a small body standing: the cartwheel of ``make variety``, README *Motions unlike walking*, without a
word before)."""
import numpy as np

from nets.core.checks import MISFIT, frame_runs, misread_frames, misread_note, reading_fit
from nets.core.skeleton import PARENTS
from nets.runtime import Retargeter
from test_bad_inputs import DEMO, ROOT, demo, ok, weights  # noqa: F401


def _skeleton(demo):
    """The demo target's rest joints as the runtime reads them (22 joints in SPEC order, metres)."""
    _, V, F = demo
    return Retargeter(V, F, None).rest_joints.astype(np.float64)


def test_reading_fit_by_hand(demo):
    """Points on the bones fit exactly (0); points 1 cm off each bone's midpoint, across it, fit at 1 cm over the
    skeleton's size (pelvis to head plus pelvis to the feet's midpoint); the same points far from the origin too."""
    J = _skeleton(demo)
    mids = []
    for c, p in enumerate(PARENTS):
        if p >= 0:
            d = J[c] - J[p]
            side = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 * np.linalg.norm(d) else [1.0, 0.0, 0.0])
            mids.append((0.5 * (J[c] + J[p]), side / np.linalg.norm(side)))
    on = np.array([m for m, _ in mids])
    assert reading_fit(on, J) < 1e-3
    off = np.array([m + 0.01 * s for m, s in mids])
    size = np.linalg.norm(J[15] - J[0]) + np.linalg.norm(J[0] - 0.5 * (J[10] + J[11]))
    assert abs(reading_fit(off, J) - 0.01 / size) < 2e-4
    far = np.array([1000.0, -2000.0, 0.0])
    assert abs(reading_fit(off + far, J + far) - 0.01 / size) < 2e-4
    # a leg the skeleton does not have: points 0.5 m from every bone make up more than 5 % of the scan
    stray = np.concatenate([off, np.tile(J[0] + [0.0, 0.0, 2.0], (5, 1))])
    assert reading_fit(stray, J) > 0.3 / size


def test_misread_frames_and_runs():
    fits = [0.1, 0.11, 0.1, 0.1, 0.25, 0.26, 0.1, 0.1, 0.3]
    np.testing.assert_array_equal(misread_frames(fits), [4, 5, 8])
    assert not len(misread_frames([0.1, 0.1, MISFIT * 0.1]))      # at MISFIT times the median: not over it
    assert not len(misread_frames([0.1, 0.5]))                    # too few frames to tell
    assert frame_runs([3, 4, 5, 7, 10, 11]) == "3-5, 7, 10-11"
    assert frame_runs([1, 3, 5, 7, 9, 11], limit=3) == "1, 3, 5, ..."
    assert misread_note([0.1] * 10) == ""
    assert misread_note(fits, first=1).startswith("frames 5-6, 9 (3 of the 9 scans):")
    names = [f"{i:04d}.ply" for i in range(9)]
    assert misread_note(fits, names=names).startswith("frames 4-5, 8 (0004.ply to 0005.ply, 0008.ply; 3 of the 9 "
                                                      "scans):")
    assert misread_note(fits, first=1001, step=0.8).startswith("frames 1004-1005, 1007 (3 of the 9 scans):")


def test_upside_down_frames_are_named(capsys, weights, demo, tmp_path, monkeypatch):
    """The demo with frames 24-33 turned upside down (half a turn about X, about each frame's centre): the note
    names frames among them and no other, and is the note of each scan's fit to its own output frame's source
    joints (read in chunks of 7 frames, so that the pairing of scans and frames crosses chunks, and the lag); the
    demo as it is gets no such note."""
    import nets.runtime.cli as cli
    monkeypatch.setattr(cli, "CHUNK", 7)
    scans, V, F = demo
    turned = scans.copy()
    for t in range(24, 34):
        c = scans[t].mean(0)
        turned[t] = (scans[t] - c) * [1, -1, -1] + c
    (tmp_path / "target.ply").write_bytes((DEMO / "target.ply").read_bytes())
    notes = {}
    for name, s in (("plain", scans), ("turned", turned)):
        np.savez(tmp_path / f"{name}.npz", points=s)
        err = ok(capsys, weights, "--source", tmp_path / f"{name}.npz", "--target", tmp_path / "target.ply",
                 "--out", tmp_path / f"{name}_out.npz", frames=40)
        notes[name] = [l for l in err.splitlines() if "far from every bone" in l]
    assert notes["plain"] == [], notes
    with np.load(tmp_path / "turned_out.npz") as out:
        fits = [reading_fit(p, j) for p, j in zip(turned, out["source_joints"])]
    want = misread_note(fits, names=[f"turned.npz frame {i}" for i in range(40)])
    assert want and notes["turned"] == [f"note: output {want}"], (notes, want)
    named = {i for i in misread_frames(fits)}
    assert named and named <= set(range(24, 34)), named


def test_each_scan_is_fitted_to_its_own_frame(weights, demo, tmp_path, monkeypatch):
    """The fits the command returns are each scan's against its own output frame's source joints, whatever the
    chunks (7, 3 and 1 frames; the frames come out latency + rotation lag scans late): a fit one frame off would
    still name much the same frames."""
    import nets.runtime.cli as cli
    from nets.core.checks import Fix
    from nets.core.inputs import open_source
    scans, V, F = demo
    np.savez(tmp_path / "src.npz", points=scans[:30])
    r = Retargeter(V, F, weights)
    for chunk in (7, 3, 1):
        monkeypatch.setattr(cli, "CHUNK", chunk)
        with open(tmp_path / "out.npz", "wb") as f:
            fits = cli.retarget_to_file(r, open_source(tmp_path / "src.npz"), Fix(), f, 30.0)
        with np.load(tmp_path / "out.npz") as out:
            own = [reading_fit(p, j) for p, j in zip(scans[:30], out["source_joints"])]
            off = [reading_fit(p, j) for p, j in zip(scans[1:30], out["source_joints"][:29])]
        np.testing.assert_allclose(fits, own, rtol=1e-6)
        assert np.abs(np.asarray(fits[1:]) - off).max() > 1e-3       # the test can tell a pairing one frame off


def test_headless_blender_warns(demo, tmp_path):
    """Through Blender (ops/headless.py, the bpy module): Retarget's warning names the scene frames (from 1)."""
    import os
    import subprocess
    import sys

    import pytest
    import trimesh
    pytest.importorskip("bpy")
    scans, _, _ = demo
    (tmp_path / "turned").mkdir()
    for t, p in enumerate(scans):
        c = p.mean(0)
        trimesh.PointCloud((p - c) * [1, -1, -1] + c if 24 <= t < 34 else p).export(tmp_path / "turned" / f"{t:04d}.ply")
    env = {**os.environ, "BLENDER_USER_CONFIG": str(tmp_path / "cfg"), "BLENDER_USER_SCRIPTS": str(tmp_path / "s"),
           "BLENDER_USER_RESOURCES": str(tmp_path / "r")}
    p = subprocess.run([sys.executable, str(ROOT / "ops" / "headless.py"), "--source", str(tmp_path / "turned"),
                        "--target", str(DEMO / "target.ply"), "--export", str(tmp_path / "out.glb")],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    warn = [l for l in (p.stdout + p.stderr).splitlines() if "far from every bone" in l]
    assert len(warn) == 1 and warn[0].startswith("Warning: Frames "), warn
    runs = warn[0].split("Frames ", 1)[1].split(" (")[0].split(", ")
    named = {f for run in runs for f in range(int(run.split("-")[0]), int(run.split("-")[-1]) + 1)}
    assert named and named <= set(range(25, 35)), warn
