"""The source refiner (nets.runtime.source_refine) and its fit (nets.training.source_refiner): hand-checkable cases."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from nets.core.skeleton import JOINT_NAMES, MIRROR, PARENTS
from nets.runtime.rest_refine import skr_key
from nets.runtime.source_refine import IN, LIMIT, SourceRefiner, canonical, correct, past_frames

SHIPPED = Path(__file__).resolve().parent.parent / "nets" / "weights" / "compact"
WRIST, ANKLE = (JOINT_NAMES.index(n) for n in ("left_wrist", "left_ankle"))


def yaw(points, a):
    c, s = np.cos(a), np.sin(a)
    return points @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T


def skeleton(rng, frames=5):
    """Frames of a skeleton: the pelvis 0.9 m up, every other joint a random step from its parent."""
    J = np.zeros((frames, 22, 3))
    J[:, 0] = [0.2, -0.4, 0.9]
    for j, p in enumerate(PARENTS):
        if p >= 0:
            J[:, j] = J[:, p] + rng.normal(0, 0.1, (frames, 3)) - [0, 0, 0.25 if j in (4, 5, 7, 8) else 0]
    return J


def layers_of(rng=None, hidden=8, bias=None, scale=0.05):
    """MLP layers (63 -> hidden -> hidden -> 63): random weights (or zero), the last bias ``bias`` if given."""
    shapes = [(IN, hidden), (hidden, hidden), (hidden, IN)]
    out = [(rng.normal(0, scale, s) if rng is not None else np.zeros(s), np.zeros(s[1])) for s in shapes]
    if bias is not None:
        out[-1] = (out[-1][0], np.asarray(bias, np.float64))
    return out


def write_model(path, layers=None, skr=SHIPPED / "skr.safetensors"):
    from nets.training.source_refiner import save
    save(path, layers_of() if layers is None else layers, skr)


def wrist_bias(amount):
    """The last bias that moves the left wrist ``amount`` (in units of the skeleton's size) along the body's
    left-right axis, and nothing else."""
    b = np.zeros(IN)
    b[3 * (WRIST - 1)] = amount
    return b


def test_a_constant_output_moves_the_joint_along_the_bodys_own_axis():
    """An MLP that gives 0.1 for the wrist's x (its own frame) moves the wrist 0.1 x the skeleton's RMS size
    along the body's left-right axis (hips and shoulders), in world coordinates, and nothing else."""
    J = skeleton(np.random.default_rng(0))
    d = correct(layers_of(bias=wrist_bias(0.1)), J)
    rel = J - J[:, :1]
    size = np.sqrt((rel ** 2).sum(-1).mean(-1))
    across = J[:, 1] - J[:, 2] + J[:, 16] - J[:, 17]
    across[:, 2] = 0
    want = 0.1 * size[:, None] * across / np.linalg.norm(across, axis=-1, keepdims=True)
    assert np.allclose(d[:, WRIST], want)
    assert np.allclose(np.delete(d, WRIST, axis=1), 0)


def test_the_correction_turns_moves_and_grows_with_the_body():
    rng = np.random.default_rng(1)
    J = skeleton(rng)
    layers = layers_of(rng, scale=0.3)
    d = correct(layers, J)
    assert np.abs(d).max() > 1e-3                                                # something to compare
    assert np.allclose(correct(layers, yaw(J, 0.8)), yaw(d, 0.8))                # turned about the vertical
    assert np.allclose(correct(layers, J + [3.0, -1.0, 0.5]), d)                 # moved
    assert np.allclose(correct(layers, 1.7 * J), 1.7 * d)                        # scaled about the origin
    assert np.allclose(d[:, 0], 0)                                               # the pelvis stays


def test_the_mirror_image_in_the_skeletons_frame():
    """canonical() of a skeleton mirrored in the world (x -> -x, left and right swapped) is the mirror image
    of its canonical() (what the fit's augmentation assumes); mirroring twice gives the same."""
    from nets.training.source_refiner import mirrored
    J = skeleton(np.random.default_rng(4))
    Jm = J[:, list(MIRROR)] * [-1.0, 1.0, 1.0]
    x, _, _ = canonical(J)
    xm, _, _ = canonical(Jm)
    assert np.allclose(xm, mirrored(x)) and np.allclose(mirrored(mirrored(x)), x)


def test_no_joint_is_moved_further_than_the_limit():
    J = skeleton(np.random.default_rng(2))
    b = np.zeros(IN)
    b[3 * (ANKLE - 1) + 2] = 10.0                                                # far beyond anything fitted
    d = correct(layers_of(bias=b), J)
    size = J[:, 0, 2] - J[:, :, 2].min(1)
    assert np.allclose(np.linalg.norm(d[:, ANKLE], axis=-1), LIMIT * size)


def test_refiner_file_is_checked(tmp_path):
    np.savez(tmp_path / "a.npz", horizontal=np.zeros((22, 22)), vertical=np.zeros((22, 22)), skr=np.array("x"))
    with pytest.raises(ValueError, match="missing w0, b0.*older format"):                 # the linear refiner's
        SourceRefiner(tmp_path / "a.npz")
    for i, (layer, w, b, match) in enumerate([(0, (62, 8), 8, r"layer 0 must be a \(63, H\) weight"),
                                               (0, (63, 8), 7, "layer 0 must be"),       # the bias's length
                                               (1, (7, 8), 8, r"layer 1 must be a \(8, H\) weight"),
                                               (2, (8, 62), 62, r"layer 2 must be a \(8, 63\)")]):
        bad = layers_of()
        bad[layer] = (np.zeros(w), np.zeros(b))
        write_model(tmp_path / f"b{i}.npz", bad)
        with pytest.raises(ValueError, match=match):
            SourceRefiner(tmp_path / f"b{i}.npz")
    write_model(tmp_path / "c.npz", layers_of(bias=np.full(IN, np.nan)))
    with pytest.raises(ValueError, match="layer 2 must be finite"):
        SourceRefiner(tmp_path / "c.npz")
    write_model(tmp_path / "e.npz")
    SourceRefiner(tmp_path / "e.npz", SHIPPED / "skr.safetensors")
    other = tmp_path / "other_skr.safetensors"
    other.write_bytes((SHIPPED / "skr.safetensors").read_bytes() + b" ")
    with pytest.raises(ValueError, match="fitted for other SKR weights"):
        SourceRefiner(tmp_path / "e.npz", other)
    (tmp_path / "f.npz").write_bytes((tmp_path / "e.npz").read_bytes()[:100])    # cut short
    with pytest.raises(ValueError, match="not a readable source refiner"):
        SourceRefiner(tmp_path / "f.npz")
    arrays = {f"{k}{i}": a for i, wb in enumerate(layers_of()) for k, a in zip("wb", wb)}
    np.savez(tmp_path / "g.npz", **{**arrays, "w0": np.array([object()])}, skr=np.array("x"))
    with pytest.raises(ValueError, match="g.npz: not a readable source refiner"):           # pickled objects
        SourceRefiner(tmp_path / "g.npz")


def test_fit_learns_a_known_correction_and_the_runtime_applies_what_was_fitted(tmp_path):
    """Readings whose truth is SKR's joints with the left wrist moved 5 % of the body's size along its
    left-right axis (and its mirror image: the right wrist the other way), on bodies turned every way: the
    torch fit takes most of that error away, and SourceRefiner loaded from the saved layers gives what the
    fitted layers give."""
    from nets.training.source_refiner import errors, train
    rng = np.random.default_rng(3)
    S = np.concatenate([yaw(skeleton(rng, 20), a) for a in rng.uniform(-3, 3, 30)])
    b = wrist_bias(0.05)
    right = JOINT_NAMES.index("right_wrist")
    b[3 * (right - 1)] = -0.05
    T = S + correct(layers_of(bias=b), S)
    layers = train(S, T, seed=0, hidden=32, epochs=100, dropout=0.0, log=lambda *a: None)
    R = S + correct(layers, S)
    assert errors(S, T)["all joints"] > 0.001
    assert errors(R, T)["all joints"] < 0.3 * errors(S, T)["all joints"]
    write_model(tmp_path / "m.npz", layers)
    assert np.allclose(SourceRefiner(tmp_path / "m.npz")(S), R, atol=1e-5)


def test_retargeter_reads_the_source_through_the_weights_folders_refiner(tmp_path):
    """With a refiner that moves the left wrist along the body's left-right axis, the runtime's source joints
    are the plain runtime's (the lag smoother's) so corrected; SMRM reads them too. A refiner for other SKR
    weights is refused, unless the runtime is built without it."""
    from nets.core.inputs import load_points_file, load_source
    from nets.runtime.retargeter import Retargeter
    demo = Path(__file__).resolve().parent.parent / "nets" / "data" / "demo"
    V, F = load_points_file(demo / "target.ply")
    scans = load_source(demo / "source")[:14]
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w)
    (w / "point_refiner.npz").unlink(missing_ok=True)      # fitted after the shipped source refiner
    (w / "source_refiner.npz").unlink(missing_ok=True)
    plain = Retargeter(V, F, w)
    assert plain.source_refiner is None
    a = plain.run(scans, vertices=False)
    layers = layers_of(bias=wrist_bias(0.2))
    write_model(w / "source_refiner.npz", layers)
    r = Retargeter(V, F, w)
    b = r.run(scans, vertices=False)
    want = a["source_joints"] + correct(layers, a["source_joints"])
    assert np.abs(want - a["source_joints"])[:, WRIST].max() > 0.01
    assert np.allclose(b["source_joints"], want, atol=1e-5)
    assert not np.allclose(b["rotations"], a["rotations"], atol=1e-4)            # SMRM read the corrected joints
    # a refiner that lowers both ankles lengthens the legs that the root rule reads ("refined", the default),
    # unless runtime.json's height_joints says to read them before the refiner ("unrefined")
    import json
    low = np.zeros(IN)
    for name in ("left_ankle", "right_ankle"):
        low[3 * (JOINT_NAMES.index(name) - 1) + 2] = -0.05
    write_model(w / "source_refiner.npz", layers_of(bias=low))
    settings = json.loads((w / "runtime.json").read_text())
    legs = {}
    for how in ("refined", "unrefined"):
        (w / "runtime.json").write_text(json.dumps({**settings, "height_joints": how}))
        r = Retargeter(V, F, w)
        r.run(scans, vertices=False)
        legs[how] = r.leg
    plain.run(scans, vertices=False)
    assert legs["refined"] > plain.leg + 0.01 and abs(legs["unrefined"] - plain.leg) < 1e-6
    (w / "runtime.json").write_text(json.dumps(settings))
    other = tmp_path / "other_skr.safetensors"
    other.write_bytes((SHIPPED / "skr.safetensors").read_bytes() + b" ")
    write_model(w / "source_refiner.npz", layers, skr=other)
    with pytest.raises(ValueError, match="fitted for other SKR weights"):
        Retargeter(V, F, w)
    assert Retargeter(V, F, w, source_refiner=False).source_refiner is None      # to fit it again


