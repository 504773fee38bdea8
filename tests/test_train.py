"""Smoke tests of training on the pool: each stage's training objective on a fixed batch goes down in a few
steps; it writes safetensors weights that the numpy runtime reads, a loss log and a resumable checkpoint."""
import math

import numpy as np
import pytest
import torch

from nets.core.config import SKINConfig, SKRConfig, SMRMConfig
from nets.models.skr import SKR
from nets.training import train

# narrow networks, so that the smoke tests take seconds: the same code paths as the real presets
TINY = (SKRConfig(conv1=16, conv2=16, conv3=32, fc1=32, fc2=16, stn_widths=(8, 16, 32, 16, 8), points=256,
                  vote_hidden=16),
        SMRMConfig(hidden=32, layers=2, context=10, disc_hidden=16),
        SKINConfig(hidden=32))


@pytest.fixture(autouse=True)
def tiny_preset(monkeypatch):
    monkeypatch.setitem(train.PRESETS, "tiny", TINY)


@pytest.fixture(scope="module")
def data(shared):
    return train.load_data(None, 16)         # 16 training bodies, 16 validation bodies, all the clips of each split


def fixed_loss(stage, monkeypatch):
    """The stage's own training objective (``train_step``) on a fixed batch, dropout off, no update."""
    state = stage.g.get_state()
    stage.g.manual_seed(99)
    stage.train_mode(False)
    with monkeypatch.context() as m:
        m.setattr(train, "update", lambda opt, loss: None)
        loss = stage.train_step()
    stage.g.set_state(state)
    return loss


def make(name, data, out, **kw):
    stage = train.STAGES[name]("tiny", data, out, seed=0, **kw)
    stage.VAL_WINDOW = 20                     # SMRM's validation windows (60 frames in training)
    for group in stage.opt.param_groups:      # a few steps need a larger step size than 1e-4
        group["lr"] = 3e-3
    return stage


@pytest.mark.parametrize("name,kw", [("skr", {"batch": 8, "size_weight": 0.5}), ("skr", {"batch": 8, "head": "global"}),
                                     ("skr", {"batch": 8, "w_dense": 1.0, "points_range": (128, 256), "size_weight": 0.5}),
                                     ("smrm", {"batch": 8}), ("smrm", {"batch": 8, "rotation_smoother": (3, 1.5)}),
                                     ("skin", {"bodies": 4})],
                         ids=["skr-votes", "skr-global", "skr-dense-size", "smrm-paired", "smrm-rotation-smoother",
                              "skin"])
