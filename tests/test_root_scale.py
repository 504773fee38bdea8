"""The root-scale study's pieces (``nets.evaluation.root_scale``), on hand-built skeletons."""
import numpy as np

from nets.core.skeleton import PARENTS


def _skeleton(lengths: np.ndarray, pelvis_height: float = 10.0) -> np.ndarray:
    """A skeleton (22, 3) whose bones have the given lengths (21,): each child straight below its parent."""
    from nets.evaluation.root_scale import BONES
    J = np.zeros((22, 3))
    J[0, 2] = pelvis_height
    for (c, p), L in zip(BONES, lengths):
        J[c] = J[p] - [0, 0, L]
    return J


def test_bone_lengths_and_regression_recover_a_linear_rule():
    from nets.evaluation.root_scale import BONES, bone_lengths, bone_regression
    rng = np.random.default_rng(0)
    L = rng.uniform(0.05, 0.5, (60, 21))
    assert len(BONES) == 21 and all(PARENTS[c] == p for c, p in BONES)
    # pelvis height exactly 1.2 x thigh + 0.9 x shin (left side) + 0.5 x the left hip offset: recovered
    names = {(c, p): i for i, (c, p) in enumerate(BONES)}
    truth = np.zeros(21)
    truth[names[(4, 1)]], truth[names[(7, 4)]], truth[names[(1, 0)]] = 1.2, 0.9, 0.5
    R = np.stack([_skeleton(l, l @ truth) for l in L])
    assert np.allclose(bone_lengths(R), L)
    w = bone_regression(R)
    assert np.allclose(w, truth, atol=1e-8)
    # and it scales: a body twice as large, twice as high
    assert np.isclose((2 * L[0]) @ w, 2 * R[0, 0, 2])
    # restricted to some bones: the others get no weight, and the rule is still found when it uses only those
    from nets.evaluation.root_scale import LEGS
    w = bone_regression(R, [names[(4, 1)], names[(7, 4)], names[(1, 0)]])
    assert np.allclose(w, truth, atol=1e-8)
    assert len(LEGS) == 4 and {BONES[i] for i in LEGS} == {(4, 1), (5, 2), (7, 4), (8, 5)}