def test_readings_key_ignores_the_source_refiner_only_when_asked(tmp_path):
    from nets.training.height import weights_id
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w, ignore=shutil.ignore_patterns("candidates"))
    (w / "point_refiner.npz").unlink(missing_ok=True)      # the key is checked without it
    (w / "source_refiner.npz").unlink(missing_ok=True)
    a, a_off = weights_id(w), weights_id(w, source_refiner=False)
    write_model(w / "source_refiner.npz")
    assert weights_id(w, source_refiner=False) == a_off and weights_id(w) != a
    (w / "rest_refiner.npz").write_bytes(b"other")
    assert weights_id(w, source_refiner=False) != a_off


def test_refine_first_refines_before_the_lag_smoother(tmp_path):
    """runtime.json's refine_first: the refiner works on SKR's chosen readings and the lag smoother then
    smooths the refined joints, so the source joints are the smoothed refined readings (not the refined
    smoothed ones). A value that is not true or false is refused."""
    import json
    from nets.core.filters import LagSmoother
    from nets.core.inputs import load_points_file, load_source
    from nets.runtime.retargeter import Retargeter
    demo = Path(__file__).resolve().parent.parent / "nets" / "data" / "demo"
    V, F = load_points_file(demo / "target.ply")
    scans = load_source(demo / "source")[:20]
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w)
    (w / "point_refiner.npz").unlink(missing_ok=True)      # the source refiner alone is compared
    settings = json.loads((w / "runtime.json").read_text())
    out = {}
    for first in (False, True):
        (w / "runtime.json").write_text(json.dumps({**settings, "refine_first": first}))
        r = Retargeter(V, F, w)
        out[first] = r.run(scans, vertices=False)
        assert r.refine_first is first
    r = Retargeter(V, F, w)                     # the readings themselves, before any smoothing
    raw = r._scan_joints(scans, flush=True)
    smooth = lambda J: LagSmoother(r.latency, width=r.latency_width).run(J)

    def refined(J):                             # each a sequence of its own (the shipped refiner has a temporal MLP)
        r.source_refiner.reset()
        return r.source_refiner(J)
    assert np.allclose(out[True]["source_joints"], smooth(refined(raw)), atol=1e-4)
    assert np.allclose(out[False]["source_joints"], refined(smooth(raw)), atol=1e-4)
    assert not np.allclose(out[True]["source_joints"], out[False]["source_joints"], atol=1e-4)
    # frame by frame (step, then finish) as in one call
    (w / "runtime.json").write_text(json.dumps({**settings, "refine_first": True}))
    r = Retargeter(V, F, w)
    parts = [r.step(s)["source_joints"] for s in scans] + [r.finish()["source_joints"]]
    assert np.allclose(np.concatenate(parts), out[True]["source_joints"], atol=1e-5)
    # the joints before the refiner, which height_joints "unrefined" reads, do not exist then
    (w / "runtime.json").write_text(json.dumps({**settings, "refine_first": True, "height_joints": "unrefined"}))
    with pytest.raises(ValueError, match="refine_first false"):
        Retargeter(V, F, w)
    (w / "runtime.json").write_text(json.dumps({**settings, "refine_first": "yes"}))
    with pytest.raises(ValueError, match="refine_first"):
        Retargeter(V, F, w)


