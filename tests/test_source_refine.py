"""The source refiner (nets.runtime.source_refine) and its fit (nets.training.source_refiner): hand-checkable cases."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from nets.core.skeleton import JOINT_NAMES, PARENTS
from nets.runtime.rest_refine import skr_key
from nets.runtime.source_refine import LIMIT, SourceRefiner, correct

SHIPPED = Path(__file__).resolve().parent.parent / "nets" / "weights" / "compact"
WRIST, ELBOW, ANKLE = (JOINT_NAMES.index(n) for n in ("left_wrist", "left_elbow", "left_ankle"))


def yaw(points, a):
    c, s = np.cos(a), np.sin(a)
    return points @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T


def skeleton(rng, frames=5):
    """Frames of a skeleton: the pelvis 0.9 m up, every other joint a random step from its parent."""
    J = np.zeros((frames, 22, 3))
    J[:, 0] = [0.2, -0.4, 0.9]
    for j, p in enumerate(PARENTS):
        if p >= 0:
            J[:, j] = J[:, p] + rng.normal(0, 0.1, (frames, 3)) - [0, 0, 0.25 if j in (4, 5, 7, 8) else 0]
    return J


def write_model(path, H=None, Z=None, skr=SHIPPED / "skr.safetensors"):
    np.savez(path, horizontal=np.zeros((22, 22)) if H is None else H, vertical=np.zeros((22, 22)) if Z is None else Z,
             skr=np.array(skr_key(skr)))


def test_a_bone_pulled_short_is_lengthened_by_its_multiple():
    """H = Z with row wrist = 0.1 (wrist - elbow): the wrist moves 10 % of its forearm further out, nothing else."""
    J = skeleton(np.random.default_rng(0))
    H = np.zeros((22, 22))
    H[WRIST, WRIST], H[WRIST, ELBOW] = 0.1, -0.1
    d = correct(H, H.copy(), J)
    assert np.allclose(d[:, WRIST], 0.1 * (J[:, WRIST] - J[:, ELBOW]))
    assert np.allclose(np.delete(d, WRIST, axis=1), 0)


def test_the_correction_turns_moves_and_grows_with_the_body():
    rng = np.random.default_rng(1)
    J = skeleton(rng)
    H, Z = rng.normal(0, 0.05, (22, 22)), rng.normal(0, 0.05, (22, 22))
    H[0] = Z[0] = 0
    d = correct(H, Z, J)
    assert np.allclose(correct(H, Z, yaw(J, 0.8)), yaw(d, 0.8))                  # turned about the vertical
    assert np.allclose(correct(H, Z, J + [3.0, -1.0, 0.5]), d)                   # moved
    assert np.allclose(correct(H, Z, 1.7 * J), 1.7 * d)                          # scaled about the origin
    assert np.allclose(d[:, 0], 0)                                               # the pelvis stays


def test_no_joint_is_moved_further_than_the_limit():
    J = skeleton(np.random.default_rng(2))
    Z = np.zeros((22, 22))
    Z[ANKLE, ANKLE] = 10.0                                                       # far beyond anything fitted
    d = correct(np.zeros((22, 22)), Z, J)
    size = J[:, 0, 2] - J[:, :, 2].min(1)
    assert np.allclose(np.linalg.norm(d[:, ANKLE], axis=-1), LIMIT * size)


def test_refiner_file_is_checked(tmp_path):
    np.savez(tmp_path / "a.npz", horizontal=np.zeros((22, 22)))
    with pytest.raises(ValueError, match="missing vertical, skr"):
        SourceRefiner(tmp_path / "a.npz")
    write_model(tmp_path / "b.npz", H=np.zeros((21, 22)))
    with pytest.raises(ValueError, match=r"horizontal must be a \(22, 22\) array"):
        SourceRefiner(tmp_path / "b.npz")
    write_model(tmp_path / "c.npz", Z=np.full((22, 22), np.nan))
    with pytest.raises(ValueError, match="vertical must be finite"):
        SourceRefiner(tmp_path / "c.npz")
    H = np.zeros((22, 22))
    H[0, 3] = 0.1
    write_model(tmp_path / "d.npz", H=H)
    with pytest.raises(ValueError, match="pelvis's rows must be zero"):
        SourceRefiner(tmp_path / "d.npz")
    write_model(tmp_path / "e.npz")
    SourceRefiner(tmp_path / "e.npz", SHIPPED / "skr.safetensors")
    other = tmp_path / "other_skr.safetensors"
    other.write_bytes((SHIPPED / "skr.safetensors").read_bytes() + b" ")
    with pytest.raises(ValueError, match="fitted for other SKR weights"):
        SourceRefiner(tmp_path / "e.npz", other)
    (tmp_path / "f.npz").write_bytes((tmp_path / "e.npz").read_bytes()[:100])    # cut short
    with pytest.raises(ValueError, match="not a readable source refiner"):
        SourceRefiner(tmp_path / "f.npz")
    np.savez(tmp_path / "g.npz", horizontal=np.array([object()]), vertical=np.zeros((22, 22)), skr=np.array("x"))
    with pytest.raises(ValueError, match="g.npz: not a readable source refiner"):           # pickled objects
        SourceRefiner(tmp_path / "g.npz")


def test_fit_recovers_a_linear_distortion_and_the_runtime_applies_what_was_fitted(tmp_path):
    """Readings whose truth is SKR's joints plus a known equivariant linear correction, on bodies turned
    every way: the ridge fit with a small weight recovers the matrices, and SourceRefiner loaded from them
    gives the truth."""
    from nets.training.source_refiner import errors, fit
    rng = np.random.default_rng(3)
    H0, Z0 = rng.normal(0, 0.01, (22, 22)), rng.normal(0, 0.01, (22, 22))
    H0[0] = Z0[0] = H0[:, 0] = Z0[:, 0] = 0          # the pelvis is not moved, and is where rel is measured from
    S = np.concatenate([yaw(skeleton(rng, 20), a) for a in rng.uniform(-3, 3, 30)])
    T = S + correct(H0, Z0, S)
    d = np.concatenate([np.einsum("ik,tkc->tic", H0, (S - S[:, :1])[..., :2]),
                        np.einsum("ik,tkc->tic", Z0, (S - S[:, :1])[..., 2:])], -1)
    assert np.allclose(T - S, d)                                                 # within the limit everywhere
    H, Z = fit(S, T, 1e-9)
    assert np.abs(H - H0).max() < 1e-4 and np.abs(Z - Z0).max() < 1e-4
    write_model(tmp_path / "m.npz", H, Z)
    assert np.allclose(SourceRefiner(tmp_path / "m.npz")(S), T, atol=1e-5)
    assert errors(S, T)["all joints"] > 0.001 and errors(SourceRefiner(tmp_path / "m.npz")(S), T)["all joints"] < 1e-5


def test_retargeter_reads_the_source_through_the_weights_folders_refiner(tmp_path):
    """With a refiner that lengthens the left forearm by 20 %, the runtime's source joints are the plain
    runtime's (the lag smoother's) with the wrist moved so; SMRM reads them too. A refiner for other SKR
    weights is refused, unless the runtime is built without it."""
    from nets.core.inputs import load_points_file, load_source
    from nets.runtime.retargeter import Retargeter
    demo = Path(__file__).resolve().parent.parent / "nets" / "data" / "demo"
    V, F = load_points_file(demo / "target.ply")
    scans = load_source(demo / "source")[:14]
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w)
    (w / "source_refiner.npz").unlink(missing_ok=True)
    plain = Retargeter(V, F, w)
    assert plain.source_refiner is None
    a = plain.run(scans, vertices=False)
    H = np.zeros((22, 22))
    H[WRIST, WRIST], H[WRIST, ELBOW] = 0.2, -0.2
    write_model(w / "source_refiner.npz", H, H.copy())
    r = Retargeter(V, F, w)
    b = r.run(scans, vertices=False)
    want = a["source_joints"].copy()
    want[:, WRIST] += 0.2 * (want[:, WRIST] - want[:, ELBOW])
    assert np.allclose(b["source_joints"], want, atol=1e-5)
    assert not np.allclose(b["rotations"], a["rotations"], atol=1e-4)            # SMRM read the corrected joints
    other = tmp_path / "other_skr.safetensors"
    other.write_bytes((SHIPPED / "skr.safetensors").read_bytes() + b" ")
    write_model(w / "source_refiner.npz", H, H.copy(), skr=other)
    with pytest.raises(ValueError, match="fitted for other SKR weights"):
        Retargeter(V, F, w)
    assert Retargeter(V, F, w, source_refiner=False).source_refiner is None      # to fit it again


def test_readings_key_ignores_the_source_refiner_only_when_asked(tmp_path):
    from nets.training.height import weights_id
    w = tmp_path / "w"
    shutil.copytree(SHIPPED, w, ignore=shutil.ignore_patterns("candidates"))
    (w / "source_refiner.npz").unlink(missing_ok=True)
    a, a_off = weights_id(w), weights_id(w, source_refiner=False)
    write_model(w / "source_refiner.npz")
    assert weights_id(w, source_refiner=False) == a_off and weights_id(w) != a
    (w / "rest_refiner.npz").write_bytes(b"other")
    assert weights_id(w, source_refiner=False) != a_off
