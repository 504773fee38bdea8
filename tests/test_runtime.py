"""The numpy runtime (what the extension ships) against the torch models (the training reference).

Each numpy network (nets.runtime.networks) equals its torch model (nets.models) on randomly perturbed
weights written by nets.training.train.save_weights; the numpy core (quaternions, FK/LBS, analytic
rotations, canonical frame) equals its torch twin and passes hand-checked cases; the Retargeter's
stepping equals its whole-sequence call and the command's file; and on the bundled demo with the
shipped weights the numpy runtime equals the torch models built from the same files.
"""
import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from nets.core import kinematics as K
from nets.core import quat
from nets.core.config import SKINConfig, SKRConfig, SMRMConfig, from_dict
from nets.core.ik import analytic_rotations
from nets.core.skeleton import BONE_GROUPS, BONES, PARENTS
from nets.models import ik as tik
from nets.models import kinematics as tK
from nets.models import rotations as rot
from nets.models.skin import SKIN, prune_weights as prune_torch
from nets.models.skr import SKR
from nets.models.smrm import SMRM
from nets.runtime import networks
from nets.runtime.weights import load, read_safetensors

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "nets" / "data" / "demo"
SHIPPED = ROOT / "nets" / "weights" / "compact"
TOL = 1e-4
# the command against Retargeter.run in this process: float32 rounding only. On some CPUs the last bit of SKR's
# products depends on how frames are grouped through BLAS (a batch of 8 frames against 1: 6e-8 m apart on an
# AMD EPYC), and SMRM's GRU carries that into the rotations (up to 8e-6 seen there); a real difference is far larger
FLOAT32_ROUNDING = 2e-5
SPEC7 = {"vertices", "joints", "rotations", "root", "rest_joints", "weights", "source_joints", "fps"}
PER_FRAME = ("joints", "rotations", "root", "vertices", "source_joints")


@pytest.fixture(scope="module")
def weights(random_weights):
    return random_weights


def assert_close(a, b, tol=TOL, what=""):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    err = np.abs(a - b).max()
    assert err < tol, f"{what}: max difference {err:.3g}"


def same_rotation(a, b, tol=TOL, what=""):
    """Quaternions equal up to the sign of each."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    err = np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1)).max()
    assert err < tol, f"{what}: max difference {err:.3g} (up to sign)"


# ---------------------------------------------------------------- weights files

def test_reader_matches_safetensors(weights):
    from safetensors.torch import load_file
    folder, _ = weights
    t, meta = read_safetensors(folder / "skr.safetensors")
    ref = load_file(str(folder / "skr.safetensors"))
    assert set(t) == set(ref) and all(np.array_equal(t[k], ref[k].numpy()) for k in t)
    assert json.loads(meta["config"])["head"] == "votes" and meta["preset"] == "compact"


def test_reader_refuses_garbage_and_unused_weights(tmp_path, weights):
    import pickle
    f = tmp_path / "x.safetensors"
    f.write_bytes(pickle.dumps({"a": 1}))
    with pytest.raises(Exception):
        read_safetensors(f)
    with pytest.raises(FileNotFoundError):
        read_safetensors(tmp_path / "missing.safetensors")
    # a weight the numpy network does not read means the two implementations drifted apart
    folder, models = weights
    sd = {**models["skin"].state_dict(), "extra.weight": torch.zeros(3)}
    from safetensors.torch import save_file
    save_file(sd, str(tmp_path / "skin.safetensors"), metadata={"config": json.dumps(dataclasses.asdict(SKINConfig()))})
    with pytest.raises(ValueError, match="not used"):
        networks.SKIN(*load(tmp_path, "skin"))


# ---------------------------------------------------------------- the three networks

@pytest.mark.parametrize("name", ["skr", "skr_global"])
def test_skr_parity(weights, name):
    folder, models = weights
    net = networks.SKR(*load(folder, name))
    assert net.head == ("global" if name == "skr_global" else "votes")
    g = np.random.default_rng(0)
    for n in (700, 1024):
        pts = (g.normal(size=(3, n, 3)) * [0.3, 0.15, 0.5] + [0.2, -0.4, 0.9]).astype(np.float32)
        with torch.no_grad():
            ref = models[name](torch.from_numpy(pts)).numpy()
        assert_close(net(pts), ref, what=f"{name} {n} points")


def test_skr_reads_a_large_batch_in_parts_as_cloud_by_cloud(weights):
    """A batch of more than SUB_POINTS points goes through SKR a few clouds at a time (its features then stay
    in the CPU cache): the readings are each cloud's own, turned half a turn (flip) and in a given frame too."""
    folder, _ = weights
    net = networks.SKR(*load(folder, "skr"))
    g = np.random.default_rng(2)
    n = 300
    B = 3 * (networks.SUB_POINTS // n) + 2            # three full parts and a short one
    pts = (g.normal(size=(B, n, 3)) * [0.3, 0.15, 0.5] + [0.2, -0.4, 0.9]).astype(np.float32)
    pts[::2] *= 0.6                                      # clouds of two sizes: no part can stand for another
    frame = net.canonical_frame(pts)
    parts = []
    read = net._read
    net._read = lambda P, flip, fr: parts.append(len(P)) or read(P, flip, fr)
    for flip in (False, True):
        one = np.concatenate([net(pts[i:i + 1], flip=flip) for i in range(B)])
        parts.clear()
        assert_close(net(pts, flip=flip), one, what=f"flip {flip}")
        assert parts == [networks.SUB_POINTS // n] * 3 + [2]           # in parts, not in one pass
        assert_close(net(pts, flip=flip, frame=frame), one, what=f"flip {flip}, frame given")
    assert not np.allclose(net(pts[:1]), net(pts[1:2]), atol=1e-3)


def test_smrm_parity_with_state(weights):
    folder, models = weights
    net = networks.SMRM(*load(folder, "smrm"))
    g = np.random.default_rng(1)
    J = (g.normal(size=(2, 9, 22, 3)) * 0.3 + [0, 0, 0.9]).astype(np.float32)
    R = (g.normal(size=(2, 22, 3)) * 0.3).astype(np.float32)
    R[:, 0, 2] = 0.9
    h = np.array([0.8, 1.1], np.float32)
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a))
    with torch.no_grad():
        # two calls, the second carrying the state of the first: 5 frames then 4
        q1t, v1t, st = models["smrm"](t(J[:, :5]), t(J[:, 0]), t(h), t(R))
        q2t, v2t, _ = models["smrm"](t(J[:, 5:]), t(J[:, 4]), t(h), t(R), st)
    q1, v1, sn = net(J[:, :5], J[:, 0], h, R)
    q2, v2, _ = net(J[:, 5:], J[:, 4], h, R, sn)
    for a, b, what in ((q1, q1t, "q"), (v1, v1t, "root velocity"), (q2, q2t, "q after state"),
                       (v2, v2t, "root velocity after state")):
        assert_close(a, b.numpy(), what=what)
    assert_close(sn[0], st[0].numpy(), what="encoder state")
    assert_close(sn[1], st[1].numpy(), what="decoder state")
    # the features SMRM reads, numpy twin == torch
    from nets.models.smrm import source_features
    fn, qan = networks.source_features(J, J[:, 0], h, R)
    ft, qat = source_features(t(J), t(J[:, 0]), t(h), t(R))
    assert_close(fn, ft.numpy(), what="source features")
    # one numpy call with a source height per frame (the runtime's running estimate) == torch frame by frame
    hs = (h[:, None] * np.linspace(0.9, 1.1, 9)[None]).astype(np.float32)
    qn, vn, _ = net(J, J[:, 0], hs, R)
    st, prev, qs, vs = None, J[:, 0], [], []
    with torch.no_grad():
        for i in range(9):
            q, v, st = models["smrm"](t(J[:, i:i + 1]), t(prev), t(hs[:, i]), t(R), st)
            prev = J[:, i]
            qs.append(q.numpy())
            vs.append(v.numpy())
    assert_close(qn, np.concatenate(qs, 1), what="q, per-frame heights")
    assert_close(vn, np.concatenate(vs, 1), what="root velocity, per-frame heights")


def test_skin_parity(weights):
    folder, models = weights
    net = networks.SKIN(*load(folder, "skin"))
    g = np.random.default_rng(2)
    pts = (g.normal(size=(2, 500, 3)) * 0.4 + [0, 0, 0.9]).astype(np.float32)
    R = (g.normal(size=(2, 22, 3)) * 0.3 + [0, 0, 0.9]).astype(np.float32)
    with torch.no_grad():
        ref = models["skin"](torch.from_numpy(pts), torch.from_numpy(R)).numpy()
    w = net(pts, R)
    assert_close(w, ref, what="weights")
    assert_close(networks.prune_weights(ref[0]), prune_torch(torch.from_numpy(ref[0])).numpy(), 1e-6, "pruned")


# ---------------------------------------------------------------- numpy core == torch, and by hand

def test_quat_round_trips_and_hand_checked_turns():
    g = np.random.default_rng(3)
    q = quat.canonical(quat.normalize(g.normal(size=(200, 4))))
    M = quat.to_matrix(q)
    assert np.allclose(M @ np.swapaxes(M, -1, -2), np.eye(3), atol=1e-12) and np.allclose(np.linalg.det(M), 1)
    assert np.allclose(quat.from_matrix(M), q, atol=1e-6)
    v = g.normal(size=(200, 3))
    assert np.allclose(quat.apply(q, v), (M @ v[..., None])[..., 0], atol=1e-12)
    a = quat.normalize(g.normal(size=(200, 4)))
    assert np.allclose(quat.apply(quat.multiply(a, q), v), quat.apply(a, quat.apply(q, v)), atol=1e-12)  # q first
    assert np.allclose(quat.apply(quat.conjugate(q), quat.apply(q, v)), v, atol=1e-12)
    # a quarter turn about +Z: (cos 45, 0, 0, sin 45) in wxyz, takes +X to +Y and +Y to -X
    qz = quat.yaw(np.pi / 2)
    assert np.allclose(qz, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)])
    assert np.allclose(quat.apply(qz, np.array([[1.0, 0, 0], [0, 1.0, 0]])), [[0, 1, 0], [-1, 0, 0]], atol=1e-12)
    assert np.allclose(quat.to_matrix(qz), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    assert quat.angle_between(qz, quat.identity()) == pytest.approx(np.pi / 2)
    assert np.allclose(quat.from_matrix([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), [np.sqrt(0.5), np.sqrt(0.5), 0, 0])
    # a half turn (w = 0) survives the round trip
    half = np.array([0.0, 0.0, 1.0, 0.0])
    assert np.allclose(np.abs(quat.from_matrix(quat.to_matrix(half))), half, atol=1e-7)
    # between: u onto v, the smallest turn; the same direction: identity; antiparallel: a half turn
    u = np.array([[1.0, 0, 0], [0, 0, 2.0], [1.0, 0, 0], [0, 0, 1.0]])
    w = np.array([[0, 3.0, 0], [0, 0, 1.0], [-1.0, 0, 0], [0.6, 0, 0.8]])
    b = quat.between(u, w)
    assert np.allclose(quat.apply(b, u / np.linalg.norm(u, axis=1, keepdims=True)),
                       w / np.linalg.norm(w, axis=1, keepdims=True), atol=1e-12)
    assert np.allclose(b[0], qz) and np.allclose(b[1], quat.identity())
    assert quat.angle_between(b[2], quat.identity()) == pytest.approx(np.pi)
    assert quat.angle_between(b[3], quat.identity()) == pytest.approx(np.arccos(0.8))
    assert np.allclose(quat.canonical(-q), q)
    # from_matrix keeps any leading shape, an empty batch included, and picks each of Shepperd's four pivots:
    # the identity (w), and the half turns about X, Y and Z (x, y, z)
    pivots = np.stack([np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])])
    assert np.allclose(quat.from_matrix(pivots), np.eye(4))
    assert quat.from_matrix(M.reshape(10, 20, 3, 3)).shape == (10, 20, 4)
    assert np.allclose(quat.from_matrix(M.reshape(10, 20, 3, 3)), q.reshape(10, 20, 4), atol=1e-6)
    assert quat.from_matrix(np.zeros((0, 22, 3, 3))).shape == (0, 22, 4)