def temporal_layers(rng, window, hidden=8, scale=0.3):
    """Random MLP layers for a temporal refiner reading the frames ``window`` before each frame."""
    shapes = [(IN + 66 * len(window), hidden), (hidden, hidden), (hidden, IN)]
    return [(rng.normal(0, scale, s), rng.normal(0, scale, s[1])) for s in shapes]


def walking(rng, frames):
    """A skeleton that walks along +Y and swings its left wrist forward and back, frame by frame."""
    J = np.repeat(skeleton(rng, 1), frames, 0)
    t = np.arange(frames)
    J += np.stack([np.zeros(frames), 0.02 * t, np.zeros(frames)], 1)[:, None]
    J[:, WRIST, 1] += 0.2 * np.sin(0.3 * t)
    return J


def test_past_frames_repeat_the_first_frame_before_the_sequence():
    seq = np.arange(6, dtype=float)[:, None, None] * np.ones((1, 22, 3))
    got = past_frames(seq, (1, 3))[..., 0, 0]
    assert np.array_equal(got, [[0, 0, 1, 2, 3, 4], [0, 0, 0, 0, 1, 2]])
    assert np.array_equal(past_frames(seq, (2,), start=4)[..., 0, 0], [[2, 3]])


def test_a_temporal_refiner_reads_a_sequence_in_any_chunks_and_reset_starts_anew(tmp_path):
    """Fed one frame, a few or all at once, a temporal refiner corrects a sequence alike (it keeps the frames it
    needs); after reset() a sequence is corrected as by a new refiner; a still body reads as still from its
    first frame; the per-frame refiner is a window of none."""
    from nets.training.source_refiner import save
    rng = np.random.default_rng(5)
    window = (1, 3)
    save(tmp_path / "t.npz", temporal_layers(rng, window), SHIPPED / "skr.safetensors", window)
    J = walking(rng, 12)
    r = SourceRefiner(tmp_path / "t.npz")
    assert r.window == window
    whole = r(J)
    r.reset()
    parts = np.concatenate([r(J[:5]), r(J[5:6]), r(J[6:])])
    assert np.allclose(parts, whole, atol=1e-6)
    r.reset()
    assert np.allclose(r(J[6:]), SourceRefiner(tmp_path / "t.npz")(J[6:]), atol=1e-6)
    assert not np.allclose(r(J[:6])[1:], whole[1:6], atol=1e-4)      # without reset, it goes on from frame 11
    still = np.repeat(J[:1], 4, 0)
    r.reset()
    out = r(still)
    assert np.allclose(out, out[:1], atol=1e-6)                      # no move seen: the same correction each frame
    past = past_frames(still, window)
    assert np.allclose(out[0], still[0] + correct(r.layers, still[:1], past[:, :1])[0], atol=1e-5)


