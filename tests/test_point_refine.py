"""The point refiner (nets.runtime.point_refine) and its fit (nets.training.point_refiner): hand-checkable cases."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from nets.core.skeleton import PARENTS
from nets.runtime.point_refine import LIMIT, POINT_SEED, PointRefiner, inputs, neighbourhoods, network, source_key
from nets.runtime.source_refine import canonical
from test_source_refine import skeleton      # frames of a random skeleton, the pelvis 0.9 m up

SHIPPED = Path(__file__).resolve().parent.parent / "nets" / "weights" / "compact"
DEMO = Path(__file__).resolve().parent.parent / "nets" / "data" / "demo"


def arrays(rng=None, h=(4, 5, 6), c2=(0.0, 0.0, 0.0), k=3, points=64):
    """A point refiner's arrays: random weights (or zero), the last bias c2."""
    H1, H2, H3 = h
    shapes = {"p0": (3, H1), "e0": (22, H1), "p1": (H1, H2), "c1": (H2,), "h0": (H2, H3), "f0": (22, H3),
              "s0": (63, H3), "h1": (H3, 3), "c2": (3,)}
    a = {n: (rng.normal(0, 0.5, s) if rng is not None else np.zeros(s)).astype(np.float32) for n, s in shapes.items()}
    a["c2"] = np.asarray(c2, np.float32)
    return {**a, "k": np.int64(k), "points": np.int64(points), "skr": np.array(skr_key()),
            "source": np.array(source_key(SHIPPED / "source_refiner.npz"))}


def unsmoothed(folder: Path) -> None:
    """The folder's runtime.json without point_smoothing's running average (the refiners' own moves, frame by frame)."""
    import json
    f = folder / "runtime.json"
    f.write_text(json.dumps({**json.loads(f.read_text()), "point_smoothing": 1.0}))


def skr_key():
    from nets.runtime.rest_refine import skr_key as key
    return key(SHIPPED / "skr.safetensors")


def test_neighbourhoods_are_the_nearest_points_less_the_joint_nearest_first():
    P = np.stack([np.arange(10.0), np.zeros(10), np.zeros(10)], 1)
    J = np.zeros((22, 3))
    J[:, 0] = 2.2
    J[5, 0] = 8.9
    N = neighbourhoods(P, J, 3)
    assert N.shape == (22, 3, 3)
    assert np.allclose(N[0, :, 0], [-0.2, 0.8, -1.2]) and np.allclose(N[5, :, 0], [0.1, -0.9, -1.9])
    assert np.allclose(N[..., 1:], 0)
    # fewer points than k: the nearest repeated
    N = neighbourhoods(P[:2], J, 4)
    assert np.allclose(N[0, :, 0], [-1.2, -2.2, -1.2, -1.2])


def test_inputs_turn_and_scale_with_the_skeleton():
    """Turning the body and its points about the vertical, moving and scaling them leaves the inputs as they were."""
    rng = np.random.default_rng(0)
    J = skeleton(rng)
    pts = [J[t] + rng.normal(0, 0.05, (22, 3)) for t in range(len(J))]
    pts = [np.concatenate([p, J[t, :1] + rng.normal(0, 0.3, (40, 3))]) for t, p in enumerate(pts)]
    a = 0.7
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    move = lambda X: 1.6 * (X @ Rz.T) + [0.3, -2.0, 0.1]
    N0, x0, _, s0 = inputs(pts, J, 5)
    N1, x1, _, s1 = inputs([move(p) for p in pts], move(J), 5)
    assert np.allclose(N0, N1, atol=1e-5) and np.allclose(x0, x1, atol=1e-9) and np.allclose(s1, 1.6 * s0)   # float32 search