def test_kabsch_hand_cases():
    """The rotation that best takes directions a onto b: exact for b = R a; for b a mirror image of a (no
    rotation does it) still a rotation, det +1, not the reflection; batched over leading axes."""
    from nets.core.ik import kabsch
    a = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    Rz = quat.to_matrix(quat.yaw(0.7))
    assert np.allclose(kabsch(a, a @ Rz.T), Rz, atol=1e-12)
    M = kabsch(a, a * [1.0, 1.0, -1.0])              # z mirrored
    assert np.isclose(np.linalg.det(M), 1.0) and np.allclose(M @ M.T, np.eye(3), atol=1e-12)
    g = np.random.default_rng(5)
    R = quat.to_matrix(quat.normalize(g.normal(size=(4, 2, 4))))
    pts = g.normal(size=(4, 2, 3, 3))
    assert np.allclose(kabsch(pts, pts @ np.swapaxes(R, -1, -2)), R, atol=1e-9)


def test_quat_equals_torch_rotations():
    g = np.random.default_rng(4)
    a, b = quat.normalize(g.normal(size=(2, 50, 4)))
    v = g.normal(size=(50, 3))
    t = torch.from_numpy
    assert np.allclose(quat.multiply(a, b), rot.multiply(t(a), t(b)).numpy(), atol=1e-12)
    assert np.allclose(quat.apply(a, v), rot.apply(t(a), t(v)).numpy(), atol=1e-12)
    assert np.allclose(quat.to_matrix(a), rot.to_matrix(t(a)).numpy(), atol=1e-12)
    M = quat.to_matrix(a)
    assert np.allclose(quat.from_matrix(M), rot.from_matrix(t(M)).numpy(), atol=1e-6)
    assert np.allclose(quat.between(v, v[::-1]), rot.between(t(v), t(v[::-1].copy())).numpy(), atol=1e-12)
    assert np.allclose(quat.yaw(v[:, 0]), tik.yaw_quat(t(v[:, 0])).numpy(), atol=1e-12)


@pytest.mark.parametrize("kind", ["whole", "band"])
def test_canonical_frame_equals_torch_and_inverts(kind):
    from nets.core.canonical import canonical_frame, from_canonical, to_canonical
    from nets.models import skr as tskr
    g = np.random.default_rng(5)
    pts = (g.normal(size=(4, 300, 3)) * [0.4, 0.2, 0.5] + [1, 2, 0.9]).astype(np.float32)
    fn = canonical_frame(pts, kind)
    ft = tskr.canonical_frame(torch.from_numpy(pts), kind)
    for a, b in zip(fn, ft):
        assert_close(a, b.numpy(), 1e-5, "frame")
    x = to_canonical(pts, *fn)
    assert_close(x, tskr.to_canonical(torch.from_numpy(pts), *ft).numpy(), 1e-5, "canonical cloud")
    assert_close(from_canonical(x, *fn), pts, 1e-5, "back")
    assert np.allclose(x.mean(1), 0, atol=1e-5) and np.allclose((x ** 2).sum(-1).mean(1), 1, atol=1e-4)
    if kind == "whole":
        assert np.allclose((x[..., 0] * x[..., 1]).mean(1), 0, atol=1e-5)      # principal axes on X and Y


@pytest.mark.parametrize("kind", ["whole", "band"])
def test_mirrored_frame_equals_the_mirror_images_frame(kind):
    """The frame of a cloud's mirror image (x -> 2 c_x - x about its centroid) derived from the cloud's own
    (nets.core.canonical.mirrored_frame) equals the one computed from the mirrored points, on random
    clouds of both signs of the heading; and it is not the cloud's own frame."""
    from nets.core.canonical import canonical_frame, mirrored_frame
    from nets.runtime.retargeter import _mirror
    g = np.random.default_rng(11)
    pts = (g.normal(size=(64, 300, 3)) * [0.4, 0.2, 0.5] + [1, 2, 0.9]).astype(np.float32)
    pts[..., :2] += g.normal(size=(64, 300, 2)).astype(np.float32) * pts[..., 2:] ** 3 * 0.2  # uneven shapes
    low = pts[32:, :, 2] < np.quantile(pts[32:, :, 2], 0.2, axis=1, keepdims=True)          # half of them: feet
    pts[32:, :, :2] += (low[..., None] * g.normal(size=(32, 1, 2)) * 0.3).astype(np.float32)  # that lean aside
    own = canonical_frame(pts, kind)
    want = canonical_frame(_mirror(pts)[0], kind)
    got = mirrored_frame(*own)
    for a, b in zip(got, want):
        assert_close(a, b, 1e-4, "mirrored frame")
    assert (own[3] * want[3] < 0).mean() > 0.9          # the headings differ (sin changes sign)


def test_band_frame_hand_checked():
    """A cloud whose shoulder band is a bar along Y and whose legs stride along X (longer than the bar):
    the band's axis, not the stride, goes on X; the feet ahead on one side decide the sign."""
    from nets.core.canonical import canonical_frame
    t = np.linspace(-1, 1, 41)
    bar = np.stack([0 * t, 0.2 * t, 0 * t + 1.3], -1)               # shoulders: along Y, at 3/4 of the height
    head = np.stack([0 * t[:5], 0 * t[:5], 1.7 + 0 * t[:5]], -1)
    torso = np.stack([0 * t, 0 * t, 1.0 + 0.3 * t], -1)
    legs = np.stack([0.45 * t, 0 * t, 0.35 - 0.35 * np.abs(t)], -1)  # a stride along X, 0.9 m long
    toes = np.array([[0.15, 0.0, 0.0]] * 30)                          # feet ahead (across the band), on +X
    for cloud, want in ((np.concatenate([bar, head, torso, legs, toes]), 1),
                        (np.concatenate([bar, head, torso, legs, toes * [-1, 1, 1]]), -1)):
        c, s, cos, sin = canonical_frame(cloud[None].astype(np.float32), "band")
        wc, wb = canonical_frame(cloud[None].astype(np.float32), "whole")[2:]
        assert abs(float(wc[0, 0])) > 0.99                            # the whole cloud's axis: the stride, X
        # the band's axis is Y: heading +-90 degrees, and the canonical -Y (across, x = Rz(-a) p) is where
        # the toes are: a = +90 degrees for toes on +X, -90 for toes on -X
        assert abs(float(cos[0, 0])) < 1e-3 and abs(abs(float(sin[0, 0])) - 1) < 1e-3
        assert np.sign(float(sin[0, 0])) == want


def test_fk_lbs_parity_dense_and_sparse():
    g = np.random.default_rng(6)
    q = quat.normalize(g.normal(size=(4, 22, 4))).astype(np.float32)
    root, rest = g.normal(size=(4, 3)).astype(np.float32), g.normal(size=(22, 3)).astype(np.float32)
    V = g.normal(size=(300, 3)).astype(np.float32)
    W = networks.prune_weights(g.random((300, 22)).astype(np.float32) ** 8)     # at most 4 influences
    Jn, Gn = K.forward_kinematics(q, root, rest)
    Jt, Gt = tK.forward_kinematics(torch.from_numpy(q), torch.from_numpy(root), torch.from_numpy(rest))
    assert_close(Jn, Jt.numpy(), what="joints")
    assert_close(Gn, quat.to_matrix(Gt.numpy()), what="global rotations (as matrices)")
    vt = tK.linear_blend_skinning(torch.from_numpy(V), torch.from_numpy(W), Gt, Jt, torch.from_numpy(rest)).numpy()
    assert_close(K.linear_blend_skinning(V, W, Gn, Jn, rest), vt, what="dense LBS")
    assert_close(K.linear_blend_skinning(V, K.sparse_weights(W), Gn, Jn, rest), vt, what="sparse LBS")


def test_analytic_rotations_equal_torch():
    g = np.random.default_rng(7)
    rest = g.normal(size=(3, 22, 3)) * 0.3
    J = g.normal(size=(3, 5, 22, 3)) * 0.3                      # not even a skeleton of rest's bone lengths
    qn = analytic_rotations(J, rest[:, None])
    qt = tik.analytic_rotations(torch.from_numpy(J), torch.from_numpy(rest)[:, None]).numpy()
    assert qn.shape == (3, 5, 22, 4)
    same_rotation(qn, qt, 1e-5, "analytic rotations")
    from nets.core.ik import heading
    assert np.allclose(heading(J), tik.heading(torch.from_numpy(J)).numpy())


def twist_free_pose(rest, g):
    """Random local rotations that joint positions determine: any rotation at a joint with several children
    (pelvis, spine3), a turn about an axis across the bone at a joint with one child, identity at a leaf."""
    q = quat.identity(22, dtype=np.float64)
    for j in range(22):
        kids = [c for c, p in enumerate(PARENTS) if p == j]
        if len(kids) > 1:
            q[j] = quat.normalize(g.normal(size=4))
        elif kids:
            bone = rest[kids[0]] - rest[j]
            axis = np.cross(bone, g.normal(size=3))
            axis /= np.linalg.norm(axis)
            a = g.uniform(-2.5, 2.5)
            q[j] = np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * axis])
    return q