def test_the_temporal_correction_turns_moves_grows_and_mirrors_with_the_body():
    from nets.training.source_refiner import mirrored
    rng = np.random.default_rng(6)
    window = (1, 2)
    J = walking(rng, 8)
    P = past_frames(J, window)
    layers = temporal_layers(rng, window)
    d = correct(layers, J, P)
    assert np.abs(d).max() > 1e-3
    assert np.allclose(correct(layers, yaw(J, 0.8), yaw(P, 0.8)), yaw(d, 0.8))
    assert np.allclose(correct(layers, J + [3.0, -1.0, 0.5], P + [3.0, -1.0, 0.5]), d)
    assert np.allclose(correct(layers, 1.7 * J, 1.7 * P), 1.7 * d)
    assert not np.allclose(correct(layers, J, P[::-1]), d)               # the earlier frames matter
    flip = [-1.0, 1.0, 1.0]
    x, _, _ = canonical(J, P)
    xm, _, _ = canonical(J[:, list(MIRROR)] * flip, P[:, :, list(MIRROR)] * flip)
    assert x.shape == (8, IN + 2 * 66)
    assert np.allclose(xm, mirrored(x)) and np.allclose(mirrored(mirrored(x)), x)


def test_a_temporal_refiner_file_is_checked(tmp_path):
    from nets.training.source_refiner import save
    rng = np.random.default_rng(7)
    save(tmp_path / "a.npz", layers_of(), SHIPPED / "skr.safetensors", (1, 4))      # a per-frame MLP's layer 0
    with pytest.raises(ValueError, match=r"layer 0 must be a \(195, H\) weight"):
        SourceRefiner(tmp_path / "a.npz")
    for i, bad in enumerate([np.array([0, 2]), np.array([1.5]), np.array([[1, 2]])]):
        arrays = {f"{k}{j}": a for j, wb in enumerate(temporal_layers(rng, (1, 2))) for k, a in zip("wb", wb)}
        np.savez(tmp_path / f"b{i}.npz", **arrays, skr=np.array("x"), window=bad)
        with pytest.raises(ValueError, match="window must be a list of frame offsets"):
            SourceRefiner(tmp_path / f"b{i}.npz")


