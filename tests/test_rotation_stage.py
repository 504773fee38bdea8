"""The evaluation's replay of the runtime's rotation stage (``nets.evaluation.evaluate.rotation_stage``), used by
the error budget's rows of SMRM as the runtime passes its rotations on: hand-checkable cases."""
from types import SimpleNamespace

import numpy as np
import pytest

from nets.core import quat
from nets.core.kinematics import forward_kinematics
from nets.core.skeleton import PARENTS
from nets.evaluation.evaluate import rotation_stage
from nets.runtime import Retargeter


def stage(lag, after, width=1.5, rotation_width=None, degree=1):
    """The settings rotation_stage reads, with the runtime's own :meth:`Retargeter.settled`."""
    r = SimpleNamespace(rotation_lag=lag, rotation_width=rotation_width, rotation_degree=degree, swing_after=after,
                        swing_after_width=width)
    r.settled = lambda q, joints, rest: Retargeter.settled(r, q, joints, rest)
    return r


def skeleton():
    """A rest skeleton with every bone of non-zero length; the left forearm (elbow 18 -> wrist 20) along +x."""
    rng = np.random.default_rng(0)
    rest = np.zeros((22, 3))
    for j, p in enumerate(PARENTS):
        if p >= 0:
            rest[j] = rest[p] + rng.normal(0, 0.1, 3) + [0, 0, 0.05]
    rest[20] = rest[18] + [0.25, 0, 0]
    return rest


def test_nothing_to_do_returns_the_rotations():
    q = quat.normalize(np.random.default_rng(1).normal(size=(7, 22, 4))).astype(np.float32)
    assert np.array_equal(rotation_stage(stage(0, 0.0), q, np.zeros((7, 22, 3)), skeleton()), q)


def test_smoother_follows_a_steady_turn_whatever_the_signs():
    """Every joint turning steadily about z (3 degrees a frame), each frame's sign flipped on every other frame
    (q and -q are one rotation): through the rotation smoother (a local linear fit) the turn comes back
    within a tenth of a degree on every frame (float32), instead of q being averaged with -q of its neighbours."""
    angles = np.radians(3.0) * np.arange(12)
    truth = np.repeat(quat.yaw(angles)[:, None], 22, 1).astype(np.float32)
    q = truth.copy()
    q[1::2] *= -1
    out = rotation_stage(stage(3, 0.0), q, np.zeros((12, 22, 3)), skeleton())
    assert np.degrees(quat.angle_between(out, truth)).max() < 0.1
    assert np.allclose(np.linalg.norm(out, axis=-1), 1, atol=1e-6)      # unit quaternions, not averages of them


def test_the_rotation_width_is_the_smoothers():
    """A turn that speeds up (the angle grows as t^2, which a local linear fit cannot follow exactly): the
    rotation smoother's width (runtime.json's rotation_width) changes the result, None being LagSmoother's
    default for the lag, lag / 2 + 1 / 2 frames."""
    from nets.core.filters import LagSmoother
    angles = np.radians(0.5) * np.arange(12) ** 2
    q = np.repeat(quat.yaw(angles)[:, None], 22, 1).astype(np.float32)
    none, two, one = (rotation_stage(stage(3, 0.0, rotation_width=w), q, np.zeros((12, 22, 3)), skeleton())
                      for w in (None, 2.0, 1.0))
    assert np.array_equal(none, two)                                    # the default for lag 3 is 2 frames
    assert np.degrees(quat.angle_between(one, two)).max() > 0.5
    by_hand = quat.normalize(LagSmoother(3, degree=1, width=1.0).run(q))
    assert np.allclose(one, by_hand, atol=1e-6)


def test_the_rotation_degree_is_the_smoothers():
    """A turn that speeds up (the angle 0.5 t^2 degrees at frame t, small enough for the quaternion's parts to be
    nearly quadratic in t): runtime.json's rotation_degree 2 (a local quadratic fit) follows it on the inner
    frames (under 0.01 degrees) where degree 1 (a local linear fit) lags by more than ten times that; each is
    LagSmoother's fit of that degree."""
    from nets.core.filters import LagSmoother
    angles = np.radians(0.5) * np.arange(12) ** 2
    q = np.repeat(quat.yaw(angles)[:, None], 22, 1).astype(np.float32)
    one, two = (rotation_stage(stage(3, 0.0, rotation_width=1.5, degree=d), q, np.zeros((12, 22, 3)), skeleton())
                for d in (1, 2))
    inner = slice(3, 9)
    err1, err2 = (np.degrees(quat.angle_between(x, q))[inner].max() for x in (one, two))
    assert err2 < 0.01 and err1 > 10 * err2
    assert np.allclose(two, quat.normalize(LagSmoother(3, degree=2, width=1.5).run(q)), atol=1e-6)


def test_the_runtime_reads_the_rotation_degree(tmp_path):
    """runtime.json's rotation_degree sets the runtime's rotation smoother (1 when absent); anything but 1 or 2 is
    refused with the file named."""
    import json
    import shutil
    from pathlib import Path

    from nets.core.inputs import load_points_file
    root = Path(__file__).resolve().parents[1]
    weights = tmp_path / "w"
    shutil.copytree(root / "nets" / "weights" / "compact", weights, ignore=shutil.ignore_patterns("candidates", "*.csv"))
    settings = {k: v for k, v in json.loads((weights / "runtime.json").read_text()).items() if k != "rotation_degree"}
    V, F = load_points_file(root / "nets" / "data" / "demo" / "target.ply")
    for value, want in ((None, 1), (2, 2), (1, 1)):
        (weights / "runtime.json").write_text(json.dumps(settings if value is None else {**settings, "rotation_degree": value}))
        r = Retargeter(V, F, weights)
        assert r.rotation_degree == r.rotation_smoother.degree == want
    for bad in (3, 0, 1.5, None):
        (weights / "runtime.json").write_text(json.dumps({**settings, "rotation_degree": bad}))
        with pytest.raises(ValueError, match="rotation_degree"):
            Retargeter(V, F, weights)