def test_numpy_forward_pass_equals_the_torch_net_it_was_trained_as():
    torch = pytest.importorskip("torch")
    from nets.training.point_refiner import net
    torch.manual_seed(0)
    m = net(torch)()
    for p in m.parameters():            # the head starts at zero: give every weight something
        torch.nn.init.normal_(p, 0, 0.3)
    rng = np.random.default_rng(1)
    N, x = rng.normal(0, 0.3, (4, 22, 32, 3)).astype(np.float32), rng.normal(0, 0.5, (4, 63)).astype(np.float32)
    want = m(torch.from_numpy(N), torch.from_numpy(x)).detach().numpy()
    assert np.abs(want).max() > 0.1
    assert np.allclose(network(m.arrays(), N, x), want, atol=1e-4)


def test_a_constant_output_moves_every_joint_along_the_bodys_own_axis_within_the_limit(tmp_path):
    """A network whose output is the constant (0.05, 0, 0) moves each joint 0.05 x the skeleton's RMS size along
    the body's left-right axis; a constant of 1 is held to LIMIT."""
    rng = np.random.default_rng(2)
    J = skeleton(rng)
    pts = [j + rng.normal(0, 0.05, (22, 3)) for j in J]
    _, R, size = canonical(J)
    for c, want in ((0.05, 0.05), (1.0, LIMIT)):
        np.savez(tmp_path / "p.npz", **arrays(c2=(c, 0, 0)))
        moved = PointRefiner(tmp_path / "p.npz")(pts, J)
        axis = R[:, 0, :]           # the body's +X in world coordinates (the first row of the turn)
        assert np.allclose(moved - J, (want * size[:, 0, 0])[:, None, None] * axis[:, None, :], atol=1e-5)


def test_bad_point_refiner_files_are_refused(tmp_path):
    good = arrays(np.random.default_rng(3))
    cases = {"missing": {k: v for k, v in good.items() if k != "h1"},
             "shape": {**good, "e0": np.zeros((21, 4), np.float32)},
             "inner": {**good, "p1": np.zeros((5, 5), np.float32)},
             "nan": {**good, "c2": np.array([0, np.nan, 0], np.float32)},
             "k": {**good, "k": np.int64(0)}}
    for name, a in cases.items():
        np.savez(tmp_path / f"{name}.npz", **a)
        with pytest.raises(ValueError):
            PointRefiner(tmp_path / f"{name}.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable point refiner"):
        PointRefiner(tmp_path / "junk.npz")
    np.savez(tmp_path / "ok.npz", **good)
    PointRefiner(tmp_path / "ok.npz", SHIPPED / "skr.safetensors")
    other = tmp_path / "other_skr.safetensors"
    other.write_bytes((SHIPPED / "skr.safetensors").read_bytes() + b" ")
    with pytest.raises(ValueError, match="fitted for other SKR weights"):
        PointRefiner(tmp_path / "ok.npz", other)
    PointRefiner(tmp_path / "ok.npz", SHIPPED / "skr.safetensors", SHIPPED / "source_refiner.npz")
    for source in (None, other):        # fitted after the shipped source refiner: not after none, nor another
        with pytest.raises(ValueError, match="another source refiner"):
            PointRefiner(tmp_path / "ok.npz", SHIPPED / "skr.safetensors", source)


