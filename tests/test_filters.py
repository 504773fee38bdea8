"""The runtime's smoothers (nets.core.filters) against hand-checkable cases."""
import numpy as np
import pytest

from nets.core.filters import LagSmoother, RootFilter


def test_lag_zero_passes_frames_through_at_once():
    s = LagSmoother(0)
    x = np.arange(12, dtype=np.float32).reshape(4, 3)
    assert np.array_equal(s.push(x[:1]), x[:1])
    assert np.array_equal(s.push(x[1:]), x[1:])
    assert s.flush().shape[0] == 0


@pytest.mark.parametrize("lag", [1, 3, 5])
def test_quadratic_trajectory_unchanged_to_the_ends(lag):
    """A local quadratic fit reproduces a quadratic exactly: no lag, at the first and last frames too."""
    t = np.arange(25, dtype=np.float64)
    x = np.stack([0.5 * t ** 2 - 3 * t + 1, 2 * t, np.full_like(t, 7.0)], -1)[:, None]   # (T, 1, 3)
    y = LagSmoother(lag).run(x)
    assert y.shape == x.shape
    assert np.abs(y - x).max() < 1e-3 * np.abs(x).max()


def test_interior_weights_symmetric_and_sum_to_one():
    s = LagSmoother(4)
    c = s.coefficients(4, 4)
    assert c.shape == (9,) and abs(c.sum() - 1) < 1e-9 and np.allclose(c, c[::-1])
    assert c[4] == c.max()       # the frame itself weighs most
    one_sided = s.coefficients(0, 4)
    assert abs(one_sided.sum() - 1) < 1e-9


def test_stream_equals_whole_and_emits_after_the_lag():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(30, 22, 3)).astype(np.float32)
    whole = LagSmoother(3).run(x)
    s = LagSmoother(3)
    counts, parts = [], []
    for i in range(0, 30, 7):          # uneven chunks
        parts.append(s.push(x[i:i + 7]))
        counts.append(len(parts[-1]))
    parts.append(s.flush())
    assert counts == [4, 7, 7, 7, 2] and len(parts[-1]) == 3
    assert np.allclose(np.concatenate(parts), whole, atol=1e-6)
    assert len(s.buf) <= 2 * 3 + 1     # the stream keeps only the frames a window still needs


def test_white_noise_is_reduced():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2000, 3))
    y = LagSmoother(5).run(x)
    assert y[10:-10].std() < 0.6 * x.std()


def test_width_sets_the_weights():
    """The Gaussian's width: lag / 2 + 1 / 2 frames by default; a narrower one weighs the frame itself more
    and its far neighbours less, and a quadratic still passes unchanged."""
    c = LagSmoother(8).coefficients(8, 8)
    assert np.allclose(c, LagSmoother(8, width=4.5).coefficients(8, 8))
    narrow = LagSmoother(8, width=3.0).coefficients(8, 8)
    assert narrow[8] > c[8] and abs(narrow[0]) < abs(c[0])     # the far frames count for less
    t = np.arange(30, dtype=np.float64)
    x = np.stack([0.2 * t ** 2 - t, 3 * t, np.ones_like(t)], -1)
    for w in (0.5, 3.0):        # the ends' one-sided windows too
        assert np.abs(LagSmoother(8, width=w).run(x) - x).max() < 1e-3 * np.abs(x).max()


def test_bad_lag_or_width_refused():
    with pytest.raises(ValueError):
        LagSmoother(-1)
    for bad in (0, 0.3, -1, 101):
        with pytest.raises(ValueError, match="width"):
            LagSmoother(3, width=bad)


def test_root_filter_follows_constant_velocity_without_lag():
    f = RootFilter(0.5, 0.2)
    t = np.arange(60, dtype=np.float64)
    x = np.stack([0.1 * t, np.zeros_like(t), np.ones_like(t)], -1)
    y = f.run(x)
    assert np.abs(y[-1] - x[-1]).max() < 1e-3
