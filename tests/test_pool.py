"""The on-the-fly training pool (nets.engine.pool): held-out phenotypes, bodies in T-pose, and batches whose
scans, joints, weights and motion windows agree with the bodies and clips they were drawn from."""
import numpy as np
import pytest
import torch

from nets.core import kinematics as K
from nets.engine.bodies import EXTRA_TEST_BODIES, PHENOTYPES, TEST_BODIES
from nets.engine.pool import HELD_OUT, Pool, build_pool, sample_phenotypes


@pytest.fixture(scope="module")
def pool(shared):
    from nets.engine.dataset import concat_motions, motion
    return Pool(build_pool(16, 1000), concat_motions({c: motion(c) for c in ("02_01", "07_01", "08_01")}))


def bone_lengths(J):
    from nets.core.skeleton import PARENTS
    J = np.asarray(J, np.float64)
    return np.stack([np.linalg.norm(J[..., j, :] - J[..., p, :], axis=-1) for j, p in enumerate(PARENTS) if p >= 0], -1)


def test_phenotypes_cover_the_space_but_the_test_bodies():
    ph = np.array([[p[k] for k in PHENOTYPES] for p in sample_phenotypes(2000, np.random.default_rng(0))])
    assert ph.min() >= 0 and ph.max() <= 1
    assert ph[:, PHENOTYPES.index("age")].min() < 0.1 and ph[:, PHENOTYPES.index("age")].max() > 0.9
    held = np.array([[b[k] for k in PHENOTYPES] for b in {**TEST_BODIES, **EXTRA_TEST_BODIES}.values()])
    assert (np.abs(ph[:, None] - held[None]).max(-1) >= HELD_OUT).all()


def test_pool_bodies_are_t_poses(pool):
    V, R = pool.V.numpy(), pool.R.numpy()
    assert V.shape[0] == R.shape[0] == 16 and pool.W.shape == (V.shape[1], 22)
    assert np.allclose(V[:, :, 2].min(1), 0, atol=1e-5)                 # feet on the floor
    assert np.abs(R[:, 0, :2]).max() < 1e-5                              # pelvis above the origin
    assert np.allclose(pool.W.sum(1).numpy(), 1, atol=1e-5)
    q = torch.zeros(2, 22, 4)
    q[..., 0] = 1
    verts, J = pool.pose(torch.tensor([0, 5]), q, pool.R[[0, 5], 0])    # identity: the rest bodies
    assert torch.allclose(verts, pool.V[[0, 5]], atol=1e-5) and torch.allclose(J, pool.R[[0, 5]], atol=1e-6)


def test_skr_batch_scans_belong_to_their_joints(pool):
    g = torch.Generator().manual_seed(0)
    pts, J = pool.skr_batch(6, 512, g, tpose=1.0, partial=0.0, noise=0.0)
    assert pts.shape == (6, 512, 3) and J.shape == (6, 22, 3)
    again = pool.skr_batch(6, 512, torch.Generator().manual_seed(0), tpose=1.0, partial=0.0, noise=0.0)
    assert torch.equal(again[0], pts) and torch.equal(again[1], J)
    R, V = pool.R.numpy().astype(np.float64), pool.V.numpy()
    for p, j in zip(pts.numpy().astype(np.float64), J.numpy().astype(np.float64)):
        # a T-pose turned about Z and moved on the floor: find the body by its joint heights, undo the turn
        b = int(np.argmin(np.abs(R[:, :, 2] - j[None, :, 2]).max(1)))
        assert np.abs(R[b, :, 2] - j[:, 2]).max() < 1e-4
        a, c = j[:, :2] - j[:, :2].mean(0), R[b, :, :2] - R[b, :, :2].mean(0)
        ang = np.arctan2((a[:, 0] * c[:, 1] - a[:, 1] * c[:, 0]).sum(), (a * c).sum())
        rz = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
        assert np.abs(a @ rz.T - c).max() < 1e-4
        back = np.concatenate([(p[:, :2] - j[:, :2].mean(0)) @ rz.T + R[b, :, :2].mean(0), p[:, 2:]], 1)
        d = torch.cdist(torch.from_numpy(back), torch.from_numpy(V[b]).double()).min(1).values
        assert d.max() < 0.03                          # on the body's surface (as dense as its mesh)
    # posed, partial and noisy scans: any pool body's bone lengths, points around the skeleton
    pts, J = pool.skr_batch(8, 400, g)
    bl, rl = bone_lengths(J.numpy()), bone_lengths(R)
    assert (np.abs(bl[:, None] - rl[None]).max(-1).min(1) < 1e-4).all()
    assert (torch.cdist(pts, J).min(-1).values < 0.35).all()