def test_retargeter_moves_the_source_joints_by_the_weights_folders_point_refiner(tmp_path):
    """A point refiner that gives nothing leaves the runtime's outputs as they are without one; one that moves
    every joint moves the source joints SMRM reads by exactly that (the scan subsamples drawn as the runtime
    draws them), stepping equals running, and the runtime can be built without it."""
    from nets.core.inputs import load_points_file, load_source, subsample
    from nets.runtime.retargeter import Retargeter
    V, F = load_points_file(DEMO / "target.ply")
    scans = load_source(DEMO / "source")[:14]
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w)
    (w / "point_refiner.npz").unlink(missing_ok=True)
    (w / "point_refiner_2.npz").unlink(missing_ok=True)      # fitted after the shipped first one
    unsmoothed(w)
    plain = Retargeter(V, F, w)
    assert plain.point_refiner is None
    a = plain.run(scans, vertices=False)
    np.savez(w / "point_refiner.npz", **arrays(np.random.default_rng(4), c2=(0, 0, 0)) | {"h1": np.zeros((6, 3), np.float32)})
    z = Retargeter(V, F, w).run(scans, vertices=False)
    for k in a:
        assert np.allclose(a[k], z[k], atol=1e-5), k
    rng = np.random.default_rng(5)
    np.savez(w / "point_refiner.npz", **arrays(rng, k=8, points=300))
    r = Retargeter(V, F, w)
    b = r.run(scans, vertices=False)
    pts = [subsample(s, 300, t + POINT_SEED) for t, s in enumerate(scans)]
    want = r.point_refiner(pts, a["source_joints"])
    assert np.abs(want - a["source_joints"]).max() > 0.01
    assert np.allclose(b["source_joints"], want, atol=1e-5)
    assert not np.allclose(b["rotations"], a["rotations"], atol=1e-4)            # SMRM read the moved joints
    r.reset()
    stepped = [r.step(s) for s in scans] + [r.finish()]
    got = np.concatenate([o["source_joints"] for o in stepped])
    assert np.allclose(got, b["source_joints"], atol=1e-5)
    assert Retargeter(V, F, w, point_refiner=False).point_refiner is None
    assert Retargeter(V, F, w, source_refiner=False).point_refiner is None    # it reads the source refiner's joints
    (w / "source_refiner.npz").unlink()       # fitted after the shipped source refiner, not after none
    with pytest.raises(ValueError, match="another source refiner"):
        Retargeter(V, F, w)


def test_fit_learns_a_constant_error_and_scores_it():
    """Readings whose joints are each off by a fixed amount in the skeleton's frame: a short fit takes most of
    it away on other frames, and ``scored`` reports both errors in metres."""
    pytest.importorskip("torch")
    from nets.training.point_refiner import scored, train
    rng = np.random.default_rng(6)
    n = 1024
    off = rng.normal(0, 0.05, (22, 3)).astype(np.float32)
    d = {"N": rng.normal(0, 0.1, (n, 22, 8, 3)).astype(np.float32), "x": rng.normal(0, 0.5, (n, 63)).astype(np.float32),
         "target": np.broadcast_to(off, (n, 22, 3)).copy(), "size": np.full(n, 0.5, np.float32)}
    d["target"] += rng.normal(0, 0.002, d["target"].shape).astype(np.float32)
    fit = train(d, np.arange(768), 1000, log=lambda *_: None, mirror=False)
    res = scored(d, np.arange(768, n), fit)
    before, after = res["all joints"]
    assert before == pytest.approx(0.5 * np.linalg.norm(off, axis=-1).mean(), rel=0.05)
    assert after < 0.3 * before


def test_readings_key_leaves_the_point_refiner_out_when_asked(tmp_path):
    """The point refiner's readings are made without it: writing one leaves their key as it was, and so does
    refitting the source refiner (whose readings are made without both), but not the runtime's own key."""
    from nets.training.height import weights_id
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w, ignore=shutil.ignore_patterns("candidates"))
    (w / "point_refiner.npz").unlink(missing_ok=True)
    a, a_off, a_src = weights_id(w), weights_id(w, point_refiner=False), weights_id(w, source_refiner=False)
    np.savez(w / "point_refiner.npz", **arrays())
    assert weights_id(w, point_refiner=False) == a_off and weights_id(w, source_refiner=False) == a_src
    assert weights_id(w) != a


def test_many_frames_at_once_equal_frame_by_frame(tmp_path):
    """A call on more frames than a chunk gives what one call a frame gives."""
    from nets.runtime.point_refine import CHUNK
    rng = np.random.default_rng(7)
    J = skeleton(rng, CHUNK + 6)
    pts = [j[rng.integers(0, 22, 80)] + rng.normal(0, 0.05, (80, 3)) for j in J]
    np.savez(tmp_path / "p.npz", **arrays(rng, k=5))
    r = PointRefiner(tmp_path / "p.npz")
    whole = r(pts, J)
    assert np.abs(whole - J).max() > 1e-3
    assert np.allclose(whole, np.concatenate([r([p], j[None]) for p, j in zip(pts, J)]), atol=1e-6)


