"""The T-pose refiner (nets.runtime.rest_refine) and its fit (nets.training.rest_refiner): hand-checkable cases."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from nets.core.skeleton import JOINT_NAMES
from nets.runtime.rest_refine import BINS, FEATURES, RestRefiner, facing_frame, skr_key, tpose_features

SHIPPED = Path(__file__).resolve().parent.parent / "nets" / "weights" / "compact"


def yaw(points, a):
    c, s = np.cos(a), np.sin(a)
    return points @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T


def body(rng, n=4000):
    """A crude T-pose: two legs (x = +-0.1 +- 0.04, z 0 .. 0.8), a trunk (z 0.8 .. 1.5) and arms along x at z 1.4,
    with joints at the SPEC-like places (left is +x)."""
    legs = np.c_[rng.choice([-0.1, 0.1], n // 4) + rng.uniform(-0.04, 0.04, n // 4), rng.normal(0, 0.03, n // 4),
                 rng.uniform(0, 0.8, n // 4)]
    trunk = np.c_[rng.uniform(-0.15, 0.15, n // 2), rng.uniform(-0.1, 0.1, n // 2), rng.uniform(0.8, 1.7, n // 2)]
    arms = np.c_[rng.uniform(-0.8, 0.8, n // 4), rng.normal(0, 0.03, n // 4), 1.4 + rng.normal(0, 0.03, n // 4)]
    J = np.zeros((22, 3))
    for i, name in enumerate(JOINT_NAMES):
        side = 1 if name.startswith("left_") else -1 if name.startswith("right_") else 0
        J[i] = [side * (0.1 if "hip" in name or "knee" in name or "ankle" in name or "foot" in name else 0.2),
                0, 0.9 if i == 0 else 1.2]
    return np.concatenate([legs, trunk, arms]), J


def test_features_measure_from_the_floor_below_the_pelvis_in_units_of_height():
    rng = np.random.default_rng(0)
    cloud, J = body(rng)
    shift = np.array([0.3, -2.0, 0.05])
    x, o, h, R = tpose_features(cloud + shift, J + shift)
    assert x.shape == (FEATURES,)
    assert np.allclose(o, [0.3, -2.0, cloud[:, 2].min() + 0.05]) and np.isclose(h, np.ptp(cloud[:, 2]))
    assert np.allclose(R, np.eye(2))                       # its left is +x already
    j = x[:66].reshape(22, 3)
    assert np.allclose(j, (J - [0, 0, cloud[:, 2].min()]) / h)
    prof = x[66:66 + 3 * BINS].reshape(BINS, 3)
    assert np.isclose(x[-1], np.log(h))
    low = prof[: int(0.4 / 1.7 * BINS)]                    # slices through the legs only
    assert (low[:, 2] > 0.059 / h).all()                   # the gap between the legs: no point within 6 cm of x = 0
    assert (prof[int(1.0 / 1.7 * BINS), 2] < 0.01 / h)     # the trunk has points on x = 0
    arm = int((1.4 - cloud[:, 2].min()) / h * BINS)
    assert prof[arm, 0] > 0.6 / h                          # the arms' span in their slice


def test_features_are_the_same_for_a_target_turned_about_the_vertical():
    rng = np.random.default_rng(1)
    cloud, J = body(rng)
    x0, _, h0, R0 = tpose_features(cloud, J)
    x1, _, h1, R1 = tpose_features(yaw(cloud, 0.7), yaw(J, 0.7))
    assert np.isclose(h0, h1) and np.allclose(x0, x1, atol=1e-9)
    assert np.allclose(facing_frame(yaw(J, 0.7)) @ yaw(J, 0.7)[1, :2], J[1, :2])   # turned back onto +x


def write_model(path, bias, weights=None, skr=SHIPPED / "skr.safetensors", reading=(2048, 8)):
    np.savez(path, mean=np.zeros(FEATURES), scale=np.ones(FEATURES),
             weights=np.zeros((FEATURES, 66)) if weights is None else weights, bias=np.asarray(bias, np.float64),
             skr=np.array(skr_key(skr)), points=np.array(reading[0]), samples=np.array(reading[1]))


def test_refiner_adds_its_correction_in_the_facing_frame(tmp_path):
    """Zero weights: the correction is the bias times the height, turned with the skeleton."""
    rng = np.random.default_rng(2)
    cloud, J = body(rng)
    bias = np.zeros((22, 3))
    bias[:, 0], bias[:, 2] = 0.01, -0.02                   # 1 % of the height to the body's left, 2 % down
    write_model(tmp_path / "m.npz", bias.ravel())
    r = RestRefiner(tmp_path / "m.npz")
    h = np.ptp(cloud[:, 2])
    assert np.allclose(r(cloud, J), J + [0.01 * h, 0, -0.02 * h], atol=1e-6)
    turned = r(yaw(cloud, np.pi / 2), yaw(J, np.pi / 2))   # turned a quarter: its left is now +y
    assert np.allclose(turned, yaw(J, np.pi / 2) + [0, 0.01 * h, -0.02 * h], atol=1e-6)


def test_refiner_file_is_checked(tmp_path):
    np.savez(tmp_path / "a.npz", mean=np.zeros(FEATURES), scale=np.ones(FEATURES), weights=np.zeros((FEATURES, 66)))
    with pytest.raises(ValueError, match="missing bias, skr, points, samples"):
        RestRefiner(tmp_path / "a.npz")
    write_model(tmp_path / "b.npz", np.zeros(65))
    with pytest.raises(ValueError, match="shapes"):
        RestRefiner(tmp_path / "b.npz")
    write_model(tmp_path / "c.npz", np.full(66, np.nan))
    with pytest.raises(ValueError, match="finite"):
        RestRefiner(tmp_path / "c.npz")
    other = tmp_path / "other_skr.safetensors"
    other.write_bytes((SHIPPED / "skr.safetensors").read_bytes() + b" ")
    write_model(tmp_path / "d.npz", np.zeros(66))
    RestRefiner(tmp_path / "d.npz", SHIPPED / "skr.safetensors")
    with pytest.raises(ValueError, match="fitted for other SKR weights"):
        RestRefiner(tmp_path / "d.npz", other)
    RestRefiner(tmp_path / "d.npz", reading=(2048, 8))
    (tmp_path / "e.npz").write_bytes((tmp_path / "d.npz").read_bytes()[:100])     # cut short
    with pytest.raises(ValueError, match="not a readable refiner"):
        RestRefiner(tmp_path / "e.npz")
    with pytest.raises(ValueError, match="fitted on 2048 x 8 target points, not 1024 x 4"):
        RestRefiner(tmp_path / "d.npz", reading=(1024, 4))


def test_refiner_moves_no_joint_by_more_than_a_tenth_of_the_height(tmp_path):
    """A body unlike any the fit saw (here: a bias of half the height) moves each joint at most LIMIT of it."""
    rng = np.random.default_rng(4)
    cloud, J = body(rng)
    bias = np.zeros((22, 3))
    bias[:, 2], bias[3, 0] = 0.05, 0.5
    write_model(tmp_path / "m.npz", bias.ravel())
    r = RestRefiner(tmp_path / "m.npz")
    h = np.ptp(cloud[:, 2])
    d = np.linalg.norm(r(cloud, J) - J, axis=-1)
    assert np.isclose(d[3], RestRefiner.LIMIT * h, rtol=1e-5) and np.allclose(np.delete(d, 3), 0.05 * h, rtol=1e-5)


def test_fit_recovers_a_linear_correction_and_the_runtime_applies_what_was_fitted(tmp_path):
    """Readings whose truth is SKR's joints plus a linear function of their features (in the facing frame, in
    units of height): the ridge fit with a small weight recovers it, and RestRefiner loaded from the fitted
    arrays gives the joints the fit's own ``refined`` gives."""
    from nets.training.rest_refiner import fit, refined, targets
    rng = np.random.default_rng(3)
    clouds, feats, hs, turns, skr = [], [], [], [], []
    for i in range(150):
        c0, J0 = body(rng, 1200)
        s, a = rng.uniform(0.6, 1.2), rng.uniform(-3, 3)
        c, J = yaw(c0 * s, a), yaw(J0 * s + rng.normal(0, 0.01, J0.shape), a)
        x, _, h, R = tpose_features(c, J)
        clouds.append(c), feats.append(x), hs.append(h), turns.append(R), skr.append(J)
    d = {"features": np.array(feats), "heights": np.array(hs), "turns": np.array(turns), "skr": np.array(skr)}
    W0 = rng.normal(0, 1e-3, (FEATURES, 66))
    b0 = rng.normal(0, 1e-2, 66)
    true_model = {"mean": d["features"].mean(0), "scale": d["features"].std(0) + 1e-6, "weights": W0, "bias": b0}
    d["true"] = refined(true_model, d)
    assert np.allclose(targets(d), ((d["features"] - true_model["mean"]) / true_model["scale"]) @ W0 + b0, atol=1e-9)
    m = fit(d["features"], targets(d), 1e-6)
    assert np.abs(refined(m, d) - d["true"]).max() < 1e-5
    np.savez(tmp_path / "rest_refiner.npz", **m, skr=np.array("any"), points=np.array(0), samples=np.array(0))
    r = RestRefiner(tmp_path / "rest_refiner.npz")
    for i in (0, 7, 42):
        assert np.allclose(r(clouds[i], skr[i]), refined(m, d, [i])[0], atol=1e-5)


