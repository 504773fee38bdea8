"""The head's turn read from the scan (nets.runtime.head), against hand-checkable cases, and in the runtime."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from nets.core import quat
from nets.core.kinematics import forward_kinematics
from nets.core.skeleton import PARENTS
from nets.runtime import Retargeter
from nets.runtime.head import FACING, HEAD, NECK, HeadTwist, head_axis

ROOT = Path(__file__).resolve().parents[1]


def head_cloud(yaw: float, n: int = 400, seed: int = 0):
    """Points on an upright head 0.20 m front to back and 0.15 m ear to ear, facing yaw radians from -Y (turned
    about +Z), with the neck 0.1 m below its centre: (points (n, 3), joints (22, 3) with only the neck, the head
    and the shoulders set)."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    local = u * [0.075, 0.10, 0.11]                 # x: ear to ear, y: front to back, z: up
    c, s = np.cos(yaw), np.sin(yaw)
    turn = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    joints = np.zeros((22, 3))
    joints[HEAD], joints[NECK] = [0.3, -0.2, 1.6], [0.3, -0.2, 1.5]
    joints[16], joints[17] = [0.48, -0.2, 1.45], [0.12, -0.2, 1.45]     # shoulders 0.36 m apart
    return local @ turn.T + joints[HEAD] + rng.normal(0, 0.003, (n, 3)), joints


@pytest.mark.parametrize("yaw", [0.0, 0.5, -1.2, 2.8])
def test_head_axis_finds_the_front_back_axis(yaw):
    points, joints = head_cloud(yaw, n=2000)
    axis, up = head_axis(points, joints)
    front = np.array([np.sin(yaw), -np.cos(yaw), 0.0])            # FACING turned by yaw about +Z
    assert np.allclose(up, [0, 0, 1])
    assert abs(axis @ up) < 1e-9
    assert np.degrees(np.arccos(min(1.0, abs(axis @ front)))) < 3


def test_head_axis_reads_a_childs_large_head():
    """A head as large as the adult's on a neck a third as long (the neck-to-head bone 0.035 m, shoulders
    0.24 m apart): the whole head is still read (a sphere of neck-to-head lengths would hold its bottom only)."""
    points, joints = head_cloud(0.7, n=2000)
    joints[NECK] = joints[HEAD] - [0, 0, 0.035]
    joints[16], joints[17] = joints[NECK] + [0.12, 0, -0.03], joints[NECK] - [0.12, 0, 0.03]
    axis, up = head_axis(points, joints)
    front = np.array([np.sin(0.7), -np.cos(0.7), 0.0])
    assert np.degrees(np.arccos(min(1.0, abs(axis @ front)))) < 3


def test_head_axis_needs_enough_points():
    points, joints = head_cloud(0.3, n=10)
    axis, up = head_axis(points, joints)
    assert axis is None and np.allclose(up, [0, 0, 1])
    far, _ = head_cloud(0.3)
    assert head_axis(far + [2.0, 0, 0], joints)[0] is None          # none near the head


def upright(T: int):
    """Identity rotations of T frames on a rest skeleton with the neck-to-head bone straight up."""
    rest = np.zeros((22, 3))
    for j, p in enumerate(PARENTS):
        if p >= 0:
            rest[j] = rest[p] + [0.05 * ((j % 3) - 1), 0, 0.1]
    rest[HEAD] = rest[NECK] + [0, 0, 0.1]
    q = quat.identity(T, 22, dtype=np.float64)
    J, G = forward_kinematics(q, np.zeros((T, 3)), rest)
    return q, J, G, rest


def test_twist_turns_the_head_to_the_scan_and_nothing_else():
    """SMRM's head facing -Y, the scan's 30 degrees about the bone: with weight 1 the head comes out facing the
    scan's way (either sign of the axis), every other joint's rotation as it was, and its FK joints unchanged."""
    q, J, G, rest = upright(3)
    yaw = np.radians(30)
    axis = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    q2, G2 = HeadTwist(1.0).apply(q, G, [(axis, up), (-axis, up), (None, up)])
    for t in range(3):       # the third frame has no reading: the running angle stands
        assert np.allclose(G2[t, HEAD] @ FACING, axis, atol=1e-9)
    others = [j for j in range(22) if j != HEAD]
    assert np.array_equal(q2[:, others], q[:, others]) and np.array_equal(G2[:, others], G[:, others])
    J2, G3 = forward_kinematics(q2, np.zeros((3, 3)), rest)
    assert np.allclose(J2, J) and np.allclose(G3, G2, atol=1e-9)      # q and G agree, the joints have not moved