def test_the_fits_mirror_image_is_the_inputs_of_the_mirrored_scan_and_joints():
    """train()'s mirrored batches are what the mirror image (x -> -x, left and right joints swapped) of the scans
    and the joints would read: the neighbourhoods, the skeleton and the target."""
    torch = pytest.importorskip("torch")
    from nets.core.skeleton import MIRROR
    from nets.training.point_refiner import mirrored
    rng = np.random.default_rng(8)
    J, T = skeleton(rng, 2), skeleton(rng, 2)           # the joints as read and the truth
    pts = [j[rng.integers(0, 22, 200)] + rng.normal(0, 0.04, (200, 3)) for j in J]
    flip = np.array([-1.0, 1.0, 1.0])

    def readings(pts, J, T):
        N, x, R, size = inputs(pts, J, 6)
        return N, x, ((T - J) @ np.swapaxes(R, -1, -2)) / size
    a = readings(pts, J, T)
    b = readings([p * flip for p in pts], J[:, MIRROR] * flip, T[:, MIRROR] * flip)
    got = mirrored(torch, *(torch.from_numpy(np.ascontiguousarray(v)) for v in a))
    assert np.abs(b[0] - a[0]).max() > 0.01
    for want, g in zip(b, got):
        assert np.allclose(g.numpy(), want, atol=1e-5)


def test_writing_a_source_refiner_removes_the_point_refiner_read_after_the_old_one(tmp_path, capsys):
    from nets.training.source_refiner import join, save
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w, ignore=shutil.ignore_patterns("candidates"))
    layers = [(np.zeros((63, 4)), np.zeros(4)), (np.zeros((4, 4)), np.zeros(4)), (np.zeros((4, 63)), np.zeros(63))]
    save(w / "source_refiner.npz", layers, w / "skr.safetensors")
    assert not (w / "point_refiner.npz").exists() and "point_refiner" in capsys.readouterr().out
    np.savez(w / "point_refiner.npz", **arrays())
    join([w / "source_refiner.npz"], w / "source_refiner.npz", w / "skr.safetensors")
    assert not (w / "point_refiner.npz").exists()


def test_a_second_point_refiner_moves_the_joints_the_first_gave_on_the_same_subsamples(tmp_path):
    """point_refiner_2.npz after point_refiner.npz: the runtime's source joints are the second's move of the
    first's joints, both on the subsamples the runtime draws; a second that gives nothing changes nothing; the
    runtime can be built without it (second_point_refiner=False) and, without the first, has neither; a second
    fitted after another first refiner, or reading another subsample size, is refused."""
    from nets.core.inputs import load_points_file, load_source, subsample
    from nets.runtime.point_refine import FIRST, SECOND
    from nets.runtime.retargeter import Retargeter
    V, F = load_points_file(DEMO / "target.ply")
    scans = load_source(DEMO / "source")[:14]
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w, ignore=shutil.ignore_patterns("candidates", SECOND))
    unsmoothed(w)
    np.savez(w / FIRST, **arrays(np.random.default_rng(9), k=8, points=300))
    one = Retargeter(V, F, w)
    assert one.point_refiner_2 is None
    a = one.run(scans, vertices=False)
    after = np.array(source_key(w / FIRST))
    np.savez(w / SECOND, **arrays(np.random.default_rng(10), k=8, points=300) | {"h1": np.zeros((6, 3), np.float32),
                                                                                  "after": after})
    z = Retargeter(V, F, w).run(scans, vertices=False)
    for k in a:
        assert np.allclose(a[k], z[k], atol=1e-5), k
    np.savez(w / SECOND, **arrays(np.random.default_rng(11), k=6, points=300), after=after)
    r = Retargeter(V, F, w)
    assert r.point_refiner_2 is not None
    b = r.run(scans, vertices=False)
    pts = [subsample(s, 300, t + POINT_SEED) for t, s in enumerate(scans)]
    want = r.point_refiner_2(pts, a["source_joints"])
    assert np.abs(want - a["source_joints"]).max() > 0.01
    assert np.allclose(b["source_joints"], want, atol=1e-5)
    r.reset()
    stepped = np.concatenate([o["source_joints"] for o in [r.step(s) for s in scans] + [r.finish()]])
    assert np.allclose(stepped, b["source_joints"], atol=1e-5)
    assert Retargeter(V, F, w, second_point_refiner=False).point_refiner_2 is None
    assert Retargeter(V, F, w, point_refiner=False).point_refiner_2 is None
    np.savez(w / SECOND, **arrays(np.random.default_rng(11), k=6, points=200), after=after)
    with pytest.raises(ValueError, match="subsample of 200 points"):
        Retargeter(V, F, w)
    np.savez(w / SECOND, **arrays(np.random.default_rng(11), k=6, points=300), after=after)
    np.savez(w / FIRST, **arrays(np.random.default_rng(12), k=8, points=300))      # another first refiner
    with pytest.raises(ValueError, match="another first point refiner"):
        Retargeter(V, F, w)
    np.savez(w / SECOND, **arrays(np.random.default_rng(11), k=6, points=300))      # no "after": fitted after none
    with pytest.raises(ValueError, match="another first point refiner"):
        Retargeter(V, F, w)


