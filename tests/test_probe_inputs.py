"""Inputs found wrong by a probe of bad input (2026-12-25): each was a silent wrong result or a traceback.

Y-down and Z-down sources (turned by ``--source-up``, said in a note when they may be upside down), a floor in
the scans (dropped), a target not facing -Y (turned about Z), damaged ``.npz`` sources and weights that overflow
(one ``error:`` line), sources in map coordinates (refused), and an interrupt that trimesh's imports swallowed.
The command runs in-process (``tests/test_bad_inputs.py``'s harness).
"""
import os
import signal
import sys

import numpy as np
import pytest

from nets.core.checks import InputError, check_source, floor_points, frame_stats, heading_fix, normalise_target
from nets.runtime import cli
from test_bad_inputs import demo, job, ok, refused, run, save_target, weights, work  # noqa: F401 (fixtures)


def _rz(deg):
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])


def _floor(rng, n=300, half=1.0):
    return np.c_[rng.uniform(-half, half, (n, 2)), rng.normal(0, 0.002, n)].astype(np.float32)


# ----------------------------------------------------------------------------------------------- source axes

@pytest.mark.parametrize("up, to_file", [("y-down", lambda P: np.stack([P[..., 0], -P[..., 2], P[..., 1]], -1)),
                                         ("z-down", lambda P: P * [1, -1, -1])])
def test_source_up_down_turns_back(demo, up, to_file):
    """A camera-style file (the axis pointing down, right-handed) comes back to the frames as given."""
    scans = demo[0][:6]
    raw = to_file(scans).astype(np.float32)
    fix = check_source(np.stack([frame_stats(p) for p in raw]), [str(i) for i in range(6)], up=up)
    np.testing.assert_allclose(fix.apply(raw[0]), scans[0], atol=1e-6)
    assert any(up in n for n in fix.notes)


def test_upside_down_source_is_said(capsys, weights, work, demo):
    """Head down, the result stood on its head without a word; now a note says so and names the option, and
    with it the result is the upright source's."""
    np.savez(work / "down.npz", points=demo[0][:6] * [1, -1, -1])
    err = ok(capsys, weights, *job(work, source="down.npz", out="a.npz"))
    assert "may be upside down" in err and "--source-up z-down" in err
    err = ok(capsys, weights, *job(work, out="b.npz"))
    assert "upside down" not in err                     # the upright source: no note
    ok(capsys, weights, *job(work, source="down.npz", out="c.npz"), "--source-up", "z-down")
    with np.load(work / "b.npz") as b, np.load(work / "c.npz") as c:
        np.testing.assert_allclose(c["joints"], b["joints"], atol=1e-4)


# ----------------------------------------------------------------------------------------------- the floor

def test_floor_points_found(demo):
    rng = np.random.default_rng(0)
    body = demo[0][0] - [0, 0, demo[0][0][:, 2].min()]
    floor = _floor(rng)
    mask = floor_points(np.concatenate([body, floor]))
    assert mask[len(body):].all()                        # every floor point
    assert mask[:len(body)].sum() < 0.05 * len(body)     # and at most the soles' few of the body's
    assert not floor_points(body).any()                  # no floor: nothing
    lying = body @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]).T   # a body lying on its back: its back stays
    assert not floor_points((lying - [0, 0, lying[:, 2].min()]).astype(np.float32)).any()


def test_floor_in_the_scans_is_dropped(capsys, weights, work, demo):
    """The demo with a 2 x 2 m floor under it read the pelvis about 0.6 m low, silently."""
    rng = np.random.default_rng(1)
    scans = demo[0][:6]
    under = lambda s: _floor(rng) + [*np.median(s[:, :2], 0), s[:, 2].min()]      # a floor 2 m across, under it
    np.savez(work / "floor.npz", points=np.stack([np.concatenate([s, under(s)]) for s in scans]).astype(np.float32))
    err = ok(capsys, weights, *job(work, source="floor.npz", out="f.npz"))
    assert "a floor is in the scans" in err
    ok(capsys, weights, *job(work, out="b.npz"))
    with np.load(work / "f.npz") as f, np.load(work / "b.npz") as b:
        assert abs(float(f["root"][:, 2].mean() - b["root"][:, 2].mean())) < 0.05