def test_stage_trains_writes_and_resumes(data, tmp_path, monkeypatch, name, kw):
    stage = make(name, data, tmp_path, **kw)
    before = fixed_loss(stage, monkeypatch)
    res = stage.run(steps=25, minutes=5, val_every=25)
    after = fixed_loss(stage, monkeypatch)
    assert after < before, (before, after)
    assert res["step"] == 25 and np.isfinite(res["val_loss"])
    log = (tmp_path / f"{name}_log.csv").read_text().splitlines()
    assert log[0].startswith("step") and len(log) == 2
    # the numpy runtime reads what training wrote, and computes what the torch model computes
    from nets.runtime import networks
    from nets.runtime.weights import load
    net = {"skr": networks.SKR, "smrm": networks.SMRM, "skin": networks.SKIN}[name](*load(tmp_path, name))
    if name == "skr":
        assert net.head == kw.get("head", "votes")
        pts = np.random.default_rng(0).normal(size=(2, 300, 3)).astype(np.float32)
        with torch.no_grad():
            assert np.abs(net(pts) - stage.model(torch.from_numpy(pts)).numpy()).max() < 1e-4
    # resume: a new stage continues from step 25 with the weights it had
    again = make(name, data, tmp_path, **kw)
    res2 = again.run(steps=27, minutes=5, val_every=100)
    assert res2["step"] == 27
    log = (tmp_path / f"{name}_log.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in log] == ["step", "25", "27"]


def test_smrm_paper_losses_train(data, tmp_path):
    """The paper's unsupervised recipe (cycle, adversarial, rotation cycle, smoothing) runs and stays finite."""
    stage = make("smrm", data, tmp_path, losses="paper")
    disc = [p.clone() for p in stage.disc.parameters()]
    res = stage.run(steps=4, minutes=5, val_every=100)
    assert res["step"] == 4 and np.isfinite(res["val_loss"]) and np.isfinite(res["train_loss"])
    assert any(not torch.equal(a, b) for a, b in zip(disc, stage.disc.parameters()))   # the discriminator learns
    with pytest.raises(ValueError, match="losses"):
        train.SMRMStage("tiny", data, tmp_path, 0, losses="other")


def test_rotation_smoother_in_training_is_the_runtimes():
    """``smooth_rotations`` gives the inner frames of the runtime's rotation smoother (sign-continuous
    quaternions through ``LagSmoother``, normalised), whatever sign each frame's quaternion comes with; a
    rotation held still passes unchanged, and the frames whose window is cut are left out."""
    from nets.core import quat
    from nets.core.filters import LagSmoother
    rng = np.random.default_rng(0)
    T, lag, width = 40, 3, 1.5
    axis = rng.normal(size=(22, 3))
    angle = np.cumsum(rng.normal(0.0, 0.08, size=(T, 22, 1)), 0)          # a rough walk of turns
    q = np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis / np.linalg.norm(axis, axis=-1, keepdims=True)], -1)
    flipped = q * rng.choice([-1.0, 1.0], size=(T, 22, 1))                  # the sign a network may give each frame
    runtime = LagSmoother(lag, degree=1, width=width)
    want = quat.normalize(runtime.run(quat.continuous(flipped, None)))[lag:T - lag]
    taps = torch.tensor(runtime.coefficients(lag, lag), dtype=torch.float64)
    got = train.smooth_rotations(torch.from_numpy(flipped)[None], taps)[0].numpy()
    assert got.shape == (T - 2 * lag, 22, 4)
    assert np.abs(np.abs((got * want).sum(-1)) - 1).max() < 1e-6           # the same rotations (q and -q alike;
    #                                                                        the runtime smooths in float32)
    still = torch.from_numpy(np.broadcast_to(q[:1], q.shape).copy())[None]
    assert torch.allclose(train.smooth_rotations(still, taps)[0], still[0, lag:T - lag])


def test_smrm_through_the_rotation_smoother_scores_smoothed_rotations(data, tmp_path, monkeypatch):
    """``--rotation-smoother``: from the same weights, on the same fixed batch, the training objective and the
    validation on SKR windows score SMRM's rotations as the smoother gives them out (``smooth_rotations`` is
    called in both, and both differ from the raw rotations' scores)."""
    from nets.models.kinematics import forward_kinematics as fk
    pool, g = data["val"], torch.Generator().manual_seed(3)
    q, root, a, b = pool.windows(6, 12, g)
    JA, _ = fk(q, root * pool.R[a, 0, 2][:, None, None], pool.R[a][:, None])     # exact readings, as if smoothed
    w = {"rotations": q, "root": root, "a": a, "b": b, "source_skr": JA, "rest_skr": pool.R[b]}
    f = tmp_path / "w.npz"
    np.savez(f, **{k: v.numpy() for k, v in w.items()}, **{f"val_{k}": v.numpy() for k, v in w.items()},
             smoothed=np.array(True))
    plain = make("smrm", data, tmp_path / "p", batch=8, skr_windows=f)
    smooth = make("smrm", data, tmp_path / "s", batch=8, skr_windows=f, rotation_smoother=(3, 1.5))
    smooth.model.load_state_dict(plain.model.state_dict())
    calls, real = [], train.smooth_rotations
    monkeypatch.setattr(train, "smooth_rotations", lambda q, taps: calls.append(tuple(q.shape)) or real(q, taps))
    losses = [fixed_loss(st, monkeypatch) for st in (plain, smooth)]
    assert len(calls) == 1 and abs(losses[0] - losses[1]) > 1e-6 * losses[0]
    with torch.no_grad():
        for st in (plain, smooth):
            st.train_mode(False)
            st.validate()
    assert len(calls) == 2 and calls[1][1] == 12             # the validation windows (13 frames) after the first
    assert smooth.last_val["val_skr_score"] != plain.last_val["val_skr_score"]
    assert smooth.last_val["val_mpjpe_m"] == plain.last_val["val_mpjpe_m"]   # exact joints: raw rotations, as said


