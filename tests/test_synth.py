import numpy as np
import pytest

from nets.engine.synth import ScanConfig, pose_sequence, retarget_root, synthesize_scan, transfer_root, sample_surface


def test_two_scans_share_no_vertex_order(mid_body):
    rng = np.random.default_rng(0)
    a = synthesize_scan(mid_body.vertices, mid_body.faces, rng)
    b = synthesize_scan(mid_body.vertices, mid_body.faces, rng)
    assert a.shape == b.shape == (2048, 3)
    # fresh samples: no point of a appears in b
    d = np.linalg.norm(a[:200, None] - b[None], axis=-1).min(1)
    assert (d > 1e-6).all()


def test_scan_options(mid_body):
    rng = np.random.default_rng(1)
    pts = synthesize_scan(mid_body.vertices, mid_body.faces, rng, ScanConfig(points=(1000, 1500)))
    assert 1000 <= len(pts) <= 1500
    part = synthesize_scan(mid_body.vertices, mid_body.faces, rng, ScanConfig(points=(1000, 1000), dropout_cameras=1))
    assert 0 < len(part) <= 1000
    from scipy.spatial import cKDTree
    tree = cKDTree(mid_body.vertices)
    clean = synthesize_scan(mid_body.vertices, mid_body.faces, np.random.default_rng(5))
    noisy = synthesize_scan(mid_body.vertices, mid_body.faces, np.random.default_rng(5), ScanConfig(noise=0.02))
    # 2 cm Gaussian noise moves the points well off the surface
    assert tree.query(noisy)[0].mean() > tree.query(clean)[0].mean() + 0.008


def test_surface_samples_lie_on_the_mesh():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    pts = sample_surface(v, np.array([[0, 1, 2]]), 500, np.random.default_rng(0))
    assert np.allclose(pts[:, 2], 0) and (pts[:, :2] >= -1e-6).all() and (pts[:, :2].sum(1) <= 1 + 1e-6).all()


def test_ground_truth_rule_scales_root_by_pelvis_height_ratio(mid_body):
    ra = np.array([[0.1, 2.0, 0.9], [0.3, 1.0, 0.95]], np.float32)
    rest_a = np.zeros((22, 3)); rest_a[0, 2] = 0.9
    rest_b = np.zeros((22, 3)); rest_b[0, 2] = 1.8
    assert np.allclose(transfer_root(ra, rest_a, rest_b), 2 * ra)
    assert np.allclose(retarget_root(np.array([[0, 0, 1.0]]), mid_body)[0, 2], mid_body.pelvis_height)


def test_pose_sequence_identity_is_rest(mid_body):
    q = np.zeros((2, 22, 4), np.float32); q[..., 0] = 1
    seq = pose_sequence(mid_body, q, np.tile(mid_body.rest_joints[0], (2, 1)))
    assert np.abs(seq.vertices - mid_body.vertices).max() < 1e-5
    assert np.abs(seq.joints - mid_body.rest_joints).max() < 1e-6