def test_skin_batch_points_weights_and_poses_agree(pool):
    g = torch.Generator().manual_seed(1)
    P, Wt, R, q, posed = pool.skin_batch(3, 300, 2, g)
    assert P.shape == (3, 300, 3) and Wt.shape == (3, 300, 22) and R.shape == (3, 22, 3)
    assert q.shape == (3, 2, 22, 4) and posed.shape == (3, 2, 300, 3)
    assert torch.allclose(Wt.sum(-1), torch.ones(3, 300), atol=1e-5) and (Wt >= 0).all()
    for i in range(3):
        b = int((pool.R - R[i]).abs().amax((1, 2)).argmin())
        assert torch.allclose(pool.R[b], R[i])
        d = torch.cdist(P[i], pool.V[b]).min(1).values
        assert d.max() < 0.03                          # T-pose points on the body
        # posed in place with the true weights: numpy FK + LBS from the returned pieces
        Rn = R[i].numpy()
        Jn, Gn = K.forward_kinematics(q[i].numpy(), np.tile(Rn[0], (2, 1)), Rn)
        ref = K.linear_blend_skinning(P[i].numpy(), Wt[i].numpy(), Gn, Jn, Rn)
        assert np.abs(ref - posed[i].numpy()).max() < 1e-4


def test_windows_are_contiguous_frames_of_one_clip(pool):
    g = torch.Generator().manual_seed(2)
    q, root, a, b = pool.windows(5, 20, g)
    assert q.shape == (5, 21, 22, 4) and root.shape == (5, 21, 3)
    assert (a != b).all() and a.max() < len(pool) and b.max() < len(pool)
    starts = pool.clip_start
    for i in range(5):
        # joints below the pelvis are not turned by the window's random yaw: find the frames by them
        hit = np.nonzero((pool.q[:, 1:] - q[i, 0, 1:]).abs().amax((1, 2)).numpy() < 1e-6)[0]
        assert len(hit) >= 1
        f = int(hit[0])
        assert torch.allclose(pool.q[f:f + 21, 1:], q[i, :, 1:])
        clip = np.searchsorted(starts, f, side="right") - 1
        assert f + 21 <= starts[clip + 1]               # does not run into the next clip
        # the yaw: one turn about Z for the whole window, on the root rotation and the root path alike
        from nets.models import rotations as rot
        yaw = rot.multiply(q[i, :, 0], rot.conjugate(pool.q[f:f + 21, 0]))
        assert torch.allclose(rot.canonical(yaw), rot.canonical(yaw[:1]).expand_as(yaw), atol=1e-5)
        assert torch.allclose(yaw[:, 1:3], torch.zeros(21, 2), atol=1e-5)
        assert torch.allclose(rot.apply(yaw[:1], pool.root[f:f + 21]), root[i], atol=1e-5)


def test_corner_phenotypes_favour_the_extremes_and_keep_the_test_bodies_out():
    uni = np.array([[p[k] for k in PHENOTYPES] for p in sample_phenotypes(3000, np.random.default_rng(0))])
    cor = np.array([[p[k] for k in PHENOTYPES] for p in sample_phenotypes(3000, np.random.default_rng(0), corners=True)])
    edge = lambda a: ((a < 0.1) | (a > 0.9)).mean()
    assert edge(uni) < 0.25 and edge(cor) > 0.35     # arcsine law: about 41 % of draws within 0.1 of an end
    assert 0.4 < cor.mean() < 0.6 and cor.min() >= 0 and cor.max() <= 1
    held = np.array([[b[k] for k in PHENOTYPES] for b in {**TEST_BODIES, **EXTRA_TEST_BODIES}.values()])
    assert not (np.abs(cor[:, None] - held[None]).max(-1) < HELD_OUT).any()


def test_bend_legs_bends_the_knees_as_the_crouched_cases_do(pool, mid_body):
    """The training scans' bent legs (pool.bend_legs) are the crouched validation cases' (dataset.bent_legs):
    the same rotations; the knee turned by the angle asked (the thigh-shin angle grows by it), and a scan batch
    with ``bend`` keeps its joints on the pool's bones while some knees bend more than any unbent scan's."""
    from nets.engine.dataset import bent_legs
    from nets.engine.pool import bend_legs
    q = pool.q[:40]
    ours = bend_legs(q, torch.full((40,), 35.0)).numpy()
    theirs, _ = bent_legs(q.numpy(), pool.root[:40].numpy(), mid_body, 35.0)
    assert np.allclose(ours, theirs, atol=1e-6)
    angle = lambda J: np.degrees(np.arccos(np.clip((np.asarray(J[:, 1] - J[:, 4]) * np.asarray(J[:, 7] - J[:, 4]))
                                                   .sum(-1) / np.linalg.norm(J[:, 1] - J[:, 4], axis=-1)
                                                   / np.linalg.norm(J[:, 7] - J[:, 4], axis=-1), -1, 1)))
    b, zero, rest = torch.zeros(40, dtype=torch.long), torch.zeros(40, 3), torch.zeros(40, 22, 4)
    rest[..., 0] = 1
    straight = angle(pool.pose(b, rest, zero)[1].numpy())
    bent = angle(pool.pose(b, bend_legs(rest, torch.full((40,), 30.0)), zero)[1].numpy())
    assert np.allclose(straight - bent, 30.0, atol=0.01)      # the knee's inner angle closes by 30 degrees
    g = torch.Generator().manual_seed(3)
    pts, J = pool.skr_batch(64, 256, g, tpose=0.0, bend=1.0)
    bl, rl = bone_lengths(J.numpy()), bone_lengths(pool.R.numpy())
    assert (np.abs(bl[:, None] - rl[None]).max(-1).min(1) < 1e-4).all()
    up = angle(pool.skr_batch(64, 256, torch.Generator().manual_seed(3), tpose=0.0)[1].numpy())
    assert angle(J.numpy()).min() < up.min() - 5


