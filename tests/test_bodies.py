import numpy as np
import pytest

from nets.engine import bodies
from nets.engine.bodies import ADULT_RANGE, EXTRA_TEST_BODIES, TEST_BODIES, Body, sample_phenotypes, save_cached
from nets.core.skeleton import LIMB_DIRECTIONS, JOINT_NAMES


def test_reference_tpose(mid_body, shared):
    ref = np.load(shared / "vectors" / "anny_mid_tpose.npz")
    assert mid_body.vertices.shape[0] == int(ref["vertex_count"])
    assert np.linalg.norm(mid_body.rest_joints - ref["rest_joints"], axis=1).max() < 0.02
    assert mid_body.stature == pytest.approx(float(ref["stature"]), abs=1e-3)
    assert mid_body.pelvis_height == pytest.approx(float(ref["rest_joints"][0, 2]), abs=1e-3)


def test_tpose_conventions(mid_body):
    J = mid_body.rest_joints
    assert mid_body.vertices[:, 2].min() == pytest.approx(0, abs=1e-6)        # feet on z = 0
    assert np.abs(J[0, :2]).max() < 1e-6                                       # pelvis above the origin
    assert J[JOINT_NAMES.index("left_wrist"), 0] > 0.5                         # left is +X
    assert J[JOINT_NAMES.index("left_foot"), 1] < J[JOINT_NAMES.index("left_ankle"), 1]  # toes to -Y
    for name, (child, d) in LIMB_DIRECTIONS.items():
        seg = J[JOINT_NAMES.index(child)] - J[JOINT_NAMES.index(name)]
        assert np.allclose(seg / np.linalg.norm(seg), d, atol=1e-5), name
    assert np.allclose(mid_body.weights.sum(1), 1, atol=1e-5)


def test_save_load_round_trip(mid_body, tmp_path):
    mid_body.save(tmp_path / "b.npz")
    b = Body.load(tmp_path / "b.npz")
    assert np.array_equal(b.vertices, mid_body.vertices) and b.phenotype == mid_body.phenotype


def test_cache_file_is_written_whole_or_not_at_all(tmp_path, monkeypatch):
    f = tmp_path / "c" / "clip.npz"
    save_cached(f, a=np.arange(3))                  # makes the folder
    real = np.savez

    def dies_half_way(path, **arrays):              # a process killed (or a disk full) mid-write
        real(path, **arrays)
        with open(path, "r+b") as fh:
            fh.truncate(20)
        raise OSError("no space left on device")

    monkeypatch.setattr(bodies.np, "savez", dies_half_way)
    with pytest.raises(OSError):
        save_cached(f, a=np.arange(5))
    with np.load(f) as d:                           # the file that was there is untouched, whole
        assert d["a"].tolist() == [0, 1, 2]
    assert [p.name for p in f.parent.iterdir()] == ["clip.npz"]     # and no partial file is left beside it


def test_test_bodies_outside_training_range():
    for p in list(TEST_BODIES.values()):
        outside = [k for k, (lo, hi) in ADULT_RANGE.items() if not lo <= p[k] <= hi]
        assert len(outside) >= 3
    for p in EXTRA_TEST_BODIES.values():
        assert not ADULT_RANGE["age"][0] <= p["age"] <= ADULT_RANGE["age"][1]
    rng = np.random.default_rng(0)
    for p in sample_phenotypes(50, rng):
        assert all(lo <= p[k] <= hi for k, (lo, hi) in ADULT_RANGE.items())