def test_analytic_rotations_recover_the_true_rotations_of_the_template():
    """Joints that are FK of the template skeleton itself give back its local rotations exactly,
    wherever the positions determine them (leaves get identity; a twist about a single bone is not seen)."""
    g = np.random.default_rng(8)
    rest = g.normal(size=(22, 3)) * 0.3
    q = np.stack([twist_free_pose(rest, g) for _ in range(6)])
    root = g.normal(size=(6, 3))
    J, _ = K.forward_kinematics(q, root, rest)
    qa = analytic_rotations(J, rest)
    same_rotation(qa, q, 1e-5, "recovered rotations")
    # any pose (twists included): the analytic rotations put the joints back exactly where they were observed
    q_any = quat.normalize(g.normal(size=(6, 22, 4)))
    J, _ = K.forward_kinematics(q_any, root, rest)
    J2, _ = K.forward_kinematics(analytic_rotations(J, rest).astype(np.float64), J[:, 0], rest)
    assert_close(J2, J, 1e-5, "joints from the analytic rotations")
    # the rest pose itself: identity everywhere
    same_rotation(analytic_rotations(rest + [1, 2, 3], rest), quat.identity(22), 1e-6, "rest")


# ---------------------------------------------------------------- the Retargeter and the command

@pytest.fixture(scope="module")
def demo_inputs():
    from nets.core.inputs import load_points_file, load_source
    V, F = load_points_file(DEMO / "target.ply")
    return V, F, load_source(DEMO / "source")


# (8, 1): the sequence ends before the first choice among the readings is made (latency + 1 frames)
# follow: after the first choice, one (or two) readings a scan turned as the frame before (Retargeter._follow)
# root_lag: the root smoothed over that many of the rotation lag's frames ((2, 3, 2, 2): fewer than the rotation
# lag), and with the contact scale, the floor contact and the swing after the rotation smoother on; with a rotation
# lag, the root's scale from 2 frames ahead (scale_ahead)
@pytest.mark.parametrize("latency,rotation_lag,follow,root_lag", [(0, 0, 0, 0), (3, 0, 0, 0), (2, 2, 0, 2), (0, 1, 0, 0),
                                                                  (8, 1, 0, 1), (0, 0, 1, 0), (2, 1, 2, 1), (8, 1, 1, 0),
                                                                  (2, 3, 2, 2)])
def test_retargeter_step_equals_run(weights, demo_inputs, latency, rotation_lag, follow, root_lag, tmp_path):
    from nets.runtime.retargeter import Retargeter
    folder, _ = weights
    if root_lag or rotation_lag or (latency, rotation_lag) == (3, 0):   # (3, 0): swing_after alone, no rotation lag
        shutil.copytree(folder, tmp_path / "w")
        folder = tmp_path / "w"
        settings = json.loads((folder / "runtime.json").read_text()) if (folder / "runtime.json").exists() else {}
        extra = {"contact_scale": 50, "floor_contact": 0.8} if root_lag else {}
        extra = {**extra, "scale_ahead": 2} if rotation_lag else extra
        (folder / "runtime.json").write_text(json.dumps({**settings, **extra, "swing_after": 0.4}))
    V, F, scans = demo_inputs
    scans = list(scans[:6])
    scans[2] = scans[2][:900]                       # scans of another point count go through SKR apart
    scans[4] = np.concatenate([scans[4], scans[3][:300]])   # more points than SKR takes: subsampled
    r = Retargeter(V, F, folder, latency=latency, rotation_lag=rotation_lag, hypotheses=4, follow=follow,
                   root_lag=root_lag)
    assert r.follow == follow
    st = r.static_outputs()
    assert st["rest_joints"].shape == (22, 3) and st["weights"].shape == (len(V), 22)
    assert np.allclose(st["weights"].sum(-1), 1, atol=1e-5) and ((st["weights"] > 0).sum(-1) <= 4).all()
    whole = r.run(scans)
    assert set(whole) == set(PER_FRAME)
    r.reset()
    steps = [r.step(s) for s in scans]
    # with a delay of L frames (latency + rotation lag) the first L scans give nothing yet, then one frame
    # each; finish gives the last L
    L = latency + rotation_lag
    held = min(L, len(scans))
    assert [len(s["vertices"]) for s in steps] == [0] * held + [1] * (len(scans) - held)
    steps.append(r.finish())
    assert len(steps[-1]["vertices"]) == held and steps[-1]["vertices"].shape[1:] == (len(V), 3)
    assert all(len(s[k]) == len(s["vertices"]) for s in steps for k in PER_FRAME)
    for k in PER_FRAME:
        # SKR reads frames one by one when stepping and together in run: float32 rounding differs (~1e-7),
        # and the random weights' source skeletons have bones under a millimetre, whose directions (rotations)
        # it moves up to ~1e-3 (and the vertices with them)
        assert_close(np.concatenate([s[k] for s in steps]), whole[k], 2e-3 if k in ("rotations", "vertices") else TOL,
                     what=k)
    again = r.run(scans)                            # run resets: the same again
    for k in PER_FRAME:
        assert np.array_equal(again[k], whole[k]), k
    # identity rotations on the target reproduce its rest pose; the result's joints are FK of its rotations
    J, _ = K.forward_kinematics(whole["rotations"], whole["root"], st["rest_joints"])
    assert_close(J, whole["joints"], 1e-5, "FK of the output rotations")