def test_a_temporal_fit_learns_what_a_frame_alone_cannot_show(tmp_path):
    """Readings that lag the truth (the truth is each frame moved on by its last frame's move: what a causal
    smoother's lag leaves) on bodies walking every way: the per-frame fit cannot see the move and leaves most
    of the error, the temporal fit (window 1) takes most of it away, and the runtime applies what was fitted."""
    from nets.training.source_refiner import errors, save, train
    rng = np.random.default_rng(8)
    seqs = [yaw(walking(rng, 24) * rng.uniform(0.8, 1.2), a) for a in rng.uniform(-3, 3, 40)]
    S = np.concatenate(seqs)
    P = np.concatenate([past_frames(s, (1,)) for s in seqs], 1)
    T = S + (S - P[0])
    quiet = dict(seed=0, hidden=64, epochs=80, dropout=0.0, log=lambda *a: None)
    plain = S + correct(train(S, T, **quiet), S)
    layers = train(S, T, P=P, **quiet)
    temporal = S + correct(layers, S, P)
    group = "elbows, wrists"            # the left wrist's swing is the move here (the walk is taken off with the pelvis)
    before = errors(S, T)[group]
    assert before > 0.005
    assert errors(plain, T)[group] > 0.6 * before
    assert errors(temporal, T)[group] < 0.3 * before
    save(tmp_path / "m.npz", layers, SHIPPED / "skr.safetensors", (1,))
    r = SourceRefiner(tmp_path / "m.npz")
    got = []
    for s in seqs:
        r.reset()
        got.append(r(s))
    assert np.allclose(np.concatenate(got), temporal, atol=1e-4)