def test_smrm_geodesic_weight_scales_the_rotation_term(data, tmp_path, monkeypatch):
    """--w-geodesic weighs the paired loss's rotation geodesic alone: on one fixed batch from the same weights the
    objective is linear in it (W = 2 adds to W = 1 what W = 1 adds to W = 0, the geodesic, which is positive);
    a negative weight, or one with the paper's recipe (which has no such term), is refused."""
    L = [fixed_loss(make("smrm", data, tmp_path / str(w), w_geodesic=w), monkeypatch) for w in (0.0, 1.0, 2.0)]
    assert L[1] - L[0] > 1e-3
    assert abs((L[2] - L[1]) - (L[1] - L[0])) < 1e-4 * L[2]
    for bad in ({"w_geodesic": -1.0}, {"w_geodesic": 2.0, "losses": "paper"}):
        with pytest.raises(ValueError, match="w_geodesic"):
            train.SMRMStage("tiny", data, tmp_path, 0, **bad)
    for bad in ({"rotation_smoother": (0, 1.5)}, {"rotation_smoother": (3, 1.5), "losses": "paper"},
                {"rotation_smoother": (2.5, 1.5)}, {"rotation_smoother": (4, 1.5)}):   # tiny windows: 10 frames
        with pytest.raises(ValueError, match="rotation_smoother"):
            train.SMRMStage("tiny", data, tmp_path, 0, **bad)


def test_dense_vote_loss_hand_checked():
    """Two points, one joint, identity frame: the target weights are the softmax of -d^2 / (2 (0.08 s)^2);
    the cross-entropy term is 0.01 (-sum t log w); the vote term is sum t |point + offset - joint|."""
    from nets.models.skr import canonical_frame
    pts = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0]]])
    joints = torch.zeros(1, 22, 3)
    frame = (torch.zeros(1, 1, 3), torch.ones(1, 1, 1), torch.ones(1, 1), torch.zeros(1, 1))   # no change
    w = torch.full((1, 2, 22), 0.5)
    off = torch.zeros(1, 2, 22, 3)
    t1 = 1 / (1 + math.exp(1 / (2 * 0.08 ** 2)))          # the far point's target weight (tiny)
    expect = 0.01 * -math.log(0.5) + t1 * 1.0             # its vote misses by 1 m, the near one by 0
    got = train.dense_vote_loss(pts, joints, frame, pts, w, off).item()
    assert got == pytest.approx(expect, rel=1e-5)
    # offsets that move every vote onto the joint, weights on the near point: only the cross-entropy's floor
    off[0, 1, :, 0] = -1.0
    w = torch.tensor([1 - 1e-6, 1e-6])[None, :, None].expand(1, 2, 22)
    assert train.dense_vote_loss(pts, joints, frame, pts, w, off).item() < 1e-6
    # SKR.votes returns the joints forward() does, and weights that sum to one over the points
    model = SKR(TINY[0])
    x = torch.randn(2, 100, 3)
    with torch.no_grad():
        j, fr, xc, ww, oo = model.votes(x)
        assert torch.allclose(j, model(x)) and torch.allclose(ww.sum(1), torch.ones(2, 22))
        assert all(torch.allclose(a, b) for a, b in zip(fr, canonical_frame(x)))


