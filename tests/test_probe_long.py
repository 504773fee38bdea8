"""A probe of long and heavy captures in Blender (a 4D-capture studio's takes of thousands of frames).

pytest runs this file as a script in a bpy subprocess with an isolated user folder and the built zip installed (the
pattern of test_blender_behaviour.py); the scenarios record what they see, the tests below read it. The inputs are
small (a few demo frames); the probe's timings on long inputs are in its report, not here.
"""
from __future__ import annotations

import io
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "nets" / "data" / "demo"


def _bpy_main(zip_path: Path, work: Path) -> None:
    import contextlib
    import traceback

    import bpy
    import numpy as np

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo="user_default", enable_on_install=True)
    sio = sys.modules["bl_ext.user_default.scan_retarget.addon.scan_io"]
    ops = bpy.ops.scan_retarget
    frames = sorted((DEMO / "source").glob("*.ply"))
    R = {}

    def folder(name, n=4):
        d = work / name
        d.mkdir()
        for f in frames[:n]:
            (d / f.name).write_bytes(f.read_bytes())
        return d

    def coords(obj):
        co = np.zeros(3 * len(obj.data.vertices), np.float32)
        obj.data.vertices.foreach_get("co", co)
        return co

    def counting(name):
        """Count the calls of scan_io's function ``name`` (the module's global, as its callers look it up)."""
        real = getattr(sio, name)
        calls = []

        def f(*a, **k):
            calls.append(1)
            return real(*a, **k)
        setattr(sio, name, f)
        return calls, lambda: setattr(sio, name, real)

    # a sequence that cannot be read (a bad file, the folder moved) is not read again at every frame change ------
    def bad_file():
        bpy.ops.wm.read_homefile(use_empty=True)
        d = folder("bad")
        assert ops.import_scans(directory=str(d)) == {"FINISHED"}
        blend = work / "bad.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(blend))
        (d / frames[3].name).write_text("nonsense")   # a frame rewritten badly after the import
        sio.forget_sequences()
        bpy.ops.wm.open_mainfile(filepath=str(blend))
        sio.forget_sequences()                          # as in a new Blender session
        scene = bpy.context.scene
        obj = next(o for o in scene.objects if sio.SOURCE_KEY in o)
        before = coords(obj)
        reads, undo = counting("read_frames")
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err):
                for f in range(2, 7):
                    scene.frame_set(f)
            out = {"reads_bad": len(reads), "messages": [ln for ln in err.getvalue().splitlines()
                                                         if ln.startswith("Scan Retarget:")],
                   "kept": bool(np.array_equal(before, coords(obj)))}
            # looked at again once RETRY_S has passed, the files unchanged: still not read
            sio.RETRY_S = 0.0
            scene.frame_set(2)
            out["reads_retry_unchanged"] = len(reads)
            # the file put right: read again (once RETRY_S has passed) and shown
            (d / frames[3].name).write_bytes(frames[3].read_bytes())
            sio.RETRY_S = 0.0
            scene.frame_set(3)
            out["reads_fixed"] = len(reads)
            out["shown_after_fix"] = obj.get(sio.SHOWN_KEY)
            # the folder gone: one message, not read at every frame change either
            moved = d.with_name("bad_moved")
            d.rename(moved)
            sio.forget_sequences()
            sio.RETRY_S = 60.0
            n0 = len(reads)
            err = io.StringIO()
            with contextlib.redirect_stderr(err):
                for f in range(1, 6):
                    scene.frame_set(f)
            out["reads_moved"] = len(reads) - n0
            out["moved_messages"] = [ln for ln in err.getvalue().splitlines() if ln.startswith("Scan Retarget:")]
            out["moved_vertices"] = len(obj.data.vertices)
        finally:
            undo()
        return out

    # the cache key of a sequence of chosen files (Select All in the file browser) is not rebuilt every frame -------
    def chosen_files():
        bpy.ops.wm.read_homefile(use_empty=True)
        d = folder("chosen", 6)
        names = [f.name for f in frames[:6]]
        assert ops.import_scans(directory=str(d), files=[{"name": n} for n in names]) == {"FINISHED"}
        scene = bpy.context.scene
        keys, undo = counting("source_key")
        try:
            for f in (2, 3, 4, 5, 6, 5, 4, 3, 2, 1):
                scene.frame_set(f)
        finally:
            undo()
        obj = scene.scan_retarget.source
        return {"source_keys": len(keys), "shown": obj.get(sio.SHOWN_KEY),
                "shown_matches": bool(np.array_equal(coords(obj), sio.cached_sequence(obj).frame(0).ravel()))}

    # the cache holds only the sequences some object of the open file shows ------------------------------------
    def cache():
        bpy.ops.wm.read_homefile(use_empty=True)
        sio.forget_sequences()
        a, b, c = folder("take_a", 3), folder("take_b", 3), folder("take_c", 3)
        ops.import_scans(directory=str(a))
        obj_a = bpy.context.scene.scan_retarget.source
        ops.import_scans(directory=str(b))
        obj_b = bpy.context.scene.scan_retarget.source
        out = {"two_takes": len(sio._SEQUENCES)}
        key_a = sio.source_key(**sio.object_source(obj_a))
        bpy.data.objects.remove(obj_a)
        ops.import_scans(directory=str(c))
        out["after_delete"] = len(sio._SEQUENCES)
        out["deleted_dropped"] = key_a not in sio._SEQUENCES
        out["kept_b"] = sio.cached_sequence(obj_b) is not None
        bpy.ops.wm.read_homefile(use_empty=True)
        ops.import_scans(directory=str(a))
        out["new_file"] = len(sio._SEQUENCES)
        # an object whose sequence was dropped (an undone delete) reads its files again at the next frame change
        obj = bpy.context.scene.scan_retarget.source
        sio.forget_sequences()
        bpy.context.scene.frame_set(2)
        out["reloaded_shown"] = obj.get(sio.SHOWN_KEY)
        return out

    for name, fn in (("bad_file", bad_file), ("chosen_files", chosen_files), ("cache", cache)):
        try:
            R[name] = fn()
        except Exception:  # noqa: BLE001 - recorded, read by the test
            R[name] = {"exception": traceback.format_exc()}
    print("REPORT " + json.dumps(R))