# ----------------------------------------------------------------------------------------------- the target's heading

@pytest.mark.parametrize("deg", [90, 180, -90, 30])
def test_turned_target_is_turned_back(demo, deg):
    _, V, F = demo
    W = (V @ _rz(deg).T).astype(np.float32)
    body = normalise_target(W, F, "t")
    assert any("turned" in n and "about Z" in n for n in body.fix.notes)
    assert np.abs(body.vertices - V).max() < 0.005          # the demo's own arms lie within 0.4 degrees of X
    R, _ = heading_fix(W, None)                              # as a point cloud too
    assert np.abs(W @ R.T - V).max() < 0.01


def test_target_facing_minus_y_is_kept(demo):
    _, V, F = demo
    assert heading_fix(V, F) == (None, None)
    assert heading_fix((V @ _rz(3).T).astype(np.float32), F) == (None, None)     # within 5 degrees: as given


def test_turned_target_gives_the_same_result(capsys, weights, work, demo):
    _, V, F = demo
    save_target(work / "turned.ply", (V @ _rz(180).T).astype(np.float32), F)
    err = ok(capsys, weights, *job(work, target="turned.ply", out="t.npz"))
    assert "faces 180 degrees away from -Y" in err
    ok(capsys, weights, *job(work, out="b.npz"))
    with np.load(work / "t.npz") as t, np.load(work / "b.npz") as b:
        np.testing.assert_allclose(t["joints"], b["joints"], atol=0.002)


# ----------------------------------------------------------------------------------------------- damaged files

def test_damaged_npz_sources(capsys, weights, work):
    data = bytearray((work / "src.npz").read_bytes())
    crc = bytearray(data)
    crc[len(crc) // 2] ^= 0xFF                           # inside the points: the member's checksum fails at its end
    (work / "crc.npz").write_bytes(bytes(crc))
    refused(capsys, weights, *job(work, source="crc.npz"), match="crc.npz: the file is damaged")
    (work / "hdr.npz").write_bytes(bytes(data).replace(b"(6, 1024, 3)", b"(6, 1024, 3 "))
    refused(capsys, weights, *job(work, source="hdr.npz"), match="hdr.npz: cannot read it as an .npz (a damaged")
    assert not list(work.glob("out*"))


def test_weights_that_overflow(capsys, weights, work):
    """Weights whose last 4,000 bytes are 0x7f (floats of 3.4e38): a traceback at the first frame before."""
    folder = work / "w"
    folder.mkdir()
    for f in weights.iterdir():
        if f.is_file():
            (folder / f.name).write_bytes(f.read_bytes())
    skin = bytearray((folder / "skin.safetensors").read_bytes())
    skin[-4000:] = b"\x7f" * 4000
    (folder / "skin.safetensors").write_bytes(bytes(skin))
    refused(capsys, weights, *job(work), "--weights", folder, match="came out not finite")


def test_map_coordinates_are_refused(capsys, weights, work, demo):
    np.savez(work / "far.npz", points=demo[0][:6].astype(np.float64) + [5e5, 4e6, 0])
    refused(capsys, weights, *job(work, source="far.npz"), match="km from the origin")


# ----------------------------------------------------------------------------------------------- Ctrl-C

def test_interrupt_inside_trimesh_import_is_raised(tmp_path, monkeypatch):
    """trimesh imports its optional modules inside ``except BaseException``: a Ctrl-C there was swallowed and the
    run went on to replace --out. A stand-in trimesh that interrupts itself the same way must still stop."""
    (tmp_path / "trimesh.py").write_text("import os, signal\ntry:\n    os.kill(os.getpid(), signal.SIGINT)\n"
                                         "    import time; time.sleep(0.05)\nexcept BaseException:\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "trimesh")
    with pytest.raises(KeyboardInterrupt):
        cli._import_trimesh()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    monkeypatch.delitem(sys.modules, "trimesh")         # the stand-in goes; the real one comes back after