def test_runtime_windows_are_the_runtimes_readings(data):
    """``skr_windows --runtime``: each window's scans read by the numpy runtime with the shipped weights: its
    source joints near the posed truth (the runtime's own readings, not the truth copied: not equal to it),
    the target's rest joints near the target's; shapes as ``train smrm --skr-windows`` reads them."""
    from pathlib import Path

    from nets.models.kinematics import forward_kinematics
    from nets.training.skr_windows import build_runtime
    pool = data["val"]
    w = build_runtime(Path(__file__).resolve().parent.parent / "nets" / "weights" / "compact", pool, 2, 12, seed=5)
    assert w["source_skr"].shape == (2, 13, 22, 3) and w["rest_skr"].shape == (2, 22, 3)
    assert w["rotations"].shape == (2, 13, 22, 4) and w["root"].shape == (2, 13, 3)
    a, b = torch.from_numpy(w["a"]), torch.from_numpy(w["b"])
    assert (a != b).all()
    for i in range(2):
        J, _ = forward_kinematics(torch.from_numpy(w["rotations"][i]),
                                  torch.from_numpy(w["root"][i]) * pool.R[a[i], 0, 2], pool.R[a[i]].expand(13, 22, 3))
        err = np.linalg.norm(J.numpy() - w["source_skr"][i], axis=-1).mean()
        assert 1e-4 < err < 0.1, err
        rest_err = np.linalg.norm(pool.R[b[i]].numpy() - w["rest_skr"][i], axis=-1).mean()
        assert 1e-4 < rest_err < 0.03, rest_err


def test_runtime_windows_at_a_stride_are_the_faster_motion(data):
    """``skr_windows --runtime --stride 2``: the windows' true motion is every second frame of the clip (the
    pool's own windows at that stride, same random stream), and the runtime reads the scans of that motion."""
    from pathlib import Path

    from nets.models.kinematics import forward_kinematics
    from nets.training.skr_windows import build_runtime
    pool = data["val"]
    w = build_runtime(Path(__file__).resolve().parent.parent / "nets" / "weights" / "compact", pool, 1, 12, seed=5,
                      stride=2)
    q, root, a, _ = pool.windows(1, 12, torch.Generator().manual_seed(5), stride=2)
    assert np.allclose(w["rotations"], q.numpy()) and np.allclose(w["root"], root.numpy())
    slow, _, _, _ = pool.windows(1, 12, torch.Generator().manual_seed(5))
    assert not np.allclose(w["rotations"], slow.numpy())
    J, _ = forward_kinematics(q[0], root[0] * pool.R[a[0], 0, 2], pool.R[a[0]].expand(13, 22, 3))
    err = np.linalg.norm(J.numpy() - w["source_skr"][0], axis=-1).mean()
    assert 1e-4 < err < 0.1, err


def test_windows_as_smrm_reads_them_are_the_runtimes_source_joints(data, tmp_path):
    """``skr_windows --runtime --as-smrm-reads``: each window's source joints are those ``Retargeter.run`` hands
    SMRM for the same scans (after its lag smoother and source refiner: its ``source_joints`` output), smoother
    from frame to frame than the readings before the smoother; the file says they are smoothed, and ``train
    smrm`` then leaves them as they are (it smooths only windows read before the smoother)."""
    from pathlib import Path

    from nets.runtime import Retargeter
    from nets.training.skr_windows import build_runtime
    folder = Path(__file__).resolve().parent.parent / "nets" / "weights" / "compact"
    pool, n, T = data["val"], 2, 12
    plain = build_runtime(folder, pool, n, T, seed=5)
    read = build_runtime(folder, pool, n, T, seed=5, as_smrm_reads=True)
    assert bool(read["smoothed"]) and not bool(plain["smoothed"])
    g = torch.Generator().manual_seed(5)           # the same scans again, drawn as build_runtime draws them
    q, root, a, b = pool.windows(n, T, g)
    acc = lambda J: np.linalg.norm(J[2:] - 2 * J[1:-1] + J[:-2], axis=-1).mean()
    for i in range(n):
        with torch.no_grad():
            verts, _ = pool.pose(a[i].repeat(T + 1), q[i], root[i] * pool.R[a[i], 0, 2])
            pts = pool.sample_surface(verts, 2048, g)[0].numpy()
        r = Retargeter(pool.V[int(b[i])].numpy(), pool.faces.numpy(), weights_dir=folder)
        np.testing.assert_allclose(read["source_skr"][i], r.run(list(pts), vertices=False)["source_joints"], atol=1e-5)
        assert acc(read["source_skr"][i]) < 0.7 * acc(plain["source_skr"][i])
    f = tmp_path / "w.npz"
    np.savez(f, **{k: v for k, v in read.items() if k != "smoothed"}, **{f"val_{k}": v for k, v in read.items()
                                                                         if k != "smoothed"}, smoothed=read["smoothed"])
    stage = train.SMRMStage("tiny", data, tmp_path, 0, skr_windows=f, latency=5)
    assert np.array_equal(stage.skr_windows["source_skr"].numpy(), read["source_skr"])
    assert np.array_equal(stage.skr_windows["val_source_skr"].numpy(), read["source_skr"])
    assert "smoothed" not in stage.skr_windows          # not a window array (batches index every key)
    np.savez(f, **{k: v for k, v in plain.items() if k != "smoothed"}, **{f"val_{k}": v for k, v in plain.items()
                                                                          if k != "smoothed"})
    stage = train.SMRMStage("tiny", data, tmp_path, 0, skr_windows=f, latency=5)
    assert not np.allclose(stage.skr_windows["source_skr"].numpy(), plain["source_skr"], atol=1e-4)