def test_the_second_refiners_readings_key_reads_the_first_and_not_the_second(tmp_path):
    """The second refiner's readings are made with the first and without the second: writing a second leaves
    their key as it was; writing another first changes it."""
    from nets.runtime.point_refine import FIRST, SECOND
    from nets.training.height import weights_id
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w, ignore=shutil.ignore_patterns("candidates"))
    np.savez(w / FIRST, **arrays())
    key = weights_id(w, point_refiner=True, second_point_refiner=False)
    np.savez(w / SECOND, **arrays(), after=np.array(source_key(w / FIRST)))
    assert weights_id(w, point_refiner=True, second_point_refiner=False) == key
    assert weights_id(w) != key
    np.savez(w / FIRST, **arrays(np.random.default_rng(13)))
    assert weights_id(w, point_refiner=True, second_point_refiner=False) != key
    # point_smoothing: no part of those readings (the first refiner's joints are read unsmoothed), nor of the first
    # one's (no point refiner), but of readings with both
    import json
    key2, key1, both = (weights_id(w, point_refiner=True, second_point_refiner=False),
                        weights_id(w, point_refiner=False), weights_id(w))
    settings = json.loads((w / "runtime.json").read_text())
    (w / "runtime.json").write_text(json.dumps({**settings, "point_smoothing": 0.45}))
    assert weights_id(w, point_refiner=True, second_point_refiner=False) == key2
    assert weights_id(w, point_refiner=False) == key1 and weights_id(w) != both


def test_writing_a_source_refiner_or_a_first_point_refiner_removes_a_second(tmp_path, capsys):
    """A new source refiner removes both point refiners; the fit of a first one (nets.training.point_refiner
    --write) removes a second fitted after the one before, and --stage 2 needs a first."""
    from nets.runtime.point_refine import FIRST, SECOND
    from nets.training.source_refiner import save
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w, ignore=shutil.ignore_patterns("candidates"))
    np.savez(w / SECOND, **arrays(), after=np.array(source_key(w / FIRST)))
    layers = [(np.zeros((63, 4)), np.zeros(4)), (np.zeros((4, 4)), np.zeros(4)), (np.zeros((4, 63)), np.zeros(63))]
    save(w / "source_refiner.npz", layers, w / "skr.safetensors")
    assert not (w / FIRST).exists() and not (w / SECOND).exists() and "--stage 2" in capsys.readouterr().out
    from nets.training.point_refiner import main
    with pytest.raises(SystemExit):
        main(["--weights", str(w), "--stage", "2", "--sequences", "1", "--bent", "0"])
    assert "is missing" in capsys.readouterr().err
    # a first refiner fitted and written (a short fit on five fresh sequences) removes the second
    pytest.importorskip("torch")
    shutil.copy(SHIPPED / "source_refiner.npz", w / "source_refiner.npz")
    np.savez(w / SECOND, **arrays(), after=np.array("a first refiner before"))
    main(["--weights", str(w), "--sequences", "5", "--bent", "0", "--steps", "2", "--write",
          "--data", str(tmp_path / "readings.npz"), "--out", str(tmp_path / "table.md")])
    assert (w / FIRST).exists() and not (w / SECOND).exists()
    assert "--stage 2 --write fits it again" in capsys.readouterr().out
    from nets.runtime.point_refine import PointRefiner as PR
    assert PR(w / FIRST, w / "skr.safetensors", w / "source_refiner.npz").after == "none"