def test_swing_after_turns_its_fraction_of_the_way_to_the_joints():
    """The source's left elbow bent 60 degrees about z (the forearm along +x, so the smallest swing is that
    turn): from identity rotations, swing_after 1 puts the bones on the joints and 0.5 turns the elbow 30
    degrees, the other joints staying as they were."""
    rest = skeleton()
    bent = quat.identity(1, 22, dtype=np.float64)
    bent[0, 18] = quat.yaw(np.pi / 3)
    src, _ = forward_kinematics(bent, rest[None, 0], rest)
    src = np.repeat(src, 5, 0)
    q = quat.identity(5, 22)
    full = rotation_stage(stage(0, 1.0), q, src, rest)
    joints, _ = forward_kinematics(full, np.repeat(rest[None, 0], 5, 0).astype(np.float32), rest.astype(np.float32))
    assert np.allclose(joints, src, atol=1e-5)
    half = rotation_stage(stage(0, 0.5), q, src, rest)
    angles = quat.angle_between(half, q)
    assert np.allclose(angles[:, 18], np.pi / 6, atol=1e-5)
    assert np.allclose(np.delete(angles, 18, axis=1), 0, atol=1e-5)


@pytest.mark.parametrize("lag", [0, 3, 5])
def test_replays_the_runtime_on_the_demo(tmp_path, lag):
    """On the bundled demo with the shipped weights and settings, but rotation_width 2.5 (unlike
    swing_after_width, so that a swap of the two shows) and the rotation lag given: SMRM's rotations and the
    source joints the runtime handed on, recorded as it ran, replayed through rotation_stage, give the
    rotations it output (to float32 precision: the same computation)."""
    import json
    import shutil
    from pathlib import Path

    from nets.core.inputs import load_points_file, load_source
    root = Path(__file__).resolve().parents[1]
    demo, weights = root / "nets" / "data" / "demo", tmp_path / "w"
    shutil.copytree(root / "nets" / "weights" / "compact", weights, ignore=shutil.ignore_patterns("candidates"))
    settings = json.loads((weights / "runtime.json").read_text())
    # (the head's turn from the scan, head_twist, comes after this stage and is not replayed: tests/test_head.py)
    (weights / "runtime.json").write_text(json.dumps({**settings, "rotation_width": 2.5, "head_twist": None}))
    V, F = load_points_file(demo / "target.ply")
    r = Retargeter(V, F, weights, rotation_lag=lag)
    assert r.swing_after and r.rotation_width == 2.5 != r.swing_after_width and r.rotation_lag == lag
    assert lag == 0 or r.rotation_smoother.width == 2.5
    qs, raws = [], []
    corrected, refined = r.corrected, r._point_refined
    r.corrected = lambda q, src: qs.append(corrected(q, src)) or qs[-1]
    r._point_refined = lambda j: raws.append(refined(j)) or raws[-1]
    out = r.run(load_source(demo / "source"), vertices=False)
    q, raw = np.concatenate(qs), np.concatenate(raws)
    assert len(q) == len(out["rotations"]) == 40 and np.array_equal(raw, out["source_joints"])
    assert np.allclose(rotation_stage(r, q, raw, r.rest_joints), out["rotations"], atol=1e-6)
    # and the replay is not the rotations unchanged: the smoother and the swing moved them
    assert np.degrees(quat.angle_between(q, out["rotations"])).mean() > 0.5


def test_smoothing_floor_keeps_steady_motion_and_takes_off_frame_to_frame_shake():
    """The budget's row of the truth through the runtime's two smoothers: joints moving at constant velocity
    come back unchanged (Acc error 0), while a shake that flips sign every frame (+-1 mm, acceleration 4 mm a
    frame^2) is taken off almost whole, so its Acc error is about the shake's own acceleration."""
    from nets.evaluation.evaluate import smoothed_as_the_runtime
    from nets.evaluation.metrics import acc_error
    r = SimpleNamespace(latency=5, latency_width=2.0, rotation_lag=3, rotation_width=1.5, rotation_degree=1)
    t = np.arange(60, dtype=np.float32)[:, None, None]
    steady = np.broadcast_to(np.float32([0.02, -0.01, 0.005]) * t + np.linspace(0, 1, 66).reshape(1, 22, 3),
                             (60, 22, 3)).astype(np.float32)
    assert acc_error(smoothed_as_the_runtime(r, steady), steady) < 1e-5
    shake = steady + (0.001 * (-1.0) ** t).astype(np.float32) * np.float32([0, 0, 1])
    own = acc_error(steady, shake)                       # the shake's own acceleration: 4 mm a frame^2
    assert abs(own - 0.004) < 1e-5
    assert 0.9 * own < acc_error(smoothed_as_the_runtime(r, shake), shake) < 1.05 * own
    # with no latency and no rotation lag nothing is smoothed
    r0 = SimpleNamespace(latency=0, latency_width=2.0, rotation_lag=0, rotation_width=1.5, rotation_degree=1)
    assert np.allclose(smoothed_as_the_runtime(r0, shake), shake)