def test_command_writes_what_run_returns(weights, demo_inputs, tmp_path):
    """``python -m nets.retarget`` (SPEC 7): the keys and shapes of the table, equal to Retargeter.run."""
    from nets.runtime.retargeter import Retargeter
    folder, _ = weights
    V, F, scans = demo_inputs
    pts = np.stack(scans[:8])
    np.savez(tmp_path / "src.npz", points=pts)
    out = tmp_path / "sub dir" / "out.npz"
    p = subprocess.run([sys.executable, "-m", "nets.retarget", "--source", str(tmp_path / "src.npz"),
                        "--target", str(DEMO / "target.ply"), "--out", str(out), "--weights", str(folder),
                        "--fps", "24", "--latency", "3", "--rotation-lag", "2", "--scan-points", "700"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    assert list(tmp_path.rglob("*.part")) == []
    with np.load(out, allow_pickle=False) as d:
        res = {k: d[k] for k in d.files}
    assert set(res) == SPEC7
    Fr, Vn = len(pts), len(V)
    shapes = {"vertices": (Fr, Vn, 3), "joints": (Fr, 22, 3), "rotations": (Fr, 22, 4), "root": (Fr, 3),
              "rest_joints": (22, 3), "weights": (Vn, 22), "source_joints": (Fr, 22, 3), "fps": ()}
    assert {k: v.shape for k, v in res.items()} == shapes
    assert all(v.dtype == np.float32 for v in res.values())
    assert float(res["fps"]) == 24.0
    assert np.allclose(np.linalg.norm(res["rotations"], axis=-1), 1, atol=1e-5)
    r = Retargeter(V, F, folder, latency=3, rotation_lag=2, scan_points=700)   # the frames held are written too
    ref = {**r.run(list(pts)), **r.static_outputs()}
    for k in SPEC7 - {"fps"}:    # equal up to float32 rounding (FLOAT32_ROUNDING)
        assert_close(res[k], ref[k], FLOAT32_ROUNDING, k)


# ---------------------------------------------------------------- the shipped weights on the bundled demo

def torch_model(path: Path):
    """The torch model of a weights file, rebuilt from the config stored with it."""
    from safetensors.torch import load_file
    t, meta = read_safetensors(path)
    cfg = json.loads(meta["config"])
    name = path.stem
    if name == "skr":
        cfg.setdefault("head", "global")           # files written before the votes head have the global one
        m = SKR(from_dict(SKRConfig, cfg))
    elif name == "smrm":
        m = SMRM(from_dict(SMRMConfig, cfg))
    else:
        m = SKIN(from_dict(SKINConfig, cfg))
    m.load_state_dict(load_file(str(path)))
    return m.eval()


def test_shipped_weights_numpy_equals_torch_on_the_demo(tmp_path, demo_inputs):
    """The Retargeter (numpy) on the bundled demo with whatever weights are shipped, against the torch models
    loaded from the same files, run through the same steps (SKR, SKIN, SPEC 5 root rule, SMRM online, FK, LBS)."""
    folder = tmp_path / "compact"
    shutil.copytree(SHIPPED, folder)                # a snapshot: the shipped files may be replaced meanwhile
    check_demo_parity(folder, *demo_inputs)


def test_numpy_equals_torch_with_the_height_model(tmp_path, demo_inputs):
    """The same parity with runtime.json's height_model on (a model of the median thigh and shin lengths)."""
    from nets.core.skeleton import BONE_GROUPS
    folder = tmp_path / "compact"
    shutil.copytree(SHIPPED, folder)
    w = np.zeros(2 * len(BONE_GROUPS))
    for c, p in ((4, 1), (7, 4)):                # the thigh and shin groups, at the 50th percentile
        w[len(BONE_GROUPS) + BONE_GROUPS.index((BONES.index((c, p)), BONES.index((c + 1, p + 1))))] = 1.0
    settings = json.loads((folder / "runtime.json").read_text())
    settings["height_model"] = {"quantiles": [85, 50], "weights": w.tolist(), "bias": 0.1}
    settings.pop("height_rule", None)       # the model is the rule, not the shipped "bones" column
    settings.pop("height_bias", None)
    (folder / "runtime.json").write_text(json.dumps(settings))
    check_demo_parity(folder, *demo_inputs)


def check_demo_parity(folder, V, F, scans):
    folder = Path(folder)
    from nets.core.filters import LagSmoother, RootFilter
    from nets.core.inputs import subsample, target_sample
    from nets.core.skeleton import MIRROR
    from nets.runtime import retargeter as rt
    # first the torch models: weights that do not fit the current networks fail here, with torch's message
    skr, smrm, skin = (torch_model(folder / f"{n}.safetensors") for n in ("skr", "smrm", "skin"))
    r = rt.Retargeter(V, F, folder, hypotheses=1)   # the torch reference below reads each scan once
    out = r.run(scans)
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a, np.float32))
    with torch.no_grad():
        # the target: SKR over point samples and their mirror images, SKIN, pruned to 4 influences
        clouds = [target_sample(V, F, r.n_points, seed=s) for s in range(r.target_samples)]
        flip = np.array([-1, 1, 1], np.float32)
        J = skr(t(np.stack(clouds + [c * flip for c in clouds]))).numpy()
        k = len(clouds)
        rest = np.concatenate([J[:k], J[k:][:, MIRROR] * flip]).mean(0)
        if (folder / "rest_refiner.npz").exists():      # the T-pose refiner (numpy alone) on torch SKR's reading
            from nets.runtime.rest_refine import RestRefiner
            rest = RestRefiner(folder / "rest_refiner.npz")(np.concatenate(clouds), rest)
        assert_close(r.rest_joints, rest, what="rest joints")
        W = prune_torch(skin(t(V[None]), t(r.rest_joints[None]))[0]).numpy()
        assert_close(r.weights, W, what="weights")
        # the source: SKR per scan (subsampled as the runtime does), the source height by the leg-length rule
        src = np.concatenate([skr(t(subsample(s, r.scan_points, i)[None])).numpy() for i, s in enumerate(scans)])
        # smoothed over the runtime's latency (a fixed-lag local quadratic fit, nets.core.filters)
        src = LagSmoother(r.latency, width=r.latency_width).run(src)
        unrefined = src
        if (folder / "source_refiner.npz").exists():    # the source refiner (numpy alone), on the smoothed joints
            from nets.runtime.source_refine import SourceRefiner
            src = SourceRefiner(folder / "source_refiner.npz")(src)
        if (folder / "point_refiner.npz").exists():     # the point refiner (numpy alone), on the refined joints
            from nets.runtime.point_refine import POINT_SEED, PointRefiner
            pr = PointRefiner(folder / "point_refiner.npz")
            pts = [subsample(s, pr.points, i + POINT_SEED) for i, s in enumerate(scans)]
            point_input = src.astype(np.float64)      # the joints the point refiners read
            src = pr(pts, src)
            if (folder / "point_refiner_2.npz").exists():
                # the second, on the same subsamples: checked on the runtime's own first-stage joints, since its
                # neighbour sets are discrete (a rounding difference between the torch and numpy SKR, a few
                # micrometres, can move a point into or out of a joint's nearest, here 0.45 mm in one joint of
                # one frame), and those joints checked against the first stage above
                first = rt.Retargeter(V, F, folder, hypotheses=1, second_point_refiner=False)
                assert first.point_refiner_2 is None and r.point_refiner_2 is not None
                first.point_smoothing = 1.0       # the first one's joints as it gives them
                one = first.run(scans, vertices=False)["source_joints"]
                assert_close(one, src, what="source joints after the first point refiner")
                src = PointRefiner(folder / "point_refiner_2.npz")(pts, one)
            if r.point_smoothing < 1:     # their correction, a running average over the frames
                smoothed, c = src.copy(), None
                for i in range(len(src)):
                    d = src[i].astype(np.float64) - point_input[i]
                    c = d if c is None else c + r.point_smoothing * (d - c)
                    smoothed[i] = point_input[i] + c
                src = smoothed
        assert_close(out["source_joints"], src, what="source joints")
        src = out["source_joints"]
        if r.joint_filter[0] < 1:   # the online filter of the SKR joints, as runtime.json or SMRM's config says
            src = RootFilter(*r.joint_filter).run(src)
        # the leg lengths from the joints runtime.json's height_joints names
        legs = rt.leg_length(unrefined if r.height_joints == "unrefined" else src)
        heights = np.array([r.rest_joints[0, 2] * np.percentile(legs[:min(i + 1, rt.HEIGHT_FRAMES)], r.height_quantile) / r.rest_leg
                            for i in range(len(src))], np.float32)
        if r.height_rule == "bones":        # the source's own T-pose column in place of the leg ratio: the lower
            # ankle above the scan's lowest point (its ANKLE_QUANTILE percentile) + thigh + shin (height_quantile)
            # + the pelvis above the hips' midpoint (median), over the frames so far, times height_bias
            read = (unrefined if r.height_joints == "unrefined" else src).astype(np.float64)
            floors = np.array([s[:, 2].min() for s in scans])
            drop = read[:, 0, 2] - 0.5 * (read[:, 1, 2] + read[:, 2, 2])
            ankle = np.minimum(read[:, 7, 2], read[:, 8, 2]) - floors
            m = [min(i + 1, rt.HEIGHT_FRAMES) for i in range(len(src))]
            heights = np.array([r.height_bias * (np.percentile(legs[:k], r.height_quantile) + np.median(drop[:k]) +
                                                 np.percentile(ankle[:k], rt.ANKLE_QUANTILE)) for k in m], np.float32)
        if r.height_model is not None:      # the bone-length model in place of the leg ratio
            qs, w, b = r.height_model
            read = unrefined if r.height_joints == "unrefined" else src
            bones = np.stack([[np.linalg.norm(j[c] - j[p]) for c, p in BONES] for j in read.astype(np.float64)])
            groups = np.stack([bones[:, list(g)].mean(1) for g in BONE_GROUPS], 1)
            heights = np.array([np.exp(np.log(np.concatenate([np.percentile(groups[:min(i + 1, rt.HEIGHT_FRAMES)], q, 0)
                                                              for q in qs])) @ w + b) for i in range(len(src))], np.float32)
        if r.pelvis_height is not None:     # averaged with the pelvis's height above each scan's lowest point
            pelvis = (unrefined if r.height_joints == "unrefined" else src)[:, 0, 2]
            above = pelvis - np.array([s[:, 2].min() for s in scans])
            heights = 0.5 * (heights + np.array([np.percentile(above[:min(i + 1, rt.HEIGHT_FRAMES)], r.pelvis_height)
                                                 for i in range(len(src))], np.float32))
        root = RootFilter(*r.root_filter_args).run(src[:, 0]) * (r.rest_joints[0, 2] / heights)[:, None]
        # SMRM online, one frame per call, the state carried; then FK and LBS in torch
        state, prev, qs = None, src[:1], []
        for i in range(len(src)):
            q, _, state = smrm(t(src[None, i:i + 1]), t(prev), t(heights[i:i + 1]), t(r.rest_joints[None]), state)
            prev = src[i:i + 1]
            qs.append(q[0].numpy())
        q = np.concatenate(qs)
        raw = out["source_joints"]          # the joints swing_after turns the bones to (before any joint filter)

        def turned(q, aim):                 # swing_after: each local rotation slerped toward correct_swing's
            from nets.core.ik import correct_swing
            from nets.core.quat import slerp
            return slerp(q, correct_swing(q, aim, r.rest_joints, 1.0), r.swing_after).astype(np.float32)
        posed = turned(q, raw) if r.swing_after else q      # the target as the floor contact poses it
        if r.contact_scale is not None:     # the root's scale and the floor-contact ratio's, geometric mean
            J0, G0 = tK.forward_kinematics(t(posed), t(np.zeros((len(q), 3))), t(r.rest_joints))
            low = tK.linear_blend_skinning(t(V), t(r.weights), G0, J0, t(r.rest_joints)).numpy()[..., 2].min(1)
            above = src[:, 0, 2] - np.array([s[:, 2].min() for s in scans])
            ok = (above > rt.CONTACT_ABOVE * heights) & (low < 0) & (np.arange(len(q)) < rt.HEIGHT_FRAMES)
            assert ok.any()
            ratio = -low / above
            first = int(np.argmax(ok))      # the first frame counted; the frames before keep the leg ratio's scale
            c = np.array([np.percentile(ratio[:i + 1][ok[:i + 1]], r.contact_scale) if i >= first else np.nan
                          for i in range(len(q))])
            f = np.clip(c * heights / r.rest_joints[0, 2], 1 / rt.CONTACT_RANGE, rt.CONTACT_RANGE) ** r.contact_weight
            root = root * np.where(np.isnan(f), 1.0, f)[:, None]
            heights = heights / np.where(np.isnan(f), 1.0, f)       # the root's whole scale is now rest / heights
        scale = r.rest_joints[0, 2] / heights.astype(np.float64)
        pelvis = root / scale[:, None]

        def placed(k, s):                   # frame k's root at the root scale s
            out = s * pelvis[k]
            if r.floor_contact is not None:     # the root's height: the target's lowest point toward the scan's, scaled
                out[2] += r.floor_contact * (s * floor[k] - (out[2] + low[k]))
            return out
        if r.floor_contact is not None:
            J0, G0 = tK.forward_kinematics(t(posed), t(np.zeros((len(q), 3))), t(r.rest_joints))
            low = tK.linear_blend_skinning(t(V), t(r.weights), G0, J0, t(r.rest_joints)).numpy()[..., 2].min(1)
            floor = np.array([s[:, 2].min() for s in scans])
        root = np.stack([placed(k, scale[k]) for k in range(len(q))])
        if r.rotation_lag:   # then smoothed over runtime.json's root_lag (at most the rotation lag): a local linear fit,
            # each frame k of frame i's window at the scale of frame min(k + scale_ahead, i + rotation_lag, last)
            lag, T = min(r.root_lag, r.rotation_lag), len(q)
            fit = LagSmoother(lag, degree=1)
            for i in range(T):
                a, b = min(i, lag), min(lag, T - 1 - i)
                ks = range(i - a, i + b + 1)
                root[i] = sum(c * placed(k, scale[min(k + r.scale_ahead, i + r.rotation_lag, T - 1)])
                              for c, k in zip(fit.coefficients(a, b), ks))
        assert_close(out["root"], root, what="root")
        if r.rotation_lag:   # then smoothed over the rotation lag: signs made continuous, a local linear fit
            for i in range(1, len(q)):
                q[i][(q[i] * q[i - 1]).sum(-1) < 0] *= -1
            q = LagSmoother(r.rotation_lag, degree=1, width=r.rotation_width).run(q)     # runtime.json's width
            q /= np.linalg.norm(q, axis=-1, keepdims=True)
        if r.swing_after:   # then turned toward the source joints smoothed alike (over the rotation lag's frames)
            aim = LagSmoother(r.rotation_lag, degree=1, width=r.swing_after_width).run(raw) if r.rotation_lag else raw
            q = turned(q, aim)
        if r.head is not None:   # then the head turned about its bone toward the face the scan shows (numpy alone,
            # nets.runtime.head, checked against hand-made heads in tests/test_head.py), read on the whole scans
            # with the source joints handed on
            from nets.runtime.head import HeadTwist, head_axis
            _, G0 = K.forward_kinematics(np.asarray(q, np.float32), np.zeros((len(q), 3), np.float32), r.rest_joints)
            q, _ = HeadTwist(r.head.alpha).apply(np.asarray(q, np.float32), G0,
                                                 [head_axis(s, j) for s, j in zip(scans, raw)])
        same_rotation(out["rotations"], q, TOL, "rotations")
        joints, G = tK.forward_kinematics(t(out["rotations"]), t(out["root"]), t(r.rest_joints))
        assert_close(out["joints"], joints.numpy(), what="joints")
        verts = tK.linear_blend_skinning(t(V), t(r.weights), G, joints, t(r.rest_joints)).numpy()
        assert_close(out["vertices"], verts, what="vertices")