if __name__ != "__main__":      # the pytest side (the bpy subprocess runs the scenarios above)
    import pytest

    @pytest.fixture(scope="module")
    def report(tmp_path_factory):
        pytest.importorskip("bpy")
        from test_blender_extension import bpy_report
        return bpy_report(Path(__file__), tmp_path_factory.mktemp("probe_long"), timeout=600)[0]

    from test_blender_extension import scenario

    def test_unreadable_sequence_not_read_at_every_frame_change(report):
        """A long-capture probe: one bad file among 3,000 made every frame change read the whole folder again
        (2.7 to 3.9 s each, playback frozen) without a word; a moved folder was silent too."""
        r = scenario(report, "bad_file")
        assert r["reads_bad"] == 1 and r["reads_retry_unchanged"] == 1, r
        # one line before the read (a frame change that reads a whole take says so), one for the failure
        assert [m for m in r["messages"] if "reading the scans of" in m] and len(r["messages"]) == 2, r
        assert "cannot show its scans" in r["messages"][1] and "(4 files)" in r["messages"][0], r
        assert r["kept"], r
        assert r["reads_fixed"] == 2 and r["shown_after_fix"] == 2, r     # read again once the file is right
        assert r["reads_moved"] == 1 and len(r["moved_messages"]) == 2 and "does not exist" in r["moved_messages"][1]
        assert r["moved_vertices"] > 0, r

    def test_chosen_files_key_not_rebuilt_every_frame(report):
        """A long-capture probe: with the frames chosen in the file browser (3,000 names) each frame change split and
        JSON-encoded every name twice (1.3 ms against 0.24 for a folder, growing with the take)."""
        r = scenario(report, "chosen_files")
        assert r["source_keys"] <= 1, r
        assert r["shown"] == 0 and r["shown_matches"], r

    def test_cache_holds_only_sequences_shown(report):
        """A long-capture probe: the cache kept every sequence read since Blender started, through deleted objects and
        other files opened (96 kB a frame of mesh scans)."""
        r = scenario(report, "cache")
        assert r["two_takes"] == 2, r
        assert r["deleted_dropped"] and r["kept_b"] and r["after_delete"] == 2, r
        assert r["new_file"] == 1, r
        assert r["reloaded_shown"] == 1, r


if __name__ == "__main__":
    _bpy_main(*(Path(a) for a in sys.argv[sys.argv.index("--") + 1:][:2]))
