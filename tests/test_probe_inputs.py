"""Inputs found wrong by a probe of bad input (2026-12-25): each was a silent wrong result or a traceback.

Y-down and Z-down sources (turned by ``--source-up``, said in a note when they may be upside down), a floor in
the scans (dropped), a target not facing -Y (turned about Z), damaged ``.npz`` sources and weights that overflow
(one ``error:`` line), sources in map coordinates (refused), and an interrupt that trimesh's imports swallowed.
Then the five the probe left: PLY files cut short (refused), a Ctrl-C while the command imports (exit code 130,
no traceback), an ``--out`` replaced with other permissions (kept), and stray points far from the body (dropped).
The command runs in-process (``tests/test_bad_inputs.py``'s harness), in a subprocess for the Ctrl-C.
"""
import os
import signal
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

import trimesh

from nets.core.checks import InputError, check_source, floor_points, frame_stats, heading_fix, normalise_target
from nets.core.inputs import load_points_file
from nets.runtime import cli
from test_bad_inputs import DEMO, ROOT, demo, job, ok, refused, run, save_target, weights, work  # noqa: F401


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
    before = signal.getsignal(signal.SIGINT)     # Python's default, or SIG_IGN in a job started in the background
    with pytest.raises(KeyboardInterrupt):
        cli._import_trimesh()
    assert signal.getsignal(signal.SIGINT) is before      # put back as it was
    monkeypatch.delitem(sys.modules, "trimesh")         # the stand-in goes; the real one comes back after


# ----------------------------------------------------------------------------------------------- PLY cut short

def _ascii_ply(path, points, rows=None, short_row=None):
    """``points`` as an ASCII PLY whose header promises them all; only the first ``rows`` written, and row
    ``short_row`` with its last number missing."""
    lines = [" ".join(f"{v:.6f}" for v in p) for p in points]
    if short_row is not None:
        lines[short_row] = lines[short_row].rsplit(" ", 1)[0]
    head = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\nproperty float x\nproperty float y\n" \
           "property float z\nend_header\n"
    path.write_text(head + "\n".join(lines[:rows]) + "\n")
    return path


def test_ascii_ply_cut_short_is_refused(capsys, weights, work, demo):
    """trimesh reads an ASCII PLY row by row and kept the rows it found: a frame cut to 700 of its 1024 points
    came in without a word. Now its header is held against its rows."""
    frames = work / "frames"
    _ascii_ply(frames / "0003.ply", demo[0][3], rows=700)
    refused(capsys, weights, *job(work, source="frames"),
            match="0003.ply: the file is cut short: its header promises 1024 vertices, the file holds 700")
    _ascii_ply(frames / "0003.ply", demo[0][3], short_row=10)       # a row with two numbers of three
    refused(capsys, weights, *job(work, source="frames"),
            match="0003.ply: the file is damaged: its header promises 1024 vertices, the file holds 10 whole ones")
    _ascii_ply(frames / "0003.ply", demo[0][3])                      # whole: read as before
    ok(capsys, weights, *job(work, source="frames"))


def test_ply_cut_short_is_refused(capsys, weights, work, demo):
    """A binary frame cut short was refused by trimesh already (its length is checked); a mesh cut just after its
    vertices came in as a point cloud without its faces, silently. Both now give the one line, as an ASCII mesh
    whose last face row is cut through."""
    data = (work / "frames" / "0002.ply").read_bytes()
    (work / "frames" / "0002.ply").write_bytes(data[:len(data) - 1000])
    refused(capsys, weights, *job(work, source="frames"),
            match="0002.ply: the file is cut short: its header promises 1024 vertices, the file holds 940")
    _, V, F = demo
    data = (DEMO / "target.ply").read_bytes()
    body = data.index(b"end_header\n") + len(b"end_header\n")
    (work / "novfaces.ply").write_bytes(data[:body + 12 * len(V)])   # the vertices (3 floats each), no faces
    refused(capsys, weights, *job(work, target="novfaces.ply"),
            match="novfaces.ply: the file is cut short: its header promises 27420 faces, the file holds 0")
    trimesh.Trimesh(V, F, process=False).export(work / "ascii.ply", encoding="ascii")
    text = (work / "ascii.ply").read_text()
    (work / "cut.ply").write_text(text[:-8])                           # "3 1773 1775 1774" cut to "3 1773 17"
    with pytest.raises(InputError, match="cut short: its header promises 27420 faces, the file holds 27419 whole"):
        load_points_file(work / "cut.ply")
    assert len(load_points_file(work / "ascii.ply")[1]) == 27420       # whole: read as before