def test_pelvis_height_estimates_and_the_runtime_mark():
    """A source whose legs are 1.5 times the target's (pelvis height h = 0.8 m), its pelvis 1.1 m above the
    scans' lowest points (0.2 m): the leg ratio gives 1.5 h = 1.2 m, the pelvis height 1.1 m, their mean
    1.15 m; the runtime's rule (here the mean with the 90th percentile) is the one row marked."""
    from nets.evaluation.root_scale import estimates
    rest = _skeleton(np.full(21, 0.1), 0.8)
    from nets.runtime.retargeter import leg_length
    src = np.repeat(_skeleton(np.full(21, 0.1), 1.3)[None], 5, 0)
    scale = 1.5
    # legs (thigh + shin) 1.5 times as long: move the knees and ankles down
    for side in ((1, 4, 7), (2, 5, 8)):
        hip, knee, ankle = side
        src[:, knee] = src[:, hip] - [0, 0, 0.1 * scale]
        src[:, ankle] = src[:, knee] - [0, 0, 0.1 * scale]
    assert np.isclose(leg_length(src[0]) / leg_length(rest), scale)
    scans = [np.array([[0, 0, 0.2], [0, 0, 1.5]])] * 5
    out = estimates(src, scans, rest, 1.0, {}, runtime_q=85, runtime_pelvis=90)
    assert np.isclose(out["leg ratio, 85th percentile"], 1.5 * 0.8)
    assert np.isclose(out["pelvis above the scan's lowest point, 90th percentile"], 1.1)
    assert np.isclose(out["mean of the leg ratio (85th) and the pelvis height (90th) (the runtime)"], 1.15)
    assert [k for k in out if k.endswith("(the runtime)")] == \
        ["mean of the leg ratio (85th) and the pelvis height (90th) (the runtime)"]
    # without the pelvis estimate, the leg ratio is the runtime's
    out = estimates(src, scans, rest, 1.0, {}, runtime_q=85)
    assert [k for k in out if k.endswith("(the runtime)")] == ["leg ratio, 85th percentile (the runtime)"]
    # with a bone-length model (here: twice the thigh group's median length, 0.3 m), the model is the runtime's
    from nets.core.skeleton import BONE_GROUPS, BONES
    w = np.zeros(len(BONE_GROUPS))
    w[BONE_GROUPS.index((BONES.index((4, 1)), BONES.index((5, 2))))] = 1.0
    out = estimates(src, scans, rest, 1.0, {}, runtime_q=85, height_model=([50], w, float(np.log(2))))
    assert np.isclose(out["bone-length model (runtime.json's height_model) (the runtime)"], 2 * 0.1 * scale)
    assert [k for k in out if k.endswith("(the runtime)")] == ["bone-length model (runtime.json's height_model) (the runtime)"]
    # the bones column: ankle above the scans' lowest point + thigh + shin (0.3) + the pelvis above the hips;
    # with height_rule "bones" it is the runtime's, times height_bias
    src[:, 8] += [0, 0, 0.04]               # the right ankle raised (its shin shorter): the lower, left one is read
    J = src[0]
    column = (J[7, 2] - 0.2) + 0.5 * (0.3 + 0.26) + (J[0, 2] - 0.5 * (J[1, 2] + J[2, 2]))
    out = estimates(src, scans, rest, 1.0, {}, runtime_q=85, height_rule="bones", height_bias=1.1)
    assert np.isclose(out["bones column, as read"], column)
    assert [k for k in out if k.endswith("(the runtime)")] == ["bones column times 1.1 (runtime.json's height_bias) (the runtime)"]
    assert np.isclose(out["bones column times 1.1 (runtime.json's height_bias) (the runtime)"], 1.1 * column)
    # with the pelvis estimate too, the runtime's is their mean (and the leg ratio's mean with it is not marked)
    out = estimates(src, scans, rest, 1.0, {}, runtime_q=85, runtime_pelvis=90, height_rule="bones", height_bias=1.1)
    assert [k for k in out if k.endswith("(the runtime)")] == ["mean of the bones column and the pelvis height (90th) (the runtime)"]
    assert np.isclose(out["mean of the bones column and the pelvis height (90th) (the runtime)"], 0.5 * (1.1 * column + 1.1))


def test_the_budgets_scale_row_reads_the_horizontal_root():
    """evaluate's root-scale row: root = 1.2 x the pelvis horizontally, its height moved by the floor contact,
    reads 1.2; a pelvis that stays at the origin is read from the heights."""
    from nets.evaluation.evaluate import rule_scale
    g = np.random.default_rng(0)
    pelvis = np.c_[np.linspace(0, 3, 20), np.linspace(1, 2, 20), 0.9 + 0.05 * g.random(20)]
    root = 1.2 * pelvis + [0, 0, 0.03]
    assert np.isclose(rule_scale(root, pelvis), 1.2)
    still = np.c_[np.zeros((20, 2)), pelvis[:, 2:]]
    assert np.isclose(rule_scale(1.2 * still, still), 1.2)


def test_evaluate_only_needs_out_and_a_matching_case(tmp_path):
    """``evaluate --only TEXT`` scores a subset, so it must not overwrite docs/eval_*.md (the whole test set's):
    it refuses to run without --out, and says so when no case's name contains TEXT."""
    import json
    import pytest
    from nets.evaluation.evaluate import main
    (tmp_path / "cases.json").write_text(json.dumps([{"name": "adult_a_07_01", "group": "adult"}]))
    with pytest.raises(SystemExit, match="--only needs --out"):
        main(["--testset", str(tmp_path), "--only", "adult"])
    with pytest.raises(SystemExit, match="no case name"):
        main(["--testset", str(tmp_path), "--only", "crouch", "--out", str(tmp_path / "x.md")])
