import math

import numpy as np
import pytest
import torch

from nets.models import rotations as R
from nets.models.kinematics import forward_kinematics, linear_blend_skinning, pose_body
from nets.core.skeleton import PARENTS, JOINT_NAMES, descendants, collapse_weights


def rest_skeleton(dtype=torch.float64):
    g = torch.Generator().manual_seed(0)
    return torch.randn(22, 3, generator=g, dtype=dtype)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_identity_reproduces_rest(dtype):
    Rj = rest_skeleton(dtype)
    pts = torch.randn(500, 3, dtype=dtype)
    w = torch.softmax(torch.randn(500, 22, dtype=dtype), -1)
    v, j = pose_body(pts, w, Rj, R.identity(3, 22, dtype=dtype), Rj[0].expand(3, 3))
    assert torch.allclose(j, Rj.expand(3, 22, 3), atol=1e-6)
    assert torch.allclose(v, pts.expand(3, 500, 3), atol=1e-5)


def test_fk_elbow_quarter_turn_moves_only_the_wrist():
    # T-pose-like arm: shoulder (16) at x=0.2, elbow (18) at 0.45, wrist (20) at 0.7
    Rj = torch.zeros(22, 3, dtype=torch.float64)
    Rj[16] = torch.tensor([0.2, 0, 1.3]); Rj[18] = torch.tensor([0.45, 0, 1.3]); Rj[20] = torch.tensor([0.7, 0, 1.3])
    q = R.identity(22, dtype=torch.float64)
    q[18] = R.from_axis_angle(torch.tensor([0.0, 0, 1.0], dtype=torch.float64), torch.tensor(math.pi / 2, dtype=torch.float64))
    j, G = forward_kinematics(q, Rj[0], Rj)
    # the forearm (0.25 m along +X) now points along +Y
    assert torch.allclose(j[20], torch.tensor([0.45, 0.25, 1.3], dtype=torch.float64), atol=1e-12)
    moved = (j - Rj).norm(dim=-1) > 1e-9
    assert moved.nonzero().flatten().tolist() == [20]
    assert torch.allclose(G[20], q[18])


def test_fk_root_rotation_moves_everything_and_translation_shifts():
    Rj = rest_skeleton()
    q = R.identity(22, dtype=torch.float64)
    q[0] = R.from_axis_angle(torch.tensor([0.0, 0, 1.0], dtype=torch.float64), torch.tensor(math.pi, dtype=torch.float64))
    root = Rj[0] + torch.tensor([1.0, 2.0, 0.0], dtype=torch.float64)
    j, _ = forward_kinematics(q, root, Rj)
    d = Rj - Rj[0]
    expect = root + torch.stack([-d[:, 0], -d[:, 1], d[:, 2]], -1)   # half turn about Z
    assert torch.allclose(j, expect, atol=1e-12)


def test_lbs_one_hot_weights_is_rigid_per_part():
    Rj = rest_skeleton()
    g = torch.Generator().manual_seed(2)
    q = R.normalize(torch.randn(22, 4, generator=g, dtype=torch.float64))
    root = torch.randn(3, generator=g, dtype=torch.float64)
    part = torch.randint(0, 22, (300,), generator=g)
    pts = torch.randn(300, 3, generator=g, dtype=torch.float64)
    w = torch.nn.functional.one_hot(part, 22).double()
    j, G = forward_kinematics(q, root, Rj)
    v = linear_blend_skinning(pts, w, G, j, Rj)
    for p in part.unique().tolist():
        m = part == p
        # rigid: v = G_p (x - R_p) + j_p, so distances inside a part are kept
        assert torch.allclose(v[m], R.apply(G[p], pts[m] - Rj[p]) + j[p], atol=1e-10)
        a, b = pts[m], v[m]
        assert torch.allclose(torch.cdist(a, a), torch.cdist(b, b), atol=1e-9)


def test_fk_refuses_children_before_parents():
    bad = list(PARENTS)
    bad[1] = 5
    with pytest.raises(ValueError):
        forward_kinematics(R.identity(22), torch.zeros(3), torch.zeros(22, 3), parents=bad)


def test_skeleton_table():
    assert len(JOINT_NAMES) == 22 and JOINT_NAMES[20] == "left_wrist" and PARENTS[20] == 18
    assert set(descendants(13)) == {16, 18, 20}
    w = np.zeros((2, 3)); w[0] = [0.5, 0.5, 0]; w[1] = [0, 0.2, 0.8]
    c = collapse_weights(w, ["LHipJoint", "Hips", "LeftHandIndex1"])
    assert c[0, 0] == pytest.approx(1.0) and c[1, 20] == pytest.approx(0.8)


# the same hand-checked properties for the numpy core (what the runtime and Blender use)