def test_shipped_parity_with_the_contact_scale_on_and_off(tmp_path, demo_inputs):
    """The same parity with runtime.json's contact_scale set to another percentile (and the contact ratio's
    weight to another fraction) and off, and the floor contact on with either and off; and with either height
    rule (the leg ratio, the bones column at another factor), whichever runtime.json ships."""
    for name, value, weight, floor in (("p30", 30, 0.8, 0.7), ("off", None, 0.5, 1.0), ("p50", 50, 0.5, None)):
        folder = tmp_path / name
        shutil.copytree(SHIPPED, folder)
        settings = json.loads((folder / "runtime.json").read_text())
        settings["contact_scale"], settings["contact_weight"], settings["floor_contact"] = value, weight, floor
        (folder / "runtime.json").write_text(json.dumps(settings))
        check_demo_parity(folder, *demo_inputs)
    for rule, bias in (("leg_ratio", None), ("bones", 1.05)):     # both rules, whichever the shipped one is
        folder = tmp_path / rule
        shutil.copytree(SHIPPED, folder)
        settings = json.loads((folder / "runtime.json").read_text())
        settings["height_rule"] = rule
        if bias is None:
            settings.pop("height_bias", None)
        else:
            settings["height_bias"] = bias
        (folder / "runtime.json").write_text(json.dumps(settings))
        check_demo_parity(folder, *demo_inputs)


def test_long_run_in_threads_equals_stepping(weights, demo_inputs, tmp_path, monkeypatch):
    """More frames than one batch: run() sends CHUNK-frame batches through SKR and skinning (and the contact
    scale's posing, runtime.json's contact_scale on) in threads; the result is stepping's, frame for frame,
    and in order."""
    from nets.runtime import retargeter as rt
    folder, _ = weights
    shutil.copytree(folder, tmp_path / "w")
    folder = tmp_path / "w"
    settings = json.loads((folder / "runtime.json").read_text()) if (folder / "runtime.json").exists() else {}
    (folder / "runtime.json").write_text(json.dumps({**settings, "contact_scale": 50}))
    monkeypatch.setattr(rt, "HEIGHT_FRAMES", rt.CHUNK + 4)     # the height estimates freeze inside a batch
    V, F, scans = demo_inputs
    scans = list(scans[: 2 * rt.CHUNK + 3])
    r = rt.Retargeter(V, F, folder, latency=0, hypotheses=1, scan_points=300)
    assert (r.hypotheses, r.scan_points) == (1, 300)
    whole = r.run(scans)
    assert r.contact_scale == 50 and len(r.contacts) == rt.CHUNK + 4
    r.reset()
    steps = [r.step(s) for s in scans]
    for k in ("source_joints", "root", "joints", "vertices"):
        assert_close(np.concatenate([s[k] for s in steps]), whole[k], 2e-3 if k == "vertices" else TOL, what=k)
    # frames in order: each frame's source joints are SKR's reading of that frame's own scan (subsampled
    # with the frame's index as the seed)
    from nets.core.inputs import subsample
    for i in (0, rt.CHUNK + 1, len(scans) - 1):
        own = r.skr(subsample(scans[i], 300, i)[None])[0]
        assert np.abs(whole["source_joints"][i] - own).max() < 1e-4, i


def test_following_reading_faces_as_the_frame_before(demo_inputs):
    """With the shipped SKR: the target's T-pose, read in SKR's canonical frame, has the heading the runtime
    takes as the frame's (0 or pi); after the first choice, one reading a scan, turned to face as the
    previous frame's skeleton does: with that skeleton as read, the reading is the plain one; with it
    turned half a turn, the reading is the one in the frame turned half a turn (the frame's front/back rule
    is overridden; the network itself may still read this clear scan the right way round)."""
    from nets.core.ik import heading
    from nets.core.inputs import subsample
    from nets.runtime.retargeter import Retargeter
    V, F, scans = demo_inputs
    r = Retargeter(V, F, hypotheses=4, follow=1, latency=0)
    assert r.canonical_heading in (0.0, float(np.pi))
    P = subsample(scans[5], r.scan_points, 0)[None]
    c, s, cos, sin = r.skr.canonical_frame(P)
    plain = r.skr(P)[0]
    assert np.cos(heading(plain) - np.arctan2(sin[0, 0], cos[0, 0]) - r.canonical_heading) > 0.9
    r.chosen = plain
    assert np.allclose(r._follow([P[0]])[0], plain, atol=1e-5)
    back = plain.copy()                                      # the same skeleton facing the other way
    back[:, :2] = 2 * plain[0, :2] - plain[:, :2]
    r.chosen = back
    J = r._follow([P[0]])[0]
    assert np.allclose(J, r.skr(P, flip=True)[0], atol=1e-5)
    assert not np.allclose(J, plain, atol=1e-3)
    # two readings: the scan and its mirror image (x -> -x about the centroid, read in its own frame faced as
    # the frame before, mirrored back), averaged when their root-relative poses are within `close`
    from nets.runtime.retargeter import _mirror, _mirror_back
    Pm, c = _mirror(P)
    cm, sm, cosm, sinm = r.skr.canonical_frame(Pm)
    if np.cos(np.arctan2(sinm[0, 0], cosm[0, 0]) + r.canonical_heading + heading(plain)) < 0:
        cosm, sinm = -cosm, -sinm                # the mirror image of a skeleton heading psi heads -psi
    mirror = _mirror_back(r.skr(Pm, frame=(cm, sm, cosm, sinm)), c)[0]
    d = np.linalg.norm((mirror - mirror[:1]) - (plain - plain[:1]), axis=-1).mean()
    assert 0.005 < d < 0.1                       # a different reading, of the same pose
    r.follow = 2
    for close, want in ((d + 0.01, (plain + mirror) / 2), (d - 0.001, plain)):
        r.close, r.chosen = close, plain
        assert np.allclose(r._follow([P[0]])[0], want, atol=1e-5), close


def test_following_block_equals_frame_by_frame(demo_inputs, monkeypatch):
    """After the first choice, run() reads a block of frames through SKR at once, each frame's turn guessed
    from the frame before's canonical heading; a wrong guess ends the block there. With the skeleton's
    heading made to disagree with its frame's (the runtime's `heading` turned by more than a quarter turn
    for some skeletons), guesses go wrong, and the block's readings still equal those made one frame at a time."""
    from nets.core.inputs import subsample
    from nets.runtime import retargeter as rt
    V, F, scans = demo_inputs
    true_heading = rt.heading          # turned by 2.2 rad for skeletons whose pelvis is in odd 1 cm slabs of x
    monkeypatch.setattr(rt, "heading", lambda j: true_heading(j) + 2.2 * (np.floor(j[0, 0] * 100) % 2))
    for follow in (1, 2):
        r = rt.Retargeter(V, F, hypotheses=4, follow=follow, latency=0)
        pts = [subsample(s, r.scan_points, i) for i, s in enumerate(scans[:12])]
        pts[7] = pts[7][:300]                  # a scan of fewer points: its own block
        start = r.skr(pts[0][None])[0]
        settled = []
        block = r._follow_block
        monkeypatch.setattr(r, "_follow_block", lambda P, out: settled.append((len(P), block(P, out))) or settled[-1][1])
        r.chosen = start
        together = r._follow(pts)
        one = []
        r.chosen = start
        for p in pts:
            one.append(r._follow([p])[0])
        assert any(n < T for T, n in settled[:-len(pts)]), settled      # some guesses were wrong
        assert np.abs(together - np.stack(one)).max() < 1e-4


def test_runtime_settings_file_and_overrides(weights, demo_inputs, tmp_path):
    """runtime.json's scan points and hypotheses are used, constructor arguments override them, and bad
    values are refused."""
    import json
    import shutil
    from nets.runtime.retargeter import Retargeter
    folder, _ = weights
    V, F, _ = demo_inputs
    w = tmp_path / "w"
    shutil.copytree(folder, w)
    (w / "runtime.json").write_text(json.dumps({"scan_points": 256, "hypotheses": 2, "latency": 1}))
    r = Retargeter(V, F, w)
    assert (r.scan_points, r.hypotheses, r.latency) == (256, 2, 1)
    r = Retargeter(V, F, w, scan_points=512, hypotheses=4, latency=0)
    assert (r.scan_points, r.hypotheses, r.latency) == (512, 4, 0)
    (w / "runtime.json").write_text(json.dumps({"hypotheses": 4, "follow": 2}))
    assert Retargeter(V, F, w).follow == 2 and Retargeter(V, F, w, follow=0).follow == 0
    assert Retargeter(V, F, w, hypotheses=1).follow == 0      # one reading from the start: nothing to follow
    for bad in ({"scan_points": 10}, {"hypotheses": 3}, {"latency": -1}, {"follow": 3}):
        with pytest.raises(ValueError):
            Retargeter(V, F, w, **bad)
    # the target's reading: runtime.json's target_points and target_samples, checked
    (w / "runtime.json").write_text(json.dumps({"target_points": 300, "target_samples": 2}))
    r = Retargeter(V, F, w)
    assert (r.n_points, r.target_samples) == (300, 2)
    for bad in ({"target_points": 10}, {"target_samples": 0}):
        (w / "runtime.json").write_text(json.dumps(bad))
        with pytest.raises(ValueError, match="target_"):
            Retargeter(V, F, w)
    # runtime.json's numbers in a range, else their defaults; checked: the root rule's percentile of the
    # source's leg length, the swing correction of SMRM's rotations, the pelvis-height estimate's percentile,
    # the lag smoother's width and the rotation smoother's (from MIN_WIDTH, 0.5 frames)
    (w / "runtime.json").write_text(json.dumps({"height_joints": "unrefined"}))
    assert Retargeter(V, F, w).height_joints == "unrefined"
    (w / "runtime.json").write_text(json.dumps({}))
    assert Retargeter(V, F, w).height_joints == "refined"
    (w / "runtime.json").write_text(json.dumps({"height_joints": "raw"}))
    with pytest.raises(ValueError, match="height_joints"):
        Retargeter(V, F, w)
    for key, good, default, bads in (("height_quantile", 80, 90, (-1, 101)), ("swing", 0.5, 0, (-0.1, 1.5)),
                                     ("swing_after", 0.3, 0, (-0.1, 1.5, None)),
                                     ("swing_after_width", 2.0, 1.5, (0, 0.3, -1, 101, None)),
                                     ("pelvis_height", 90, None, (-1, 101)),
                                     ("latency_width", 3.0, None, (0, 0.3, -1, 101)),
                                     ("rotation_width", 2.5, None, (0, 0.3, -1, 101))):
        (w / "runtime.json").write_text(json.dumps({key: good}))
        assert getattr(Retargeter(V, F, w), key) == good
        if key == "rotation_width":             # and it is the width the rotation smoother gets
            assert Retargeter(V, F, w, rotation_lag=3).rotation_smoother.width == good
        (w / "runtime.json").write_text(json.dumps({}))
        assert getattr(Retargeter(V, F, w), key) == default
        for bad in bads:
            (w / "runtime.json").write_text(json.dumps({key: bad}))
            with pytest.raises(ValueError, match=key):
                Retargeter(V, F, w)