def test_fit_frames_carry_each_sequences_own_earlier_frames():
    """frames_of: the NaN padding after a short sequence is dropped, and the earlier frames of a frame are its
    own sequence's (the first frame repeated before it), never the sequence before."""
    from nets.training.source_refiner import frames_of
    S = np.full((2, 5, 22, 3), np.nan)
    S[0, :3] = np.arange(3)[:, None, None]
    S[1] = 10 + np.arange(5)[:, None, None]
    d = {"smoothed": S, "truth": S + 1.0, "clip": np.array([4, 7])}
    s, t, clip, P, seq = frames_of(d, (1, 2))
    assert np.array_equal(s[:, 0, 0], [0, 1, 2, 10, 11, 12, 13, 14])
    assert np.array_equal(clip, [4, 4, 4, 7, 7, 7, 7, 7]) and np.array_equal(seq, [0, 0, 0, 1, 1, 1, 1, 1])
    assert np.array_equal(P[:, :, 0, 0], [[0, 0, 1, 10, 10, 11, 12, 13], [0, 0, 0, 10, 10, 10, 11, 12]])
    assert np.allclose(t, s + 1.0) and frames_of(d)[3].shape == (0, 8, 22, 3)


def test_the_runtime_carries_a_temporal_refiner_across_steps_and_sequences(tmp_path):
    """A weights folder with a temporal refiner: the runtime's source joints are the lag smoother's joints so
    refined in one call; stepped frame by frame they are the same, and a second run of the same scans gives
    the same (the refiner's kept frames are reset with the runtime)."""
    from nets.core.inputs import load_points_file, load_source
    from nets.runtime.retargeter import Retargeter
    from nets.training.source_refiner import save
    demo = Path(__file__).resolve().parent.parent / "nets" / "data" / "demo"
    V, F = load_points_file(demo / "target.ply")
    scans = load_source(demo / "source")[:16]
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w, ignore=shutil.ignore_patterns("candidates"))
    (w / "point_refiner.npz").unlink(missing_ok=True)      # fitted after the shipped source refiner
    save(w / "source_refiner.npz", temporal_layers(np.random.default_rng(9), (1, 4), scale=0.05),
         w / "skr.safetensors", (1, 4))
    r = Retargeter(V, F, w)
    assert r.source_refiner.window == (1, 4)
    first = r.run(scans, vertices=False)["source_joints"]
    again = r.run(scans, vertices=False)["source_joints"]
    assert np.allclose(again, first, atol=1e-6)
    r.reset()
    stepped = np.concatenate([r.step(s)["source_joints"] for s in scans] + [r.finish()["source_joints"]])
    assert np.allclose(stepped, first, atol=1e-5)
    plain = Retargeter(V, F, w, source_refiner=False).run(scans, vertices=False)["source_joints"]
    want = SourceRefiner(w / "source_refiner.npz")(plain)
    assert np.allclose(first, want, atol=1e-4) and not np.allclose(first, plain, atol=1e-3)