def test_numpy_fk_identity_reproduces_rest_and_elbow_quarter_turn():
    from nets.core import kinematics as K, quat
    Rj = np.zeros((22, 3))
    Rj[16], Rj[18], Rj[20] = [0.2, 0, 1.3], [0.45, 0, 1.3], [0.7, 0, 1.3]
    q = quat.identity(1, 22, dtype=np.float64)
    j, G = K.forward_kinematics(q, Rj[None, 0], Rj)
    assert np.allclose(j[0], Rj) and np.allclose(G, np.eye(3))          # global rotations as matrices
    q[0, 18] = quat.yaw(np.pi / 2)                       # a quarter turn about +Z at the elbow
    j, G = K.forward_kinematics(q, Rj[None, 0], Rj)
    assert np.allclose(j[0, 20], [0.45, 0.25, 1.3], atol=1e-12)
    assert np.nonzero(np.linalg.norm(j[0] - Rj, axis=-1) > 1e-9)[0].tolist() == [20]
    with pytest.raises(ValueError):
        K.forward_kinematics(q, Rj[None, 0], Rj, parents=[-1, 5] + list(PARENTS[2:]))


def test_numpy_lbs_one_hot_is_rigid_and_sparse_equals_dense():
    from nets.core import kinematics as K, quat
    g = np.random.default_rng(2)
    Rj = g.normal(size=(22, 3))
    q = quat.normalize(g.normal(size=(3, 22, 4)))
    root = g.normal(size=(3, 3))
    part = g.integers(0, 22, 300)
    pts = g.normal(size=(300, 3))
    j, G = K.forward_kinematics(q, root, Rj)
    assert np.allclose(G @ np.swapaxes(G, -1, -2), np.eye(3)) and np.allclose(np.linalg.det(G), 1)
    v = K.linear_blend_skinning(pts, np.eye(22)[part], G, j, Rj)
    for p in np.unique(part):
        m = part == p
        assert np.allclose(v[:, m], (pts[m] - Rj[p]) @ np.swapaxes(G[:, None, p], -1, -2)[:, 0] + j[:, None, p], atol=1e-5)
    # weights with at most 4 influences: the sparse form is the dense product
    W = g.random((300, 22)) * (g.random((300, 22)) < 0.15)
    W[np.arange(300), part] += 0.1
    W = np.where(W >= np.sort(W, 1)[:, -4:-3], W, 0)
    W /= W.sum(1, keepdims=True)
    idx, w = K.sparse_weights(W)
    assert idx.shape == w.shape == (300, 4) and np.allclose(w.sum(1), 1, atol=1e-6)
    assert np.allclose(K.linear_blend_skinning(pts, (idx, w), G, j, Rj),
                       K.linear_blend_skinning(pts, W, G, j, Rj), atol=1e-5)

    # the skinning basis (the runtime's LBS): its blend is the same LBS, its lowest the blend's lowest z
    B = K.SkinningBasis(pts, W)
    v = K.linear_blend_skinning(pts, W, G, j, Rj)
    assert np.allclose(B.blend(G, j, Rj), v, atol=1e-4)
    assert np.allclose(B.lowest(G, j, Rj), v[..., 2].min(1), atol=1e-4)


def test_lowest_vertex_hand_case():
    """One bone's rigid points (0, 0, -1) and (0, 0, 2) about a joint at the origin, raised 5 m: as they
    rest the lowest is at 4; turned half a turn about x, at 3."""
    from nets.core import kinematics as K
    pts, W = np.array([[0.0, 0, -1], [0, 0, 2]]), np.zeros((2, 22))
    W[:, 0] = 1
    B, rest = K.SkinningBasis(pts, W), np.zeros((22, 3))
    G = np.tile(np.eye(3), (2, 22, 1, 1))
    G[1] = np.diag([1.0, -1, -1])
    J = np.tile([0.0, 0, 5], (2, 22, 1))
    assert np.allclose(B.lowest(G, J, rest), [4, 3])