def test_source_height_with_the_pelvis_estimate(weights, demo_inputs, tmp_path):
    """Hand-made source joints: the target's rest skeleton (pelvis height h) lifted by 0.2 m, so the leg
    ratio gives h; the scans' lowest points at 0.3 m in the first frame, then 0.1 m, so the pelvis is h - 0.1
    and then h + 0.1 above them. With pelvis_height 100 (the running largest) the estimate is the mean of the
    two, h - 0.05 then h + 0.05; without it, the leg rule alone; after HEIGHT_FRAMES frames it is frozen."""
    import json
    import shutil
    from nets.runtime import retargeter as rt
    folder, _ = weights
    V, F, _ = demo_inputs
    w = tmp_path / "w"
    shutil.copytree(folder, w)
    (w / "runtime.json").write_text(json.dumps({"pelvis_height": 100}))
    r = rt.Retargeter(V, F, w)
    h = float(r.rest_joints[0, 2])
    src = np.repeat(r.rest_joints[None], 3, 0) + np.float32([0, 0, 0.2])
    r.floors = [0.3, 0.1, 0.1]
    np.testing.assert_allclose(r._source_heights(src), [h - 0.05, h + 0.05, h + 0.05], atol=1e-5)
    (w / "runtime.json").write_text(json.dumps({}))
    r = rt.Retargeter(V, F, w)
    np.testing.assert_allclose(r._source_heights(src), [h, h, h], atol=1e-5)
    # the estimate reads only the first HEIGHT_FRAMES frames, then stays
    (w / "runtime.json").write_text(json.dumps({"pelvis_height": 100}))
    r = rt.Retargeter(V, F, w)
    r.floors = [0.1] * rt.HEIGHT_FRAMES
    first = r._source_heights(np.repeat(src[:1], rt.HEIGHT_FRAMES, 0))
    later = r._source_heights(src[1:] + np.float32([0, 0, 1.0]))
    np.testing.assert_allclose(later, first[-1], atol=1e-6)


def test_source_height_from_the_bone_length_model(weights, demo_inputs, tmp_path):
    """runtime.json's height_model in place of the leg ratio, on hand-made source joints: a model that reads
    only the median of the thigh group (weight 1 on its log, bias log 2) gives twice the running median of
    the frames' mean thigh length; frozen after HEIGHT_FRAMES frames; malformed models are refused."""
    import json
    import shutil
    from nets.core.skeleton import BONE_GROUPS
    from nets.runtime import retargeter as rt
    folder, _ = weights
    V, F, _ = demo_inputs
    w = tmp_path / "w"
    shutil.copytree(folder, w)
    thigh = BONE_GROUPS.index((BONES.index((4, 1)), BONES.index((5, 2))))
    weights_ = np.zeros(2 * len(BONE_GROUPS))
    weights_[len(BONE_GROUPS) + thigh] = 1.0              # the second quantile (50) of the thigh group
    (w / "runtime.json").write_text(json.dumps({"height_model": {"quantiles": [85, 50], "weights": weights_.tolist(),
                                                                 "bias": float(np.log(2))}}))
    r = rt.Retargeter(V, F, w)
    src = np.repeat(r.rest_joints[None], 3, 0).astype(np.float32)
    lengths = (0.4, 0.5, 0.3)                             # both knees put this far below their hips
    for i, L in enumerate(lengths):
        for knee, hip in ((4, 1), (5, 2)):
            src[i, knee] = src[i, hip] - np.float32([0, 0, L])
    np.testing.assert_allclose(r._source_heights(src), [0.8, 0.9, 0.8], atol=1e-5)
    # with the running largest (100th) instead: frozen after HEIGHT_FRAMES frames, and reset() starts afresh
    weights_ = np.zeros(len(BONE_GROUPS))
    weights_[thigh] = 1.0
    (w / "runtime.json").write_text(json.dumps({"height_model": {"quantiles": [100], "weights": weights_.tolist(),
                                                                 "bias": float(np.log(2))}}))
    r = rt.Retargeter(V, F, w)
    first = r._source_heights(np.repeat(src[:1], rt.HEIGHT_FRAMES, 0))             # thighs 0.4: 0.8
    np.testing.assert_allclose(first, 0.8, atol=1e-5)
    np.testing.assert_allclose(r._source_heights(src[1:2]), 0.8, atol=1e-5)       # 0.5 comes too late
    r.reset()
    np.testing.assert_allclose(r._source_heights(src[2:3]), 0.6, atol=1e-5)       # only the new 0.3
    for bad in ({"quantiles": [85], "weights": [1.0], "bias": 0}, {"quantiles": [101], "weights": [0] * 13, "bias": 0},
                {"quantiles": [float("nan")], "weights": [0] * 13, "bias": 0},
                {"weights": [0] * 13, "bias": 0}, {"quantiles": [50], "weights": [float("nan")] * 13, "bias": 0}, 3):
        (w / "runtime.json").write_text(json.dumps({"height_model": bad}))
        with pytest.raises(ValueError, match="height_model"):
            rt.Retargeter(V, F, w)


def test_source_height_from_the_bones_column(weights, demo_inputs, tmp_path):
    """runtime.json's height_rule "bones" on hand-made source joints: thighs and shins 0.4 m straight down from
    hips at 0.9 m, so the left ankle 0.1 m above the origin; the right ankle is raised 0.05 m more (its shin
    shortened by as much, the mean leg 0.775 m), so the lower, left one is read. The pelvis is 0.1, 0.12 and
    0.08 m above the hips (running median 0.1, 0.11, 0.1) and the scans' lowest points at 0.02, 0.04 and 0 m, so the
    ankle stands 0.08, 0.06 and 0.10 m above them. The column is thigh + shin + the drop + the running
    ANKLE_QUANTILE percentile of those heights, times height_bias; frozen after HEIGHT_FRAMES frames, where
    nets.training.height's bones_column gives the same value; bad settings are refused."""
    import json
    import shutil
    from nets.runtime import retargeter as rt
    from nets.training.height import bones_column
    folder, _ = weights
    V, F, _ = demo_inputs
    w = tmp_path / "w"
    shutil.copytree(folder, w)
    (w / "runtime.json").write_text(json.dumps({"height_rule": "bones", "height_bias": 1.1, "height_quantile": 50}))
    r = rt.Retargeter(V, F, w)
    src = np.repeat(r.rest_joints[None], 3, 0).astype(np.float32)
    for hip, knee, ankle, x, lift in ((1, 4, 7, 0.1, 0.0), (2, 5, 8, -0.1, 0.05)):
        src[:, hip], src[:, knee], src[:, ankle] = [x, 0, 0.9], [x, 0, 0.5], [x, 0, 0.1 + lift]
    src[:, 0] = [[0, 0, 1.0], [0, 0, 1.02], [0, 0, 0.98]]
    r.floors = [0.02, 0.04, 0.0]
    above, drop = [0.08, 0.06, 0.10], [0.1, 0.11, 0.1]
    want = [1.1 * (0.775 + drop[i] + np.percentile(above[:i + 1], rt.ANKLE_QUANTILE)) for i in range(3)]
    np.testing.assert_allclose(r._source_heights(src), want, atol=1e-5)
    assert np.isclose(bones_column(src[None], np.array([r.floors]), r.height_quantile)[0] * 1.1, want[2], atol=1e-5)
    # over more frames than HEIGHT_FRAMES: frozen at the value bones_column reads from the first HEIGHT_FRAMES
    rng = np.random.default_rng(0)
    n = rt.HEIGHT_FRAMES + 20
    long = np.repeat(src[:1], n, 0) + rng.normal(0, 0.01, (n, 22, 3)).astype(np.float32)
    floors = rng.uniform(0, 0.03, n)
    r.reset()
    r.floors = list(floors[:rt.HEIGHT_FRAMES])
    got = r._source_heights(long)
    assert np.ptp(got[:rt.HEIGHT_FRAMES]) > 1e-3 and np.allclose(got[rt.HEIGHT_FRAMES - 1:], got[-1])
    assert np.isclose(1.1 * bones_column(long[None], floors[None], r.height_quantile)[0], got[-1], atol=1e-5)
    # the leg ratio stays the default; the two rules together and biases out of range are refused
    (w / "runtime.json").write_text(json.dumps({}))
    assert rt.Retargeter(V, F, w).height_rule == "leg_ratio"
    model = {"quantiles": [50], "weights": [0.0] * len(BONE_GROUPS), "bias": 0.0}
    for bad, key in (({"height_rule": "stature"}, "height_rule"), ({"height_rule": "bones", "height_model": model},
                     "two rules"), ({"height_bias": 1.5}, "height_bias"), ({"height_bias": None}, "height_bias")):
        (w / "runtime.json").write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=key):
            rt.Retargeter(V, F, w)


def test_rotation_lag_smooths_the_output(demo_inputs):
    """The shipped networks on the bundled demo: smoothing SMRM's rotations over a few frames lowers the
    joints' mean acceleration (the jitter) and keeps them within a few centimetres (the size of the
    jitter it removes: the demo's scans have 1024 points)."""
    from nets.evaluation.metrics import acceleration
    from nets.runtime.retargeter import Retargeter
    V, F, scans = demo_inputs
    acc, joints = {}, {}
    for lag in (0, 3):
        out = Retargeter(V, F, SHIPPED, rotation_lag=lag).run(scans, vertices=False)
        rel = out["joints"] - out["joints"][:, :1]
        acc[lag] = float(np.linalg.norm(acceleration(rel), axis=-1).mean())
        joints[lag] = rel
    assert acc[3] < 0.8 * acc[0], acc
    assert np.linalg.norm(joints[3] - joints[0], axis=-1).mean() < 0.05


def test_root_lag_smooths_the_root_within_the_rotation_lag(tmp_path, demo_inputs):
    """runtime.json's root_lag: the root through a local linear fit like the rotation smoother's (at the default
    width for its lag, whatever rotation_width is) over that many frames
    (at most the rotation lag: no latency of its own). The frames come out as before, the root's acceleration
    falls, and the root stays within a centimetre of the unsmoothed one; more than the rotation lag is the
    rotation lag; a value that is not a whole number of frames is refused. (Each frame at its own root scale,
    scale_ahead 0: with more, the frames of a window take later scales, test_scale_ahead_....)"""
    import json
    from nets.core.filters import LagSmoother
    from nets.evaluation.metrics import acceleration
    from nets.runtime.retargeter import Retargeter
    V, F, scans = demo_inputs
    own = tmp_path / "own"
    shutil.copytree(SHIPPED, own)
    (own / "runtime.json").write_text(json.dumps({**json.loads((SHIPPED / "runtime.json").read_text()), "scale_ahead": 0}))
    out = {lag: Retargeter(V, F, own, rotation_lag=3, root_lag=lag).run(scans, vertices=False) for lag in (0, 3, 9)}
    assert len(out[3]["root"]) == len(out[0]["root"]) == len(scans)
    assert_close(out[3]["root"], LagSmoother(3, degree=1).run(out[0]["root"]), 1e-5, what="root")
    assert np.array_equal(out[3]["rotations"], out[0]["rotations"])      # the root alone changes
    acc = {lag: float(np.linalg.norm(acceleration(o["root"]), axis=-1).mean()) for lag, o in out.items()}
    assert acc[3] < 0.8 * acc[0], acc
    assert np.linalg.norm(out[3]["root"] - out[0]["root"], axis=-1).mean() < 0.01
    assert np.array_equal(out[9]["root"], out[3]["root"])              # above the rotation lag: the rotation lag
    for i, (key, bad) in enumerate([(k, v) for k in ("root_lag", "scale_ahead") for v in (-1, 31, 2.5, "3", True)] +
                                   [("contact_scale", v) for v in (-1, 101)] + [("contact_weight", v) for v in (-0.1, 1.5)] +
                                   [("floor_contact", v) for v in (-0.5, 2)]):
        w = tmp_path / f"w{i}"
        shutil.copytree(SHIPPED, w)
        (w / "runtime.json").write_text(json.dumps({**json.loads((SHIPPED / "runtime.json").read_text()), key: bad}))
        with pytest.raises(ValueError, match=key):
            Retargeter(V, F, w)