# ----------------------------------------------------------------------------------------------- Ctrl-C at the start

@pytest.mark.parametrize("after, delay", [("start", 0.0), ("numpy", 0.0), ("numpy", 0.05), ("numpy", 0.15),
                                          ("numpy", 0.3)])
def test_interrupt_while_the_command_starts(weights, tmp_path, after, delay):
    """Ctrl-C in the command's first ~0.3 s (numpy and the runtime importing) printed a traceback, and inside
    numpy's C extension came out as numpy's "Importing the numpy C-extensions failed". Now: exit code 130, at most
    one line. ``-X importtime`` says where the child is, so that the signal lands where it is meant to on a slow
    machine too: just after this module starts importing (``start``, the first import after the package ``nets``,
    which runpy imports first), or ``delay`` s after numpy starts importing. (A Ctrl-C before that, in the
    interpreter's own start-up and runpy, about 25 ms here, is Python's, before any line of this project runs.)"""
    cmd = [sys.executable, "-X", "importtime", "-m", "nets.retarget", "--source", str(DEMO / "source"),
           "--target", str(DEMO / "target.ply"), "--out", str(tmp_path / "out.npz"), "--weights", str(weights)]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen, started = [], False
    try:
        while True:
            line = p.stderr.readline()
            assert line, "the command ended before the moment looked for:\n" + "".join(seen)
            seen.append(line)
            if started and (after == "start" or " numpy" in line):
                break
            started = started or line.rstrip().endswith("| nets")
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    said = [ln for ln in err.splitlines() if not ln.startswith("import time:")]
    assert p.returncode == 130, (p.returncode, said[-20:])
    assert "Traceback" not in err and len(said) <= 1 and not out, said[-20:]
    assert said == ["error: interrupted; nothing was written"], said
    assert not (tmp_path / "out.npz").exists()


# ----------------------------------------------------------------------------------------------- --out's permissions

def test_out_replaced_keeps_its_permissions(capsys, weights, work):
    """The result is written to a temporary file moved over --out: the file it replaced lost its mode (0o640
    became 0o644, the new file's default)."""
    out = work / "out.npz"
    out.write_bytes(b"the old result")
    out.chmod(0o640)
    ok(capsys, weights, *job(work))
    assert stat.S_IMODE(out.stat().st_mode) == 0o640
    with np.load(out) as d:                                              # and it is the new result
        assert d["joints"].shape == (6, 22, 3)
    umask = os.umask(0)
    os.umask(umask)
    ok(capsys, weights, *job(work, out="new.npz"))                       # a new file: as any file created
    assert stat.S_IMODE((work / "new.npz").stat().st_mode) == 0o666 & ~umask


def test_out_without_tmpfile_or_fchmod(tmp_path, monkeypatch):
    """The output path where the system has no anonymous files (macOS, Windows: a named ``.part`` file) nor
    ``os.fchmod`` (Windows before Python 3.13): a replaced file keeps its mode, a discarded one leaves nothing, and
    the file is closed before it is moved (Windows cannot rename an open file). Blender's save_npz takes this path
    too (``ops.retarget.RetargetJob.write_npz_temp``)."""
    from nets.runtime.cli import Output
    monkeypatch.delattr(os, "O_TMPFILE", raising=False)
    monkeypatch.delattr(os, "fchmod", raising=False)
    real_replace = os.replace
    closed = []

    def replace(a, b):
        closed.append(out.file.closed)
        real_replace(a, b)
    monkeypatch.setattr(os, "replace", replace)
    path = tmp_path / "r.npz"
    path.write_bytes(b"old")
    path.chmod(0o640)
    out = Output(path)
    assert out.tmp is not None and out.tmp.parent == tmp_path
    out.file.write(b"new")
    out.commit()
    assert path.read_bytes() == b"new" and stat.S_IMODE(path.stat().st_mode) == 0o640 and closed == [True]
    out = Output(tmp_path / "gone.npz")
    out.file.write(b"x")
    out.discard()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.npz"]


# ----------------------------------------------------------------------------------------------- stray points