def test_windows_with_a_margin_are_the_middle_of_a_longer_read(data, tmp_path):
    """``skr_windows --margin M``: each window is read with M more frames either side, as inside a sequence, and
    only its middle T + 1 frames kept (rotations, root and source joints alike); ``--merge`` joins files, keeping
    their flags apart from each other."""
    from pathlib import Path

    from nets.runtime import Retargeter
    from nets.training.skr_windows import build_runtime, merge
    folder = Path(__file__).resolve().parent.parent / "nets" / "weights" / "compact"
    pool, n, T, M = data["val"], 2, 10, 4
    w = build_runtime(folder, pool, n, T, seed=7, as_smrm_reads=True, margin=M)
    assert w["rotations"].shape[1] == T + 1 and w["source_skr"].shape[1] == T + 1
    g = torch.Generator().manual_seed(7)
    q, root, a, b = pool.windows(n, T + 2 * M, g)
    np.testing.assert_array_equal(w["rotations"], q[:, M:M + T + 1].numpy())
    np.testing.assert_array_equal(w["root"], root[:, M:M + T + 1].numpy())
    for i in range(n):
        with torch.no_grad():
            verts, _ = pool.pose(a[i].repeat(T + 1 + 2 * M), q[i], root[i] * pool.R[a[i], 0, 2])
            pts = pool.sample_surface(verts, 2048, g)[0].numpy()
        r = Retargeter(pool.V[int(b[i])].numpy(), pool.faces.numpy(), weights_dir=folder)
        whole = r.run(list(pts), vertices=False)["source_joints"]
        np.testing.assert_allclose(w["source_skr"][i], whole[M:M + T + 1], atol=1e-5)
    files = []
    for k, part in enumerate((w, build_runtime(folder, pool, 1, T, seed=8, as_smrm_reads=True))):
        files.append(tmp_path / f"w{k}.npz")
        np.savez(files[-1], **{key: v for key, v in part.items() if key != "smoothed"},
                 **{f"val_{key}": v for key, v in part.items() if key != "smoothed"}, smoothed=part["smoothed"],
                 margin=np.array(M if k == 0 else 0))
    joined = merge(files, tmp_path / "both.npz")
    assert len(joined["a"]) == len(joined["val_a"]) == 3
    with np.load(tmp_path / "both.npz") as d:
        assert bool(d["smoothed"]) and list(d["margin"]) == [M, 0]
    again = merge([tmp_path / "both.npz", files[0]], tmp_path / "again.npz")      # a merged file merges again
    assert len(again["a"]) == 5
    with np.load(tmp_path / "again.npz") as d:
        assert list(d["margin"]) == [M, 0, M]
    np.savez(files[1], **{key: v for key, v in w.items() if key != "smoothed"},
             **{f"val_{key}": v for key, v in w.items() if key != "smoothed"}, smoothed=np.array(False))
    with pytest.raises(ValueError, match="smoothed"):
        merge(files, tmp_path / "no.npz")