def test_scale_ahead_gives_each_root_the_scale_of_a_later_frame(tmp_path, demo_inputs):
    """runtime.json's scale_ahead: with the root unsmoothed (root_lag 0) and no contact scale or floor contact, the
    root of frame t is the scale of frame min(t + scale_ahead, t + rotation_lag, the last) times frame t's pelvis:
    the scale each frame's own root shows at scale_ahead 0, divided by its pelvis. The rotations do not change;
    more than the rotation lag is the rotation lag."""
    import json
    from nets.runtime.retargeter import Retargeter
    V, F, scans = demo_inputs
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w)
    settings = {**json.loads((SHIPPED / "runtime.json").read_text()), "contact_scale": None, "floor_contact": None,
                "root_lag": 0, "root_filter": [1.0, 0.0], "joint_filter": [1.0, 0.0, 0.0]}
    out = {}
    for ahead in (0, 2, 3, 9):
        (w / "runtime.json").write_text(json.dumps({**settings, "scale_ahead": ahead}))
        out[ahead] = Retargeter(V, F, w, rotation_lag=3).run(scans, vertices=False)
    pelvis = out[0]["source_joints"][:, 0].astype(np.float64)      # the root rule's pelvis (no filter)
    scale = (out[0]["root"] * pelvis).sum(1) / (pelvis ** 2).sum(1)     # each frame's own scale
    assert np.allclose(out[0]["root"], scale[:, None] * pelvis, atol=1e-5)   # one scale for all three coordinates
    assert np.ptp(scale[:10]) > 1e-3           # the running estimate moves over the first frames (else no test)
    T = len(scans)
    for ahead in (2, 3):
        later = scale[np.minimum(np.arange(T) + ahead, T - 1)]
        assert_close(out[ahead]["root"], later[:, None] * pelvis, 1e-5, what=f"root, scale_ahead {ahead}")
        assert np.array_equal(out[ahead]["rotations"], out[0]["rotations"])
    assert np.array_equal(out[9]["root"], out[3]["root"])


def test_tuner_keeps_the_target_reading(tmp_path):
    """The tuner rewrites runtime.json's online settings and keeps the target's reading, chosen elsewhere."""
    import json
    from nets.evaluation.tune import write_settings
    f = tmp_path / "runtime.json"
    f.write_text(json.dumps({"scan_points": 256, "latency": 1, "target_points": 2048, "target_samples": 8,
                             "height_quantile": 85, "swing": 0.5, "pelvis_height": 90, "height_model": {"bias": 0},
                             "root_lag": 3, "contact_scale": 50, "contact_weight": 0.8, "floor_contact": 1.0,
                             "refine_first": True, "swing_after": 0.3, "swing_after_width": 2.0, "scale_ahead": 2,
                             "head_twist": 0.1, "rotation_degree": 2}))
    write_settings(f, {"scan_points": 512, "latency": 8})
    assert json.loads(f.read_text()) == {"scan_points": 512, "latency": 8, "target_points": 2048, "target_samples": 8,
                                         "height_quantile": 85, "swing": 0.5, "pelvis_height": 90,
                                         "height_model": {"bias": 0}, "root_lag": 3, "contact_scale": 50,
                                         "contact_weight": 0.8, "floor_contact": 1.0, "refine_first": True,
                                         "swing_after": 0.3, "swing_after_width": 2.0, "scale_ahead": 2,
                                         "head_twist": 0.1, "rotation_degree": 2}
    write_settings(tmp_path / "new.json", {"latency": 3})
    assert json.loads((tmp_path / "new.json").read_text()) == {"latency": 3}


def test_first_choice_follows_the_path_not_the_first_medoid():
    """Hand-built readings (3 frames x 3 hypotheses, one joint 1 m from the pelvis, the rest at it): in the
    first frame two readings agree on a wrong pose (their medoid wins alone), but the right one is the only
    reading that goes on smoothly into the next frames, where every reading agrees."""
    from nets.runtime.retargeter import Retargeter
    H = np.zeros((3, 3, 22, 3), np.float32)
    H[0, :, 21] = [[0, 0, 0.0], [0, 0, 0.05], [1, 0, 0]]          # readings 0 and 1 wrong, 2 right
    H[1:, :, 21] = [1, 0, 0]
    assert Retargeter._first_choice(H[:1]) in (0, 1)           # one frame: the medoid
    assert Retargeter._first_choice(H) == 2
    # a constant offset of the whole skeleton does not matter (root-relative poses)
    H[1, 1] += 5
    assert Retargeter._first_choice(H) == 2


def test_runtime_works_with_one_blas_thread(demo_inputs):
    """numpy's OpenBLAS runs one thread per core unless told otherwise (inside Blender it has been told
    nothing): nets.core.blas sets one thread for the duration of a runtime call, nested calls sharing it,
    and restores the count after; SKR inside a step sees one thread."""
    from nets.core import blas
    from nets.runtime.retargeter import Retargeter
    if blas.blas_threads() is None:
        pytest.skip("numpy's BLAS is not OpenBLAS here")
    before = blas.blas_threads()
    set_threads = blas._find()[1]
    set_threads(2)
    try:
        if blas.blas_threads() != 2:
            pytest.skip("OpenBLAS runs at most one thread on this machine")
        assert not blas.single_threaded()
        with blas.one_blas_thread():
            assert blas.blas_threads() == 1 and blas.single_threaded()
            with blas.one_blas_thread():
                assert blas.blas_threads() == 1
            assert blas.blas_threads() == 1
        assert blas.blas_threads() == 2
        V, F, scans = demo_inputs
        r = Retargeter(V, F, latency=0, rotation_lag=0)
        assert blas.blas_threads() == 2
        seen, call = [], type(r.skr).__call__

        class Watched(type(r.skr)):
            def __call__(self, *a, **k):
                seen.append(blas.blas_threads())
                return call(self, *a, **k)
        r.skr.__class__ = Watched
        out = r.step(scans[0])
        assert seen and set(seen) == {1} and len(out["vertices"]) == 1
        assert blas.blas_threads() == 2
        bad = scans[1].copy()
        bad[5] = np.nan
        from nets.core.inputs import InputError
        with pytest.raises(InputError):          # an error inside a call: the count is restored all the same
            r.step(bad)
        assert blas.blas_threads() == 2
    finally:
        set_threads(before)


def test_map_in_threads_keeps_order_and_raises_after_every_thread_stops():
    """The runtime's thread map: results in the items' order; an item that raises stops the others from
    starting, and the call returns (raising that error) only once no thread is still working."""
    import time
    from nets.core.blas import one_blas_thread
    from nets.runtime import retargeter as rt
    if rt.WORKERS < 2:
        pytest.skip("one core: the map runs serially")
    with one_blas_thread():
        assert rt._map(lambda i: i * i, list(range(40))) == [i * i for i in range(40)]
        working, done = [], []

        def fn(i):
            if i == 1:
                time.sleep(0.02)
                raise ValueError("item 1")
            working.append(i)
            time.sleep(0.1)
            done.append(i)
        with pytest.raises(ValueError, match="item 1"):
            rt._map(fn, list(range(8)))
        assert sorted(done) == sorted(working) and len(done) < 7


def test_two_retargeters_in_two_threads_equal_one_after_the_other(weights, demo_inputs):
    """The runtime's thread pool and BLAS setting are the process's: two Retargeters run at once from two
    Python threads give what each gives alone."""
    import threading
    from nets.runtime.retargeter import Retargeter
    folder, _ = weights
    V, F, scans = demo_inputs
    scans = list(scans[:20])
    rs = [Retargeter(V, F, folder, follow=f) for f in (1, 2)]
    alone = [r.run(scans) for r in rs]
    both, errors = [None, None], []

    def go(i):
        try:
            both[i] = rs[i].run(scans)
        except BaseException as e:          # pragma: no cover - reported below
            errors.append(e)
    threads = [threading.Thread(target=go, args=(i,)) for i in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors and all(b is not None for b in both)
    for a, b in zip(alone, both):
        for k in PER_FRAME:
            assert_close(b[k], a[k], 2e-3 if k in ("rotations", "vertices") else TOL, what=k)


def test_floor_contact_puts_the_lowest_vertex_at_the_scans_lowest_point_scaled(tmp_path, demo_inputs):
    """runtime.json's floor_contact 1, the rotations not smoothed (so that the rotations the root's height
    was set for are the ones given out) and the contact scale off: in every frame the target's lowest vertex
    is its scan's lowest point times the root's scale (the root's horizontal distance from the origin over the
    smoothed source pelvis's, the root filter off); 0.5 puts it half way from where the leg ratio's root alone puts it."""
    from nets.runtime.retargeter import Retargeter
    V, F, scans = demo_inputs
    lows = {}
    for frac in (None, 1.0, 0.5):
        w = tmp_path / f"w{frac}"
        shutil.copytree(SHIPPED, w)
        settings = json.loads((w / "runtime.json").read_text())
        (w / "runtime.json").write_text(json.dumps({**settings, "contact_scale": None, "floor_contact": frac,
                                                    "root_filter": [1.0, 0.0]}))
        out = Retargeter(V, F, w, rotation_lag=0).run(scans)
        lows[frac] = out["vertices"][..., 2].min(1)
        scale = np.linalg.norm(out["root"][:, :2], axis=1) / np.linalg.norm(out["source_joints"][:, 0, :2], axis=1)
        floor = np.array([s[:, 2].min() for s in scans])
        if frac == 1.0:
            assert np.allclose(lows[frac], scale * floor, atol=2e-5), np.abs(lows[frac] - scale * floor).max()
    assert np.abs(lows[None] - lows[1.0]).max() > 0.005        # the rule moves the root here
    assert np.allclose(lows[0.5], 0.5 * (lows[None] + lows[1.0]), atol=2e-5)


def test_tuner_pipeline_repeats_with_the_floor_contact(tmp_path, demo_inputs):
    """The tuner runs its pipeline many times on one Retargeter: with runtime.json's floor_contact on, each
    run reads every scan's lowest point afresh (a second run equals the first) and equals the runtime's own
    run with the same settings."""
    from nets.evaluation.tune import run_pipeline, scan_inputs
    from nets.runtime.retargeter import Retargeter
    V, F, scans = demo_inputs
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w)
    settings = json.loads((w / "runtime.json").read_text())
    (w / "runtime.json").write_text(json.dumps({**settings, "floor_contact": 1.0}))
    r = Retargeter(V, F, w, latency=0, rotation_lag=0)
    scan_inputs(r, scans)
    raw = r._scan_joints(scans, flush=True)
    first = run_pipeline(r, raw, (1.0, 0.0), (1.0, 0.0))
    second = run_pipeline(r, raw, (1.0, 0.0), (1.0, 0.0))
    assert first.shape == (len(scans), 22, 3) and np.array_equal(first, second)
    whole = Retargeter(V, F, w, latency=0, rotation_lag=0).run(scans, vertices=False)
    assert_close(first, whole["joints"], 1e-4, what="joints")