def test_point_smoothing_averages_the_point_refiners_correction_over_the_frames(tmp_path):
    """runtime.json's point_smoothing a: the source joints SMRM reads are the joints the point refiners read plus
    the running average c_t = c_(t-1) + a (d_t - c_(t-1)) of their corrections d_t (c_0 = d_0), checked against
    the runtime without the refiners and with them unsmoothed; stepping equals running, a second run starts the
    average again, and a weight outside 0.05 .. 1 is refused."""
    import json
    from nets.core.inputs import load_points_file, load_source
    from nets.runtime.retargeter import Retargeter
    V, F = load_points_file(DEMO / "target.ply")
    scans = load_source(DEMO / "source")[:14]
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w, ignore=shutil.ignore_patterns("candidates"))
    settings = json.loads((w / "runtime.json").read_text())

    def write(**kw):
        (w / "runtime.json").write_text(json.dumps({**settings, **kw}))

    write(point_smoothing=1.0)
    plain = Retargeter(V, F, w, point_refiner=False).run(scans, vertices=False)["source_joints"]
    full = Retargeter(V, F, w).run(scans, vertices=False)["source_joints"]
    d = full.astype(np.float64) - plain
    assert np.abs(d[1:] - d[:-1]).max() > 1e-3          # the correction changes from frame to frame
    assert np.abs(d[1] - d[0]).max() > 1e-3
    write(point_smoothing=0.3)
    r = Retargeter(V, F, w)
    got = r.run(scans, vertices=False)
    c, want = d[0], [plain[0] + d[0]]
    for t in range(1, len(d)):
        c = c + 0.3 * (d[t] - c)
        want.append(plain[t] + c)
    assert np.allclose(got["source_joints"], np.array(want), atol=2e-5)
    assert np.allclose(got["source_joints"][1], plain[1] + 0.7 * d[0] + 0.3 * d[1], atol=2e-5)    # by hand
    assert not np.allclose(got["source_joints"][1], plain[1] + 0.3 * d[0] + 0.7 * d[1], atol=2e-5)
    assert np.allclose(r.run(scans, vertices=False)["source_joints"], got["source_joints"], atol=1e-6)
    r.reset()
    stepped = [r.step(s) for s in scans] + [r.finish(vertices=False)]
    for k in ("source_joints", "joints", "rotations", "root"):
        assert np.allclose(np.concatenate([o[k] for o in stepped]), got[k], atol=1e-5), k
    r.point_smoothing = 1.0         # set on the runtime: the average is off from the next frame on
    r.reset()
    assert np.allclose(r.run(scans, vertices=False)["source_joints"], full, atol=1e-6)
    r.point_smoothing = 0.3
    assert np.allclose(r._point_refined(np.empty((0, 22, 3), np.float32)), np.empty((0, 22, 3)))   # no frames
    for bad in (0.0, 1.5):
        write(point_smoothing=bad)
        with pytest.raises(ValueError, match="point_smoothing must be a fraction from 0.05 to 1"):
            Retargeter(V, F, w)