def test_tilt_turns_whole_bodies_over_and_keeps_their_bones(pool):
    """``tilt`` 1: every posed scan's body turned about a horizontal axis through the pelvis by up to half a
    turn, so some come out upside down (head below the pelvis), which no upright scan of the pool does; the
    joints stay on the pool's bones, the scan's points move with them (the cloud's centroid near the joints'), and
    T-poses stay upright."""
    up = lambda J: np.asarray(J[:, 15, 2] - J[:, 0, 2])          # head above the pelvis
    g = torch.Generator().manual_seed(5)
    pts, J = pool.skr_batch(64, 256, g, tpose=0.0, tilt=1.0)
    plain = pool.skr_batch(64, 256, torch.Generator().manual_seed(5), tpose=0.0)[1]
    assert up(plain).min() > 0 and (up(J) < 0).sum() >= 10
    bl, rl = bone_lengths(J.numpy()), bone_lengths(pool.R.numpy())
    assert (np.abs(bl[:, None] - rl[None]).max(-1).min(1) < 1e-4).all()
    assert (np.linalg.norm(pts.mean(1) - J.mean(1), axis=-1) < 0.25).all()
    # T-poses (the target path) are never turned over: with tpose 1 and tilt 1 every body stands upright
    Jt = pool.skr_batch(32, 256, torch.Generator().manual_seed(6), tpose=1.0, tilt=1.0)[1]
    assert (up(Jt) > 0.2).all() and np.allclose(np.asarray(Jt[:, 15, :2] - Jt[:, 0, :2]), 0, atol=0.06)


def test_skr_check_scans_ranks_a_trained_skr_above_an_untrained_one(tmp_path, monkeypatch):
    """``skr_check --scans`` reads each SKR weight file on the same fresh validation scans, upright and with the
    legs bent: the shipped SKR within a few centimetres on both, an untrained one of the same config far off."""
    import json
    from safetensors import safe_open
    from nets.core.config import SKRConfig
    from nets.evaluation import skr_check
    from nets.models.skr import SKR
    from nets.training.train import save_weights
    shipped = skr_check.Path("nets/weights/compact/skr.safetensors")
    with safe_open(str(shipped), framework="pt") as f:
        cfg = json.loads(f.metadata()["config"])
    torch.manual_seed(0)
    save_weights(SKR(SKRConfig(**cfg)), tmp_path / "untrained.safetensors", "compact")
    monkeypatch.setattr(skr_check, "SCAN_BATCHES", 1)
    out = tmp_path / "scans.md"
    skr_check.main(["--scans", str(shipped), str(tmp_path / "untrained.safetensors"), "--out", str(out)])
    rows = [l.split("|") for l in out.read_text().splitlines() if l.startswith("| `")]
    (up, bent, over), (up0, bent0, over0) = [(float(r[2]), float(r[3]), float(r[4])) for r in rows]
    assert up < 0.05 and bent < 0.07 and up < bent and np.isfinite(over) and over > up
    assert up0 > 3 * up and bent0 > 2 * bent and over0 > 0.2        # (the turned-over kind: a figure, no bound)


def test_windows_at_a_stride_take_every_other_frame_of_one_clip(pool):
    """stride 2: each window is every second frame of one clip (the motion played twice as fast), inside it."""
    g = torch.Generator().manual_seed(3)
    q, root, a, b = pool.windows(4, 10, g, stride=2)
    assert q.shape == (4, 11, 22, 4) and root.shape == (4, 11, 3)
    starts = pool.clip_start
    for i in range(4):
        hit = np.nonzero((pool.q[:, 1:] - q[i, 0, 1:]).abs().amax((1, 2)).numpy() < 1e-6)[0]
        assert len(hit) >= 1
        f = int(hit[0])
        assert torch.allclose(pool.q[f:f + 21:2, 1:], q[i, :, 1:])
        assert not torch.allclose(pool.q[f:f + 11, 1:], q[i, :, 1:])     # not the clip's consecutive frames
        clip = np.searchsorted(starts, f, side="right") - 1
        assert f + 21 <= starts[clip + 1]
    with pytest.raises(ValueError, match="stride"):
        pool.windows(2, 10, g, stride=0)
    with pytest.raises(ValueError, match="no clip is longer"):
        pool.windows(2, 10 ** 6, g, stride=2)