def _strays(scan, n=20, away=1.5, seed=0):
    """``scan`` with ``n`` of its points moved ``away`` metres sideways (a reflection), and which they are."""
    i = np.random.default_rng(seed).choice(len(scan), n, replace=False)
    s = scan.copy()
    s[i] += np.float32([away, 0, 0])
    return s, i


def test_stray_points_found(demo):
    """20 points 1.5 m off are found in any frame, unit and up axis; no point of a real body: the demo's 40
    frames, its T-pose target (arms wide) and that body lying, upside down or in millimetres."""
    from nets.core.checks import stray_points
    scans, V, _ = demo
    for t in (0, 17, 39):
        s, i = _strays(scans[t], seed=t)
        assert sorted(np.nonzero(stray_points(s))[0]) == sorted(i)
        assert sorted(np.nonzero(stray_points(s[:, [0, 2, 1]] * 1000))[0]) == sorted(i)   # Y up, millimetres
    assert not any(stray_points(s).any() for s in scans)
    for body in (V, V[:, [0, 2, 1]], V * [1, -1, -1], V * 1000):
        assert not stray_points(body.astype(np.float32)).any()
    s, _ = _strays(scans[0], n=200)                                      # a fifth of the frame: not a few strays
    assert not stray_points(s).any()


def test_stray_points_are_dropped(capsys, weights, work, demo):
    """20 of the 1024 points of one frame moved 1.5 m off pulled the joints there, silently (0.70 m in this run
    before; the probe's). Now they are dropped with a note: the result is the run's on that frame without them,
    within a few mm of the clean run's (SKR reads a random subset of the points, other ones when 20 are gone)."""
    scans = demo[0][:6]
    s, i = _strays(scans[3])
    for name, frame in (("stray", s), ("less", np.delete(scans[3], i, 0))):
        (work / name).mkdir()
        for t in range(6):
            trimesh.PointCloud(frame if t == 3 else scans[t]).export(work / name / f"{t:04d}.ply")
    err = ok(capsys, weights, *job(work, source="stray", out="s.npz"))
    assert "20 point(s) lie apart from the body in 1 frame(s)" in err and "0003.ply" in err
    ok(capsys, weights, *job(work, source="less", out="l.npz"))
    err = ok(capsys, weights, *job(work, out="c.npz"))
    assert "apart from the body" not in err                              # the clean demo: nothing dropped
    with np.load(work / "s.npz") as a, np.load(work / "l.npz") as b, np.load(work / "c.npz") as c:
        np.testing.assert_allclose(a["joints"], b["joints"], atol=1e-6)
        assert np.linalg.norm(a["joints"] - c["joints"], axis=-1).max() < 0.015


# ----------------------------------------------------------------------------------------------- dropped frames

@pytest.mark.parametrize("names, said", [
    (["0000.ply", "0001.ply", "0002.ply"], ""),                                   # consecutive
    (["0000.ply", "0002.ply", "0004.ply"], ""),                                   # every other frame kept: a step
    (["f_0000.ply", "f_0001.ply", "f_0003.ply", "f_0004.ply", "f_0008.ply"], "2 time(s), 4 frame(s)"),
    (["take2_0001.ply", "take2_0002.ply", "take2_0005.ply"], "1 time(s), 2 frame(s)"),   # the last number counts
    (["a.ply", "b.ply", "c.ply"], ""),                                            # no numbers
    (["0001.ply", "0002.ply"], ""),                                               # too few to tell
    ([f"{t}.ply" for t in (0, 33, 67, 100, 133, 167, 200)], ""),                  # milliseconds at 30 fps
    ([f"{t}.ply" for t in (0, 33, 67, 133, 167)], "1 time(s), 1 frame(s)"),       # one of them dropped
    (["f0.ply", "f2.ply", "f5.ply", "f7.ply"], ""),                               # an odd step: no whole frames
])
def test_frame_gaps(names, said):
    from nets.core.inputs import frame_gaps
    note = frame_gaps(names)
    assert (said in note and note) if said else note == ""


def test_dropped_frames_are_said(capsys, weights, work):
    """A capture that dropped frames (0002 and 0003 missing) came in without a word, its motion jumping there: the
    command says so in a note, and still writes one frame per file (SPEC 6: the names' natural order)."""
    (work / "frames" / "0002.ply").unlink()
    (work / "frames" / "0003.ply").unlink()
    err = ok(capsys, weights, *job(work, source="frames"), frames=4)
    assert "frame numbers skip 1 time(s), 2 frame(s) missing (after 0001.ply)" in err, err
