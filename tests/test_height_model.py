"""The pelvis-height model's fit (nets.training.height) on hand-checkable cases."""
import numpy as np

from nets.core.skeleton import BONE_GROUPS, BONES, bone_group_lengths
from nets.runtime.retargeter import CONTACT_RANGE
from nets.training.height import cross_validated, features, fit, with_contact


def test_bone_groups_pair_left_and_right():
    """13 groups: the 21 bones with each left/right pair together; a skeleton whose bone i is i cm long gives
    each pair's mean length."""
    assert len(BONES) == 21 and len(BONE_GROUPS) == 13
    assert sorted(i for g in BONE_GROUPS for i in g) == list(range(21))
    J = np.zeros((22, 3))
    for i, (c, p) in enumerate(BONES):         # parents come first: each bone i points up, i + 1 cm long
        J[c] = J[p] + [0, 0, 0.01 * (i + 1)]
    L = bone_group_lengths(J)
    assert np.allclose(L, [0.01 * (np.mean(g) + 1) for g in BONE_GROUPS])
    thigh = BONE_GROUPS.index((BONES.index((4, 1)), BONES.index((5, 2))))
    assert BONE_GROUPS[thigh] == (3, 4)


def test_fit_recovers_a_linear_law_and_cross_validates_it():
    """y = 2 x0 - x1 + 0.5 exactly: a small ridge recovers the law on the raw columns, and each held-out
    fold is predicted as well; a large ridge shrinks the slopes toward 0 (the bias then takes the mean)."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 2)) * [1.0, 3.0] + [4.0, -1.0]
    y = 2 * X[:, 0] - X[:, 1] + 0.5
    w, b = fit(X, y, 1e-9)
    assert np.allclose(w, [2, -1], atol=1e-6) and np.isclose(b, 0.5, atol=1e-5)
    assert np.allclose(cross_validated(X, y, 1e-9), y, atol=1e-5)
    w, b = fit(X, y, 1e9)
    assert np.abs(w).max() < 1e-4 and np.isclose(b, y.mean(), atol=1e-3)


def test_features_are_log_percentiles_over_the_frames():
    """Three frames whose bones all scale by 1, 2 and 3: the 50th percentile of every group is the middle
    frame's length, the 100th the largest; a body twice as large adds log 2 to every feature; and frames of
    NaN (a short sequence padded) are left out, not read."""
    J = np.zeros((22, 3))
    for c, p in BONES:
        J[c] = J[p] + [0.1, 0, 0.05]
    src = np.stack([J, 2 * J, 3 * J])[None]
    f = features(src, quantiles=(50, 100))
    L = bone_group_lengths(J)
    assert f.shape == (1, 26) and np.allclose(f, np.log(np.r_[2 * L, 3 * L]))
    assert np.allclose(features(2 * src, (50, 100)), f + np.log(2))
    padded = np.concatenate([src, np.full((1, 2, 22, 3), np.nan)], 1)
    both = features(np.concatenate([padded, 2 * padded]), (50, 100))
    assert np.allclose(both, np.r_[f, f + np.log(2)])


def test_the_contact_scale_turns_an_estimate_as_the_runtime_does():
    """Target pelvis 1 m, estimate 0.8 m (root scale 1.25): contact ratios whose median is 1.3 (mean 1.35) give
    the scale sqrt(1.25 * 1.3), so the estimate 1 / sqrt(1.625), and their 100th percentile 1.55 gives
    sqrt(1.25 * 1.55); a ratio beyond CONTACT_RANGE either way is capped there; a sequence without contact
    ratios (all NaN) keeps its estimate; no contact percentile changes nothing; the weight 1 gives the contact
    ratio's scale alone and 0 the estimate's."""
    est, tgt = np.array([0.8, 0.8, 0.8, 0.8]), np.ones(4)
    c = np.array([[1.2, 1.3, 1.55, np.nan], [9.0, 9.0, 9.0, 9.0], [0.1, 0.1, np.nan, np.nan], [np.nan] * 4])
    out = with_contact(est, c, tgt, 50)
    assert np.isclose(out[0], 1 / np.sqrt(1.25 * 1.3))
    assert np.isclose(out[1], 1 / (1.25 * np.sqrt(CONTACT_RANGE)))
    assert np.isclose(out[2], 1 / (1.25 / np.sqrt(CONTACT_RANGE)))
    assert out[3] == 0.8
    assert np.isclose(with_contact(est, c, tgt, 100)[0], 1 / np.sqrt(1.25 * 1.55))
    assert np.array_equal(with_contact(est, c, tgt, None), est)
    assert np.isclose(with_contact(est, c, tgt, 50, weight=1.0)[0], 1 / 1.3)      # the contact ratio alone
    assert np.array_equal(with_contact(est, c, tgt, 50, weight=0.0), est)       # the estimate alone


def test_the_bones_columns_factor_is_fitted_on_the_other_folds():
    """Columns that read every body 5 % short: the factor fitted on the other folds gives each body's height
    exactly. If fold 0's bodies alone read 10 % short, fold 0 is predicted with the others' factor (1.05: 1.05 /
    1.10 of its heights) and fold 1 with a factor from folds 0, 2, 3 and 4 (the geometric mean of 1.10 once
    and 1.05 three times)."""
    from nets.training.height import bias_cross_validated
    rng = np.random.default_rng(1)
    h = rng.uniform(0.4, 1.1, 50)
    assert np.allclose(bias_cross_validated(h / 1.05, h), h)
    fold = np.arange(50) % 5
    col = np.where(fold == 0, h / 1.10, h / 1.05)
    pred = bias_cross_validated(col, h)
    assert np.allclose(pred[fold == 0], h[fold == 0] * 1.05 / 1.10)
    assert np.allclose(pred[fold == 1], h[fold == 1] / 1.05 * (1.10 * 1.05 ** 3) ** 0.25)


def test_the_bones_column_leaves_padded_frames_out():
    """A sequence padded with NaN frames (and NaN floors) reads only its frames: the same column as unpadded."""
    from nets.training.height import bones_column
    J = np.zeros((22, 3))
    for c, p in BONES:
        J[c] = J[p] + [0.05, 0, -0.1 if c in (1, 2, 4, 5, 7, 8) else 0.1]
    src = np.stack([J + [0, 0, 1.0], J + [0, 0, 1.1]])[None]
    floors = np.array([[0.0, 0.05]])
    padded = np.concatenate([src, np.full((1, 3, 22, 3), np.nan)], 1)
    pf = np.concatenate([floors, np.full((1, 3), np.nan)], 1)
    assert np.isfinite(bones_column(src, floors, 50)).all()
    assert np.allclose(bones_column(padded, pf, 50), bones_column(src, floors, 50))