def test_a_run_from_given_weights_scores_them_first(data, tmp_path):
    """``--init``: the log's first row (step 0) is the validation of the weights the run starts from, and those
    weights are the best file until a check beats them."""
    from nets.training.train import save_weights
    (tmp_path / "b").mkdir()
    start = make("smrm", data, tmp_path, batch=8)
    with torch.no_grad():            # weights other than those a new stage starts from
        for p in start.model.parameters():
            p.mul_(0.5)
    save_weights(start.model, tmp_path / "init.safetensors", "tiny", {})
    with torch.no_grad():
        start.train_mode(False)
        want = start.validate()
        fresh = make("smrm", data, tmp_path / "b", batch=8)
        fresh.train_mode(False)
        assert abs(fresh.validate() - want) > 1e-4 * want       # so the check below sees the weights loaded
    stage = make("smrm", data, tmp_path / "b", batch=8, init=tmp_path / "init.safetensors")
    stage.run(steps=3, minutes=5, val_every=100)
    rows = [r.split(",") for r in (tmp_path / "b" / "smrm_log.csv").read_text().splitlines()]
    assert [r[0] for r in rows] == ["step", "0", "3"]
    assert float(rows[1][3]) == pytest.approx(want, rel=1e-5)
    best = min(float(rows[1][3]), float(rows[2][3]))
    from safetensors import safe_open
    with safe_open(str(tmp_path / "b" / "smrm_best.safetensors"), framework="pt") as f:
        assert float(f.metadata()["val_loss"]) == pytest.approx(best, rel=1e-5)


def test_bent_windows_crouch_with_the_feet_kept_down(data):
    """``skr_windows --bent``: each window's knees bent 15 to 45 degrees more (the hip to knee to ankle angle
    smaller by about that), the pelvis lower, and the body's lowest point where the window had it (to within
    the smoothing of the lowering over time); the window's clip, bodies and heading unchanged."""
    from nets.core.skeleton import JOINT_NAMES
    from nets.training.skr_windows import bent_windows
    pool = data["val"]
    g = torch.Generator().manual_seed(3)
    q, root, a, b = pool.windows(3, 30, g)
    qb, rb = bent_windows(pool, q, root, a, g)
    hip, knee, ankle = (JOINT_NAMES.index(f"left_{n}") for n in ("hip", "knee", "ankle"))
    angle = lambda J: torch.rad2deg(torch.arccos(torch.nn.functional.cosine_similarity(
        J[:, hip] - J[:, knee], J[:, ankle] - J[:, knee], dim=-1))).mean().item()
    for i in range(3):
        h = pool.R[a[i], 0, 2]
        with torch.no_grad():
            v0, J0 = pool.pose(a[i].repeat(31), q[i], root[i] * h)
            v1, J1 = pool.pose(a[i].repeat(31), qb[i], rb[i] * h)
        assert 10 < angle(J0) - angle(J1) < 50
        assert (J1[:, 0, 2] < J0[:, 0, 2] - 0.005).all()
        assert (v1[..., 2].amin(1) - v0[..., 2].amin(1)).abs().mean() < 0.02
        assert torch.allclose(qb[i][:, 0], q[i][:, 0]) and torch.allclose(rb[i][:, :2], root[i][:, :2])