def test_joined_refiners_give_the_mean_of_their_corrections(tmp_path):
    """--join: a per-frame and a temporal refiner in one file correct a sequence by the mean of what each does
    alone (in chunks too); a file of other SKR weights is refused; the joined file may overwrite an input."""
    from nets.training.source_refiner import join, main, save
    rng = np.random.default_rng(10)
    skr = SHIPPED / "skr.safetensors"
    save(tmp_path / "a.npz", layers_of(rng, scale=0.3), skr)
    save(tmp_path / "b.npz", temporal_layers(rng, (1, 3)), skr, (1, 3))
    J = walking(rng, 10)
    want = (SourceRefiner(tmp_path / "a.npz")(J).astype(np.float64) + SourceRefiner(tmp_path / "b.npz")(J)) / 2
    assert join([tmp_path / "a.npz", tmp_path / "b.npz"], tmp_path / "a.npz", skr) == 2
    r = SourceRefiner(tmp_path / "a.npz", skr)
    assert [w for _, w in r.members] == [(), (1, 3)]
    assert np.allclose(r(J), want, atol=1e-5)
    r.reset()
    assert np.allclose(np.concatenate([r(J[:4]), r(J[4:])]), want, atol=1e-5)
    w = tmp_path / "w"
    w.mkdir()
    (w / "skr.safetensors").write_bytes(skr.read_bytes() + b" ")          # another SKR
    with pytest.raises(ValueError, match="fitted for other SKR weights"):
        main(["--weights", str(w), "--join", str(tmp_path / "b.npz")])
    arrays = dict(np.load(tmp_path / "a.npz"))
    del arrays["m1_b2"]
    np.savez(tmp_path / "c.npz", **arrays)
    with pytest.raises(ValueError, match="missing m1_b2"):
        SourceRefiner(tmp_path / "c.npz")


def test_members_of_other_windows_read_their_own_frames(tmp_path):
    """The runtime reads the members' earlier frames once, for all their windows together: three members of
    windows (), (1, 3) and (2,) (neither a part of another) still correct a sequence, in any chunks, by the mean
    of what each does in a file of its own."""
    from nets.training.source_refiner import join, save
    rng = np.random.default_rng(11)
    skr = SHIPPED / "skr.safetensors"
    files = [tmp_path / f"{n}.npz" for n in "abc"]
    save(files[0], layers_of(rng, scale=0.3), skr)
    save(files[1], temporal_layers(rng, (1, 3)), skr, (1, 3))
    save(files[2], temporal_layers(rng, (2,)), skr, (2,))
    J = walking(rng, 12)
    alone = [SourceRefiner(f)(J).astype(np.float64) - J for f in files]
    assert min(np.abs(a - b).max() for a in alone for b in alone if a is not b) > 1e-3     # members differ
    assert join(files, tmp_path / "j.npz", skr) == 3
    r = SourceRefiner(tmp_path / "j.npz", skr)
    assert r.frames == (1, 2, 3)
    want = J + sum(alone) / 3
    assert np.allclose(r(J), want, atol=1e-5)
    r.reset()
    assert np.allclose(np.concatenate([r(J[:1]), r(J[1:5]), r(J[5:])]), want, atol=1e-5)


def test_a_joined_file_with_a_stray_member_is_refused(tmp_path):
    """A member numbered out of turn (m2_ without m1_) or a stray part of one is refused, not dropped."""
    rng = np.random.default_rng(11)
    base = {f"{k}{i}": a for i, wb in enumerate(layers_of()) for k, a in zip("wb", wb)}
    m2 = {f"m2_{k}{i}": a for i, wb in enumerate(temporal_layers(rng, (1,))) for k, a in zip("wb", wb)}
    np.savez(tmp_path / "a.npz", **base, **m2, m2_window=np.array([1]), skr=np.array("x"))
    with pytest.raises(ValueError, match="m2_b0.*belong to no source refiner MLP"):
        SourceRefiner(tmp_path / "a.npz")
    np.savez(tmp_path / "b.npz", **base, m1_window=np.array([1]), skr=np.array("x"))
    with pytest.raises(ValueError, match="m1_window belong to no"):
        SourceRefiner(tmp_path / "b.npz")