@pytest.mark.parametrize("first", [False, True])
def test_tuner_pipeline_refines_where_the_runtime_does(tmp_path, demo_inputs, first):
    """runtime.json's refine_first (the source refiner before the lag smoother, or after it): the tuner's
    pipeline on SKR's readings equals the runtime's own run, with a latency (so that the order matters)."""
    from nets.evaluation.tune import run_pipeline, scan_inputs
    from nets.runtime.retargeter import Retargeter
    V, F, scans = demo_inputs
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w)
    settings = json.loads((w / "runtime.json").read_text())
    (w / "runtime.json").write_text(json.dumps({**settings, "refine_first": first}))
    r = Retargeter(V, F, w, latency=3, rotation_lag=0)
    scan_inputs(r, scans)
    raw = r._scan_joints(scans, flush=True)
    tuned = run_pipeline(r, raw, (1.0, 0.0), (1.0, 0.0), latency=3)
    whole = Retargeter(V, F, w, latency=3, rotation_lag=0).run(scans, vertices=False)
    assert_close(tuned, whole["joints"], 1e-4, what="joints")


@pytest.mark.parametrize("rotation_lag", [0, 3])
def test_swing_after_turns_the_bones_to_the_source_joints(tmp_path, demo_inputs, rotation_lag):
    """swing_after 1 puts every bone with one child along the source joints' bone (with no rotation lag the
    source joints as they come, else smoothed over the lag's frames, which moves them a little), 0.5 about half
    way there (a slerp of each local rotation, whose parents turn too), 0 (the default) leaves the rotations
    as they were (as without the key); the root turns a little (the Kabsch fit of its hips and spine), and its
    position moves only by the floor contact and the contact scale, which pose the target with the turned
    legs."""
    import shutil
    from nets.core.ik import CHILDREN
    from nets.core import quat
    from nets.runtime import Retargeter
    V, F, scans = demo_inputs
    one = [j for j in range(22) if len(CHILDREN[j]) == 1 and j]
    kids = [CHILDREN[j][0] for j in one]
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)
    out = {}
    for w in (0.0, 0.5, 1.0):
        folder = tmp_path / f"w{w}"
        shutil.copytree(SHIPPED, folder)
        settings = json.loads((SHIPPED / "runtime.json").read_text())
        (folder / "runtime.json").write_text(json.dumps({**settings, "swing_after": w}))
        out[w] = Retargeter(V, F, folder, rotation_lag=rotation_lag).run(scans[:12], vertices=False)
    bare = tmp_path / "bare"
    shutil.copytree(SHIPPED, bare)
    (bare / "runtime.json").write_text(json.dumps({k: v for k, v in json.loads((SHIPPED / "runtime.json").read_text()).items()
                                                   if not k.startswith("swing_after")}))
    none = Retargeter(V, F, bare, rotation_lag=rotation_lag).run(scans[:12], vertices=False)
    assert all(np.array_equal(none[k], out[0.0][k]) for k in ("joints", "rotations", "root"))   # 0 is off
    src = out[0.0]["source_joints"]
    assert np.allclose(out[1.0]["source_joints"], src)
    # the root moves only by the floor contact (its height) and the contact scale (a few per cent), which pose
    # the target as it comes out
    ratio = np.linalg.norm(out[1.0]["root"][:, :2], axis=-1) / np.linalg.norm(out[0.0]["root"][:, :2], axis=-1)
    assert np.abs(ratio - 1).max() < 0.03
    assert np.abs(out[1.0]["root"][:, 2] - out[0.0]["root"][:, 2]).max() < 0.05

    # the joints the bones are turned to: as they come without a rotation lag, else smoothed over its frames
    from nets.core.filters import LagSmoother
    r = Retargeter(V, F, tmp_path / "w1.0", rotation_lag=rotation_lag)
    aim = src if not rotation_lag else LagSmoother(rotation_lag, degree=1, width=r.swing_after_width).run(src)

    def off(o):         # degrees between each bone and the aim's
        J = o["joints"]
        c = (unit(J[:, kids] - J[:, one]) * unit(aim[:, kids] - aim[:, one])).sum(-1)
        return np.degrees(np.arccos(np.clip(c, -1, 1)))
    a0, a5, a1 = off(out[0.0]), off(out[0.5]), off(out[1.0])
    assert a0.mean() > 2
    assert a1.max() < 0.1 and a1.mean() < 0.01
    # and the smoothing moves the aim only a little off the joints as they come
    assert rotation_lag == 0 or 0.1 < np.degrees(np.arccos(np.clip((unit(aim[:, kids] - aim[:, one]) * unit(
        src[:, kids] - src[:, one])).sum(-1), -1, 1))).mean() < 3
    assert 0.3 * a0.mean() < a5.mean() < 0.7 * a0.mean()
    q0, q1 = out[0.0]["rotations"], out[1.0]["rotations"]
    assert quat.angle_between(q1[:, 0], q0[:, 0]).max() < np.radians(20)


def test_swing_after_keeps_the_floor_contact(tmp_path, demo_inputs):
    """The floor contact poses the legs as swing_after turns them: with floor_contact 1, swing_after 1 moves the
    legs by centimetres but the lowest vertex stays within a few millimetres of where it is without it (the
    smoothers still move it a little); the root's height is what changes."""
    import shutil
    from nets.runtime import Retargeter
    V, F, scans = demo_inputs
    out = {}
    for w in (0.0, 1.0):
        folder = tmp_path / f"w{w}"
        shutil.copytree(SHIPPED, folder)
        settings = json.loads((SHIPPED / "runtime.json").read_text())
        (folder / "runtime.json").write_text(json.dumps({**settings, "swing_after": w, "floor_contact": 1.0}))
        out[w] = Retargeter(V, F, folder).run(scans[:12])
    low = {w: o["vertices"][..., 2].min(1) for w, o in out.items()}
    shift = out[1.0]["root"][:, 2] - out[0.0]["root"][:, 2]
    assert np.abs(low[1.0] - low[0.0]).mean() < 0.005
    assert np.abs(shift).max() > 1e-3
    assert np.abs(out[1.0]["joints"] - out[0.0]["joints"]).max() > 0.01


def test_slerp_hand_cases():
    """Halfway from the identity to a quarter turn about z is an eighth turn; t = 0 gives a, t = 1 b (or -b);
    the shorter arc is taken whatever b's sign; the result keeps a's sign; t may be given per element."""
    from nets.core import quat
    I = np.array([1.0, 0, 0, 0])
    qz = lambda deg: np.array([np.cos(np.radians(deg) / 2), 0, 0, np.sin(np.radians(deg) / 2)])
    assert np.allclose(quat.slerp(I, qz(90), 0.5), qz(45))
    assert np.allclose(quat.slerp(qz(30), qz(90), 0.0), qz(30))
    assert np.allclose(np.abs((quat.slerp(qz(30), qz(90), 1.0) * qz(90)).sum()), 1)
    assert np.allclose(quat.slerp(I, -qz(90), 0.5), qz(45))                  # -b: the same rotation, same arc
    assert np.allclose(quat.slerp(-I, qz(90), 0.5), -qz(45))                 # a's sign kept
    out = quat.slerp(np.stack([I, I]), np.stack([qz(90), qz(60)]), np.array([0.5, 1 / 3]))
    assert np.allclose(out, [qz(45), qz(20)])
    assert np.allclose(quat.slerp([1, 0, 0, 0], list(qz(90)), 0.5), qz(45))   # plain lists


def test_benchmark_harness_runs_with_the_shipped_settings():
    """`make benchmark`'s per-process figures (nets.evaluation.benchmark.bench_current) with the shipped weights
    and runtime.json: every part of the online step is timed and the whole sequence is read in blocks. (The
    harness primes the runtime's state by hand; it broke unseen once when the root rule began to read each
    scan's floor.) No timing is asserted: speed is the benchmark's to measure."""
    from nets.evaluation.benchmark import bench_current
    r = bench_current(20, None)
    parts = set(r["parts"])
    assert {"SKR", "SMRM", "LBS", "FK", "point refiner", "source refiner", "subsample",
            "swing after the rotation smoother"} <= parts
    assert all(r[k] > 0 for k in ("skr", "smrm", "fk_lbs", "step", "run_fps")) and r["blocks"] > 0


def test_benchmark_batch_forms_restore_the_runtime(demo_inputs):
    """The interleaved benchmark's whole-sequence forms (SKR's and the point refiners' batches in cache-sized
    parts, or each in one pass) both run and leave the runtime's settings as they were."""
    from nets.evaluation.benchmark import BATCH_FORMS, whole_forms
    from nets.runtime import Retargeter, networks, point_refine
    V, F, scans = demo_inputs
    before = networks.SUB_POINTS, point_refine.CHUNK
    r = Retargeter(V, F)
    lines = whole_forms(r, list(scans[:20]), reps=1)
    assert (networks.SUB_POINTS, point_refine.CHUNK) == before
    assert all(any(label in line for line in lines) for label, _, _ in BATCH_FORMS)
    # and both forms give the same retarget (float32 rounding): the form changes the speed alone
    parts = r.run(list(scans[:20]), vertices=False)
    try:
        networks.SUB_POINTS, point_refine.CHUNK = 10 ** 9, 64
        whole = r.run(list(scans[:20]), vertices=False)
    finally:
        networks.SUB_POINTS, point_refine.CHUNK = before
    for k in ("source_joints", "joints", "root"):
        assert_close(parts[k], whole[k], TOL, what=k)