def test_twist_keeps_the_quaternions_sign():
    """A head quaternion given with w < 0 (the same rotation as -q) comes back turned with w < 0 too: the
    sign continuous with the frames around it, for the keyframes' interpolation."""
    q, J, G, rest = upright(2)
    q[:, HEAD] = -quat.yaw(np.array([0.2, 0.3]))
    J, G = forward_kinematics(q, np.zeros((2, 3)), rest)
    up = np.array([0.0, 0.0, 1.0])
    q2, _ = HeadTwist(1.0).apply(q, G, [(np.array([1.0, 0.0, 0.0]), up)] * 2)
    assert (q2[:, HEAD, 0] < 0).all() and not np.allclose(q2[:, HEAD], q[:, HEAD])


def test_twist_is_a_running_average_of_the_angle():
    """Weight 0.5: readings of 40 degrees after a first of 0 give 20, then 30 degrees (each frame's angle halfway
    to the reading), measured from SMRM's facing of that frame."""
    q, J, G, rest = upright(3)
    up = np.array([0.0, 0.0, 1.0])
    at = lambda deg: (np.array([np.sin(np.radians(deg)), -np.cos(np.radians(deg)), 0.0]), up)
    _, G2 = HeadTwist(0.5).apply(q, G, [at(0), at(40), at(40)])
    got = [np.degrees(np.arctan2(f[0], -f[1])) for f in G2[:, HEAD] @ FACING]
    assert np.allclose(got, [0, 20, 30], atol=1e-6)


def test_twist_refuses_readings_of_other_frames():
    q, J, G, rest = upright(3)
    with pytest.raises(ValueError, match="readings"):
        HeadTwist(0.5).apply(q, G, [(None, np.array([0.0, 0, 1]))] * 2)


def test_head_turn_error_measures_the_turn_about_the_bone():
    """The evaluation's row: 0 for the same rotations, the angle for a head turned about its bone, and about
    none for a head tipped forward (a nod is not a turn)."""
    from nets.evaluation.evaluate import head_turn_error
    q, J, G, rest = upright(4)
    turned = q.copy()
    turned[:, HEAD] = quat.yaw(np.radians(np.array([10.0, 20.0, 30.0, 40.0])))
    assert head_turn_error(q, q, J) == 0
    assert abs(head_turn_error(turned, q, J) - 25.0) < 1e-4
    nod = q.copy()
    nod[:, HEAD] = quat.from_matrix(np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]]))[None]
    assert head_turn_error(nod, q, J) < 1e-4


def test_twist_weight_is_checked():
    for bad in (0, -0.1, 1.5):
        with pytest.raises(ValueError, match="head_twist"):
            HeadTwist(bad)


@pytest.fixture(scope="module")
def demo():
    from nets.core.inputs import load_points_file, load_source
    V, F = load_points_file(ROOT / "nets" / "data" / "demo" / "target.ply")
    return V, F, load_source(ROOT / "nets" / "data" / "demo" / "source")[:16]


def folder_with(tmp_path, **settings):
    weights = tmp_path / "w"
    if not weights.exists():
        shutil.copytree(ROOT / "nets" / "weights" / "compact", weights, ignore=shutil.ignore_patterns("candidates", "*.csv"))
    base = {k: v for k, v in json.loads((ROOT / "nets" / "weights" / "compact" / "runtime.json").read_text()).items()
            if k != "head_twist"}
    (weights / "runtime.json").write_text(json.dumps({**base, **settings}))
    return weights


def test_the_runtime_reads_head_twist(tmp_path, demo):
    V, F, _ = demo
    assert Retargeter(V, F, folder_with(tmp_path)).head is None
    assert Retargeter(V, F, folder_with(tmp_path, head_twist=None)).head is None
    assert Retargeter(V, F, folder_with(tmp_path, head_twist=0.25)).head.alpha == 0.25
    for bad in (0, 1.5, -1):
        with pytest.raises(ValueError, match="head_twist"):
            Retargeter(V, F, folder_with(tmp_path, head_twist=bad))


def test_the_runtime_turns_only_the_head(tmp_path, demo):
    """On the demo: the joints, the root and every rotation but the head's come out as without head_twist; of
    the vertices, only those the head weighs on move; a frame at a time equals the whole sequence."""
    V, F, scans = demo
    off = Retargeter(V, F, folder_with(tmp_path)).run(scans)
    r = Retargeter(V, F, folder_with(tmp_path, head_twist=0.5))
    on = r.run(scans)
    others = [j for j in range(22) if j != HEAD]
    for k in ("joints", "root", "source_joints"):
        assert np.array_equal(on[k], off[k]), k
    assert np.array_equal(on["rotations"][:, others], off["rotations"][:, others])
    turned = np.degrees(quat.angle_between(on["rotations"][:, HEAD], off["rotations"][:, HEAD]))
    assert turned.max() > 0.1                                    # the head did turn
    moved = np.abs(on["vertices"] - off["vertices"]).max((0, 2)) > 1e-6
    assert moved.any() and (r.weights[moved, HEAD] > 0).all()
    r.reset()
    steps = [r.step(s) for s in scans] + [r.finish()]
    stepped = np.concatenate([s["rotations"] for s in steps])
    assert np.allclose(stepped, on["rotations"], atol=1e-5)
