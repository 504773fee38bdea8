import numpy as np
import pytest

from nets.evaluation import metrics


def random_seq(seed=0, F=10, N=50):
    return np.random.default_rng(seed).normal(size=(F, N, 3))


def rotz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_shift_by_one_cm():
    x = random_seq()
    assert metrics.mpjpe(x + [0.01, 0, 0], x) == pytest.approx(0.01)
    assert metrics.acc_error(x + [0.01, 0, 0], x) == pytest.approx(0, abs=1e-12)


def test_pa_mpjpe_of_similar_copy_is_zero():
    x = random_seq(1)
    y = 1.7 * x @ rotz(0.8).T + [0.3, -2, 1]
    assert metrics.mpjpe(y, x) > 0.5
    assert metrics.pa_mpjpe(y, x) == pytest.approx(0, abs=1e-9)
    assert metrics.pa_acc_error(y, x) == pytest.approx(0, abs=1e-9)


def test_pa_does_not_reflect():
    x = random_seq(2)
    mirrored = x * [-1, 1, 1]
    assert metrics.pa_mpjpe(mirrored, x) > 0.1


def test_acc_hand_checked():
    x = np.zeros((3, 1, 3)); gt = np.zeros((3, 1, 3))
    x[1, 0, 0] = 1.0                     # a = x2 - 2 x1 + x0 = -2
    assert metrics.acc_error(x, gt) == pytest.approx(2.0)


def test_mdel_rigid_is_zero_and_scaled_is_not():
    x = random_seq(3, F=2, N=200)
    moved = x @ rotz(1.1).T + 5
    assert metrics.mdel(moved, x) == pytest.approx(0, abs=1e-9)
    assert metrics.mdel(1.1 * x, x) > 0.01


def test_score_files(tmp_path):
    x = random_seq(4)
    np.savez(tmp_path / "gt.npz", joints=x[:, :22], vertices=x)
    np.savez(tmp_path / "p.npz", joints=x[:, :22] + [0, 0.01, 0], vertices=x)
    s = metrics.score_files(tmp_path / "p.npz", tmp_path / "gt.npz")
    assert s["MPJPE"] == pytest.approx(0.01) and s["MPVD"] == 0
    assert "| p |" in metrics.table_row("p", s)
    with pytest.raises(ValueError):
        metrics.mpjpe(x, x[:, :3])
