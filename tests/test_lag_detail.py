"""nets.evaluation.lag_detail (what the lag smoother takes off the motion) against hand-checkable cases."""
import numpy as np

from nets.core.filters import LagSmoother
from nets.core.skeleton import MIRROR
from nets.evaluation.lag_detail import canonical_windows, measure, mirrored, ridge, scores, windows

LAG, WIDTH = 3, 1.5


def _skeleton(rng):
    j = rng.normal(0, 0.3, (22, 3))
    j[0] = 0
    j[1], j[2], j[16], j[17] = [0.1, 0, 0], [-0.1, 0, 0], [0.2, 0, 0.4], [-0.2, 0, 0.4]   # facing: left along +X
    return j


def _sequences(rng, n=6, T=40, wiggle=0.0):
    """n skeletons walking on quadratic paths (NaN after a random end); ``wiggle``: a fast sine on each joint
    (out of phase with the others)."""
    raw = np.full((n, T, 22, 3), np.nan)
    t = np.arange(T, dtype=np.float64)[:, None, None]
    for s in range(n):
        T_s = int(rng.integers(20, T + 1))
        path = np.stack([0.01 * t[..., 0] ** 2 / T, 0.03 * t[..., 0], 0 * t[..., 0]], -1)
        x = _skeleton(rng)[None] + path + wiggle * np.sin(2.5 * t + s + 0.7 * np.arange(22)[None, :, None])
        raw[s, :T_s] = x[:T_s]
    return raw


def test_windows_cover_the_frames_with_a_whole_window():
    rng = np.random.default_rng(0)
    raw = _sequences(rng)
    Xw, Yw, meta = windows(raw, raw, LAG)
    lengths = np.isfinite(raw).all((2, 3)).sum(1)
    assert len(Xw) == sum(T - 2 * LAG for T in lengths) == len(meta)
    s, t = meta[5]
    assert np.array_equal(Xw[5], raw[s, t - LAG:t + LAG + 1]) and np.isfinite(Xw).all()


def test_a_quadratic_motion_has_no_detail_and_a_fast_one_has():
    """The local quadratic fit keeps a quadratic path: no detail; a fast sine is what it takes off."""
    coef = LagSmoother(LAG, width=WIDTH).coefficients(LAG, LAG)
    rng = np.random.default_rng(1)
    smooth = _sequences(rng)
    c = canonical_windows(*windows(smooth, smooth, LAG)[:2], coef)
    assert np.abs(c["detail"]).max() < 1e-9 and np.abs(c["y"]).max() < 1e-9
    fast = _sequences(np.random.default_rng(1), wiggle=0.02)
    c = canonical_windows(*windows(fast, fast, LAG)[:2], coef)
    assert np.sqrt((c["detail"] ** 2).mean()) > 0.005


def test_canonical_frame_turns_and_scales_back():
    """y in the fitted skeleton's frame, turned back by R and scaled by size, is the detail in metres; in that
    frame the fitted skeleton faces with its left-right axis on +X and has an RMS joint distance of 1."""
    coef = LagSmoother(LAG, width=WIDTH).coefficients(LAG, LAG)
    raw = _sequences(np.random.default_rng(2), wiggle=0.02)
    c = canonical_windows(*windows(raw, raw, LAG)[:2], coef)
    assert np.allclose((c["y"] * c["size"]) @ c["R"], c["detail"])
    rel = ((c["fit"] - c["fit"][:, :1]) @ np.swapaxes(c["R"], 1, 2)) / c["size"]
    across = rel[:, 1] - rel[:, 2] + rel[:, 16] - rel[:, 17]
    assert (across[:, 0] > 0).all() and np.allclose(across[:, 1], 0, atol=1e-9)
    assert np.allclose(np.sqrt((rel ** 2).sum(-1).mean(-1)), 1)
    smooth = _sequences(np.random.default_rng(2))
    c = canonical_windows(*windows(smooth, smooth, LAG)[:2], coef)
    assert np.abs(c["x"][:, LAG]).max() < 1e-9       # a quadratic path: the middle reading is its own fit


def test_mirrored_twice_is_the_same_and_swaps_sides():
    a = np.random.default_rng(3).normal(size=(4, 22, 3))
    assert np.allclose(mirrored(mirrored(a)), a)
    m = mirrored(a)
    assert np.allclose(m[:, 1, 0], -a[:, MIRROR[1], 0]) and np.allclose(m[:, 1, 1:], a[:, MIRROR[1], 1:])


def test_ridge_recovers_a_linear_map():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(500, 6))
    W = rng.normal(size=(6, 2))
    M = ridge(X, X @ W + 0.5, 1e-9)
    assert np.allclose(M[:6], W, atol=1e-6) and np.allclose(M[6], 0.5, atol=1e-6)


def test_scores_true_detail_explains_everything_and_zero_nothing():
    coef = LagSmoother(LAG, width=WIDTH).coefficients(LAG, LAG)
    raw = _sequences(np.random.default_rng(5), wiggle=0.02)
    truth = raw.copy()
    Xw, Yw, meta = windows(raw + 0.0, truth, LAG)
    c = canonical_windows(Xw, Yw, coef)
    un, acc, err = scores(c, meta, c["y"])
    assert un == 0 and acc < 1e-9 and err < 1e-9
    un0, acc0, err0 = scores(c, meta, np.zeros_like(c["y"]))
    assert un0 == 1 and acc0 > 0.005


def test_measure_on_noise_free_readings_finds_the_detail():
    """Readings equal to the truth hold its detail exactly: the maps explain most of it (noisy ones would not)."""
    rng = np.random.default_rng(6)
    raw = _sequences(rng, n=30, wiggle=0.02)
    data = {"raw": raw, "truth": raw, "clip": np.arange(30) % 10}
    rows, counts = measure(data, LAG, WIDTH, epochs=2, hidden=16)
    names = [r[0] for r in rows]
    assert len(rows) == 4 and "ridge" in names[1] and "true detail" in names[3]
    assert rows[0][1] == 1.0 and rows[3][1] == 0.0
    assert rows[1][1] < 0.05          # a linear map from the window recovers the detail of exact readings
    assert counts["held_clips"] == 2 and counts["held"] > 0