def test_retargeter_reads_the_target_through_the_weights_folders_refiner(tmp_path):
    from nets.core.inputs import load_points_file
    from nets.runtime.networks import prune_weights
    from nets.runtime.retargeter import Retargeter
    demo = Path(__file__).resolve().parent.parent / "nets" / "data" / "demo"
    V, F = load_points_file(demo / "target.ply")
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w)
    (w / "rest_refiner.npz").unlink(missing_ok=True)        # SKR's reading alone
    plain = Retargeter(V, F, w)
    assert plain.refiner is None
    bias = np.zeros((22, 3))
    bias[:, 2] = 0.01
    write_model(w / "rest_refiner.npz", bias.ravel())
    r = Retargeter(V, F, w)
    clouds = r._target_clouds(V, F)
    h = np.ptp(np.concatenate(clouds)[:, 2])
    assert np.allclose(r.rest_joints, plain.rest_joints + [0, 0, 0.01 * h], atol=1e-5)
    assert np.allclose(r.weights, prune_weights(r.skin(r.vertices[None], r.rest_joints[None])[0]), atol=1e-6)  # SKIN reads it
    assert not np.allclose(r.weights, plain.weights, atol=1e-3)
    # a point-cloud target with fewer points than the reading the refiner was fitted on keeps SKR's reading
    few = V[np.random.default_rng(0).choice(len(V), 1000, replace=False)]
    sparse = Retargeter(few, None, w)
    assert sparse.refiner is not None
    shutil.copytree(SHIPPED, tmp_path / "plain")
    (tmp_path / "plain" / "rest_refiner.npz").unlink(missing_ok=True)
    assert np.allclose(sparse.rest_joints, Retargeter(few, None, tmp_path / "plain").rest_joints, atol=1e-6)
    other = tmp_path / "other_skr.safetensors"
    other.write_bytes((SHIPPED / "skr.safetensors").read_bytes() + b" ")
    write_model(w / "rest_refiner.npz", bias.ravel(), skr=other)      # fitted for another SKR: refused
    with pytest.raises(ValueError, match="fitted for other SKR weights"):
        Retargeter(V, F, w)