def test_size_weights_hand_checked():
    """Two skeletons, the second twice the first (every bone twice as long, any pose): with power 1 their
    weights are in the ratio 2 : 1 and average 1 (4/3 and 2/3); power 0 weighs them alike; a posed copy of the
    first (its bones turned, not stretched) weighs as the first."""
    from nets.core.skeleton import BONES
    J = torch.zeros(22, 3)
    for i, (c, p) in enumerate(BONES):
        J[c] = J[p] + torch.tensor([0.0, 0.0, 0.05 + 0.01 * (i % 3)])
    posed = J.clone()
    for i, (c, p) in enumerate(BONES):          # each bone laid along x instead, same length
        posed[c] = posed[p] + torch.tensor([float((J[c] - J[p]).norm()), 0.0, 0.0])
    w = train.size_weights(torch.stack([J, 2 * J, posed]), 1.0)
    assert torch.allclose(w[0] / w[1], torch.tensor(2.0)) and torch.allclose(w[0], w[2])
    assert torch.allclose(w.mean(), torch.tensor(1.0))
    assert torch.allclose(train.size_weights(torch.stack([J, 2 * J]), 1.0), torch.tensor([4 / 3, 2 / 3]))
    assert torch.allclose(train.size_weights(torch.stack([J, 2 * J]), 0.0), torch.ones(2))


def test_average_of_weight_files(tmp_path):
    """Two SKRs of one config: the average holds each tensor's mean and the first file's config; a network of
    another config is refused, and so is a single file."""
    from safetensors.torch import load_file
    from nets.training.average import average
    cfg = SKRConfig(conv1=8, conv2=8, conv3=16, fc1=16, fc2=8, stn_widths=(8, 8, 8, 8, 8), points=64, vote_hidden=8)
    paths = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        m = SKR(cfg)
        paths.append(tmp_path / f"skr{seed}.safetensors")
        train.save_weights(m, paths[-1], "tiny", {"step": 100 + seed, "val_loss": 0.1})
    average(paths, tmp_path / "mean.safetensors")
    a, b, mean = (load_file(str(p)) for p in (*paths, tmp_path / "mean.safetensors"))
    assert mean.keys() == a.keys() and all(torch.allclose(mean[k], (a[k] + b[k]) / 2) for k in a)
    meta = train._meta(tmp_path / "mean.safetensors")
    assert meta["config"] == train._meta(paths[0])["config"] and "step" not in meta and "val_loss" not in meta
    other = tmp_path / "other.safetensors"
    train.save_weights(SKR(SKRConfig(conv1=8, conv2=8, conv3=32, fc1=16, fc2=8, stn_widths=(8, 8, 8, 8, 8),
                                     points=64, vote_hidden=8)), other, "tiny")
    with pytest.raises(ValueError, match="not the same network"):
        average([paths[0], other], tmp_path / "bad.safetensors")
    with pytest.raises(ValueError, match="at least two"):
        average([paths[0]], tmp_path / "bad.safetensors")


def test_ship_removes_refiners_fitted_for_the_skr_shipped_before(tmp_path):
    """Shipping a new SKR removes the T-pose, source and (both) point refiners fitted for another SKR (the runtime would
    refuse them) and keeps one fitted for the new SKR."""
    from safetensors.numpy import save_file
    from nets.runtime.rest_refine import skr_key
    run, dest = tmp_path / "run", tmp_path / "dest"
    run.mkdir(), dest.mkdir()
    save_file({"w": np.zeros(3, np.float32)}, str(run / "skr_best.safetensors"), metadata={"step": "5", "val_loss": "0.1"})
    (run / "skr_log.csv").write_text("step,time_s,train_loss,val_loss\n5,60.0,0.2,0.1\n")
    np.savez(dest / "rest_refiner.npz", skr=np.array("another SKR"))
    np.savez(dest / "source_refiner.npz", skr=np.array("another SKR"))
    np.savez(dest / "point_refiner.npz", skr=np.array("another SKR"))
    np.savez(dest / "point_refiner_2.npz", skr=np.array("another SKR"))
    train.ship({"skr": [run]}, dest)
    assert not (dest / "rest_refiner.npz").exists() and not (dest / "source_refiner.npz").exists()
    assert not (dest / "point_refiner.npz").exists() and not (dest / "point_refiner_2.npz").exists()
    np.savez(dest / "source_refiner.npz", skr=np.array(skr_key(dest / "skr.safetensors")))
    train.ship({"skr": [run]}, dest)
    assert (dest / "source_refiner.npz").exists()