def test_swing_matrix_hand_cases_and_quaternion_twin():
    from nets.core import quat
    from nets.core.ik import swing
    # X to Y: a quarter turn about +Z
    assert np.allclose(swing(np.array([1.0, 0, 0]), np.array([0, 2.0, 0])), [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    # the same direction: identity; opposite: half a turn that takes u to -u
    assert np.allclose(swing(np.array([0, 0, 3.0]), np.array([0, 0, 1.0])), np.eye(3))
    R = swing(np.array([0, 0, 1.0]), np.array([0, 0, -1.0]))
    assert np.allclose(R @ [0, 0, 1], [0, 0, -1]) and np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1)
    g = np.random.default_rng(4)
    u, v = g.normal(size=(100, 3)), g.normal(size=(100, 3))
    R = swing(u, v)
    assert np.allclose((R @ u[..., None])[..., 0], v / np.linalg.norm(v, axis=1, keepdims=True) *
                       np.linalg.norm(u, axis=1, keepdims=True))
    assert np.allclose(R, quat.to_matrix(quat.between(u, v)), atol=1e-12)
    # the axis u x v is left where it is (the smallest rotation)
    a = np.cross(u, v)
    assert np.allclose((R @ a[..., None])[..., 0], a)


def test_quaternion_power_hand_cases():
    from nets.core import quat
    q = quat.yaw(np.pi / 2).astype(np.float64)                 # a quarter turn about +Z
    assert np.allclose(quat.power(q, 0.5), quat.yaw(np.pi / 4))
    assert np.allclose(quat.power(q, 0), [1, 0, 0, 0]) and np.allclose(quat.power(q, 1), q)
    assert np.allclose(quat.power(-q, 1), q)                  # -q is the same rotation: the short way round
    g = np.random.default_rng(5)
    r = quat.normalize(g.normal(size=(50, 4)))
    h = quat.power(r, 0.5)
    assert np.allclose(quat.canonical(quat.multiply(h, h)), quat.canonical(r), atol=1e-12)


def test_swing_correction_puts_joints_on_the_observed_and_keeps_twist():
    """Joints from true rotations; rotations perturbed by (a) a twist about each bone and (b) random
    turns: with weight 1 the correction leaves (a) as it is (the bones already point the right way) and
    brings (b)'s joints exactly onto the observed; with weight 0 it changes nothing, and with 0.5 the
    joint error falls between."""
    from nets.core import kinematics as K, quat
    from nets.core.ik import CHILDREN, correct_swing
    g = np.random.default_rng(6)
    Rj = g.normal(size=(22, 3))                                # any skeleton: bones of non-zero length
    q = quat.normalize(quat.identity(4, 22, dtype=np.float64) + g.normal(0, 0.2, (4, 22, 4)))
    root = g.normal(size=(4, 3))
    J, G = K.forward_kinematics(q, root, Rj)
    # (a) a twist T about each one-child joint's bone to its child c, in the joint's own frame, undone in
    # the child's (L_j -> L_j T, L_c -> T^-1 L_c: the bone to c points where it did, and so do c's own);
    # leaves: any turn
    tw = q.copy()
    for j in range(22):
        if len(CHILDREN[j]) == 1:
            c = CHILDREN[j][0]
            axis = Rj[c] - Rj[j]
            t = np.broadcast_to(np.concatenate([[np.cos(0.3)], np.sin(0.3) * axis / np.linalg.norm(axis)]), (4, 4))
            tw[:, j] = quat.multiply(tw[:, j], t)
            tw[:, c] = quat.multiply(quat.conjugate(t), tw[:, c])
        elif not CHILDREN[j]:
            tw[:, j] = quat.normalize(q[:, j] + g.normal(0, 0.3, (4, 4)))
    Jt, _ = K.forward_kinematics(tw, root, Rj)
    assert np.allclose(Jt, J, atol=1e-9)                       # the twists moved no joint
    kept = correct_swing(tw, J, Rj, 1.0)
    assert np.allclose(quat.canonical(kept), quat.canonical(tw), atol=1e-6)
    # (b) random turns everywhere: weight 1 puts every joint back, 0 changes nothing, 0.5 goes part way
    bad = quat.normalize(q + g.normal(0, 0.3, q.shape))
    err = {}
    for w in (0.0, 0.5, 1.0):
        Jc, _ = K.forward_kinematics(correct_swing(bad, J, Rj, w), root, Rj)
        err[w] = np.linalg.norm(Jc - J, axis=-1).mean()
    assert err[1.0] < 1e-5 and err[0.0] > 0.05 and err[1.0] < err[0.5] < err[0.0], err
    assert correct_swing(bad, J, Rj, 0.0) is bad


def test_swing_correction_of_float32_rotations_equals_float64():
    """The runtime hands correct_swing SMRM's float32 rotations, whose matrices are rotations only to ~1e-7; the
    swing divides by 1 + u.v, which near an opposite bone amplifies a direction u that is not of unit length.
    Over 2,000 random frames (many bones far from their observed direction) the result must match that of the
    same rotations normalised in float64 (it did not, up to 0.2 rad, with the turned direction left
    unnormalised)."""
    from nets.core import quat
    from nets.core.ik import PARENTS, correct_swing
    g = np.random.default_rng(0)

    def skeleton(*shape):
        J = np.zeros(shape + (22, 3))
        for j, p in enumerate(PARENTS):
            if p >= 0:
                J[..., j, :] = J[..., p, :] + g.normal(size=shape + (3,)) * 0.2
        return J
    q32 = quat.normalize(g.normal(size=(2000, 22, 4))).astype(np.float32)
    J, R = skeleton(2000), skeleton()
    q64 = quat.normalize(q32.astype(np.float64))
    for w in (1.0, 0.2):
        a, b = correct_swing(q32, J, R, w), correct_swing(q64, J, R, w)
        angle = 2 * np.arccos(np.clip(np.abs((a.astype(np.float64) * b).sum(-1)), 0, 1))
        assert angle.max() < 2e-3, (w, angle.max())
