"""Frames whose source skeleton does not fit the scan (``nets.core.checks.reading_fit``, ``misread_frames``): the
command names them in a note, so that a user knows where the motion is likely wrong (SKR reads a body upside
down as a small body standing: the cartwheel of ``make variety``, 0.2 m off there, without a word before)."""
import numpy as np

from nets.core.checks import MISFIT, frame_runs, misread_frames, misread_note, reading_fit
from nets.core.skeleton import PARENTS
from nets.runtime import Retargeter
from test_bad_inputs import DEMO, demo, ok, weights  # noqa: F401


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
    assert misread_note(fits, first=1).startswith("frames 5-6, 9 (3 of 9):")


def test_upside_down_frames_are_named(capsys, weights, demo, tmp_path):
    """The demo with frames 24-33 turned upside down (half a turn about X, about each frame's centre): the note
    names frames among them and no other; the demo as it is gets no such note."""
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
    assert len(notes["turned"]) == 1, notes
    named = [int(x) for run in notes["turned"][0].split("frames ", 1)[1].split(" (")[0].split(", ")
             for x in (range(int(run.split("-")[0]), int(run.split("-")[-1]) + 1))]
    assert named and set(named) <= set(range(24, 34)), notes
