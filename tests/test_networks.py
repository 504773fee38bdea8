"""The torch models (nets.models): shapes, invariances the architecture promises, SMRM online stepping,
and the numpy-side checks of inputs, weight pruning and the root filter."""
import dataclasses
import math

import numpy as np
import pytest
import torch

from nets.core.config import PRESETS
from nets.core.inputs import InputError, load_source
from nets.models import rotations as rot
from nets.models.ik import analytic_rotations
from nets.models.skin import SKIN
from nets.models.skr import SKR
from nets.models.smrm import SMRM


@pytest.fixture(scope="module")
def nets_compact():
    torch.manual_seed(0)
    skr_cfg, smrm_cfg, skin_cfg = PRESETS["compact"]
    skr = SKR(skr_cfg).eval()
    skr_global = SKR(dataclasses.replace(skr_cfg, head="global")).eval()
    with torch.no_grad():   # off the zero-initialised transform nets, so that they take part
        for m in (skr, skr_global):
            for p in m.parameters():
                p.add_(0.02 * torch.randn_like(p))
    return skr, skr_global, SMRM(smrm_cfg).eval(), SKIN(skin_cfg).eval()


@pytest.mark.parametrize("n", [100, 1024, 3000])
def test_shapes_any_point_count(nets_compact, n):
    skr, skr_global, smrm, skin = nets_compact
    pts = torch.randn(2, n, 3)
    with torch.no_grad():
        assert skr(pts).shape == skr_global(pts).shape == (2, 22, 3)
        w = skin(pts, torch.randn(2, 22, 3))
    assert w.shape == (2, n, 22)
    assert torch.allclose(w.sum(-1), torch.ones(2, n), atol=1e-5)


def rotz(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


@pytest.mark.parametrize("head", [0, 1], ids=["votes", "global"])
def test_skr_invariances_of_the_canonical_frame(nets_compact, head):
    """Order-invariant; a cloud moved, turned about Z and scaled gives the joints moved, turned and scaled."""
    skr = nets_compact[head]
    g = torch.Generator().manual_seed(1)
    pts = torch.randn(1, 500, 3, generator=g) * torch.tensor([0.3, 0.15, 0.5]) + torch.tensor([0, 0, 0.9])
    shift, R, s = torch.tensor([3.0, -2.0, 1.0]), rotz(2.1), 1.7
    with torch.no_grad():
        a = skr(pts)
        b = skr(pts[:, torch.randperm(500, generator=g)])
        c = skr(s * pts @ R.T + shift)
    assert torch.allclose(a, b, atol=1e-5)
    assert torch.allclose(s * a @ R.T + shift, c, atol=1e-4)


def test_smrm_step_equals_sequence(nets_compact):
    smrm = nets_compact[2]
    g = torch.Generator().manual_seed(2)
    J = torch.randn(1, 12, 22, 3, generator=g)
    R = torch.randn(1, 22, 3, generator=g)
    h = torch.tensor([0.9])
    with torch.no_grad():
        q_all, v_all, _ = smrm(J, J[:, 0], h, R)
        state, prev, qs, vs = None, J[:, 0], [], []
        for t in range(12):
            q, v, state = smrm(J[:, t:t + 1], prev, h, R, state)
            prev = J[:, t]
            qs.append(q)
            vs.append(v)
    assert torch.allclose(torch.cat(qs, 1), q_all, atol=1e-5)
    assert torch.allclose(torch.cat(vs, 1), v_all, atol=1e-5)
    assert torch.allclose(q_all.norm(dim=-1), torch.ones(1, 12, 22), atol=1e-5)


def test_smrm_identity_correction_is_the_analytic_rule():
    """q = q_analytic * dq: with the correction head at exactly the identity, SMRM returns the analytic rotations."""
    smrm = SMRM(PRESETS["compact"][1]).eval()
    with torch.no_grad():
        smrm.quat_head.weight.zero_()
    g = torch.Generator().manual_seed(3)
    J = torch.randn(2, 5, 22, 3, generator=g)
    R = torch.randn(2, 22, 3, generator=g)
    with torch.no_grad():
        q, _, _ = smrm(J, J[:, 0], torch.tensor([0.9, 1.0]), R)
    qa = analytic_rotations(J, R[:, None])
    assert torch.minimum((q - qa).abs(), (q + qa).abs()).max() < 1e-5


def test_skin_is_scale_free(nets_compact):
    """Distances in units of the rest pelvis height: a body scaled about the floor (and moved on it) gets the same weights."""
    skin = nets_compact[3]
    g = torch.Generator().manual_seed(4)
    R = torch.randn(1, 22, 3, generator=g) * 0.3 + torch.tensor([0, 0, 1.0])
    pts = torch.randn(1, 200, 3, generator=g) * 0.4 + torch.tensor([0, 0, 1.0])
    shift = torch.tensor([0.5, -1.0, 0.0])
    with torch.no_grad():
        a = skin(pts, R)
        b = skin(1.6 * pts + shift, 1.6 * R + shift)
        logits = skin.logits(pts, R)
    assert torch.allclose(a, b, atol=1e-5)
    assert torch.allclose(torch.softmax(logits, -1), a, atol=1e-6)


def test_paper_preset_size():
    from nets.training.train import count_parameters
    counts = count_parameters("paper")
    total = counts["SKR"] + counts["SMRM"] + counts["SKIN"]
    assert 5e6 < total < 12e6


def test_bad_source_inputs(tmp_path):
    with pytest.raises(InputError):
        load_source(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no"):
        load_source(tmp_path / "empty")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "0001.ply").write_text("not a ply")
    with pytest.raises(InputError):
        load_source(tmp_path / "bad")
    np.savez(tmp_path / "flat.npz", points=np.zeros((10, 3)))
    with pytest.raises(InputError, match="F, N, 3"):
        load_source(tmp_path / "flat.npz")


def test_bad_targets_refused_by_the_retargeter(tmp_path):
    from nets.runtime.retargeter import Retargeter
    from nets.training.train import save_weights
    torch.manual_seed(0)
    for name, cls, cfg in zip(("skr", "smrm", "skin"), (SKR, SMRM, SKIN), PRESETS["compact"]):
        save_weights(cls(cfg).eval(), tmp_path / f"{name}.safetensors", "compact")
    with pytest.raises(InputError, match="points"):
        Retargeter(np.zeros((3, 3)), None, tmp_path)
    from nets.core.inputs import load_points_file
    from pathlib import Path
    V, F = load_points_file(Path(__file__).resolve().parent.parent / "nets" / "data" / "demo" / "target.ply")
    with pytest.raises(InputError, match="metres"):
        Retargeter(V * 100, F, tmp_path)                       # centimetres
    with pytest.raises(InputError, match="Z up"):
        Retargeter(V[:, [0, 2, 1]] * [1, 1, -1], F, tmp_path)  # Y up
    with pytest.raises(InputError):
        Retargeter(np.random.default_rng(0).random((500, 3)) * [1.8, 0.3, 0.4], None, tmp_path)   # a box
    with pytest.raises(FileNotFoundError):
        Retargeter(np.random.default_rng(0).random((500, 3)) * [0.5, 0.3, 1.7], None, tmp_path / "nowhere")


def test_prune_weights_hand_checked():
    from nets.models.skin import prune_weights as prune_torch
    from nets.runtime.networks import prune_weights as prune_np
    w = np.zeros((4, 22), np.float32)
    w[0, :6] = [0.5, 0.2, 0.15, 0.1, 0.04, 0.01]     # the 4 largest kept, renormalised
    w[1, 3] = 1.0
    w[2, :] = 1 / 22                                  # ties: any 4 of them, a quarter each
    w[3, 7], w[3, 8:11] = 0.97, 0.01                  # three at the threshold kept ...
    w[3, 11:14] = 0.0                                 # ... the rest is zero
    for prune in (lambda a: prune_torch(torch.from_numpy(a)).numpy(), prune_np):
        p = prune(w)
        assert np.allclose(p[0, :4], np.array([0.5, 0.2, 0.15, 0.1]) / 0.95)
        assert (p[0, 4:] == 0).all() and p[1, 3] == 1 and np.allclose(p.sum(-1), 1)
        assert (p[2] > 0).sum() == 4 and np.allclose(p[2][p[2] > 0], 0.25)
        assert np.allclose(p[3, 7:11], np.array([0.97, 0.01, 0.01, 0.01]))
    below = np.full((1, 22), 0.1 / 21, np.float32)    # everything but the largest under 1 %
    below[0, 7] = 0.9
    assert np.allclose(prune_np(below)[0], np.eye(22)[7])
    assert np.allclose(prune_torch(torch.from_numpy(below))[0].numpy(), np.eye(22)[7])


def test_root_filter_follows_constant_velocity_and_damps_jitter():
    from nets.core.filters import RootFilter
    t = np.arange(60)[:, None]
    line = np.hstack([0.04 * t, 0 * t, 0.9 + 0 * t])
    out = RootFilter().run(line)
    assert np.allclose(out[0], line[0])
    assert np.abs(out[30:] - line[30:]).max() < 1e-3          # no lag at constant velocity
    noisy = line + np.random.default_rng(0).normal(0, 0.02, line.shape)
    acc = lambda x: np.abs(x[2:] - 2 * x[1:-1] + x[:-2]).mean()
    assert acc(RootFilter().run(noisy)) < 0.5 * acc(noisy)
    f = RootFilter()                                          # online == batch
    assert np.allclose(np.stack([f(p) for p in noisy]), RootFilter().run(noisy), atol=1e-6)


def test_large_target_read_in_parts_as_whole(monkeypatch):
    """SKIN reads a target SKIN_VERTICES vertices at a time and the T-pose samples come from one trimesh mesh
    (a 219,368-vertex target had peaked at 710 MB and taken 5 s to set up): the same weights as one pass, the
    same samples as one mesh per seed."""
    import trimesh
    from nets.core.inputs import load_points_file, target_sample, target_samples
    from nets.evaluation.benchmark import DEMO
    from nets.runtime import retargeter as rt
    from nets.runtime.networks import prune_weights
    V, F = load_points_file(DEMO / "target.ply")
    monkeypatch.setattr(rt, "SKIN_VERTICES", 1000)            # 14 parts, the last one short
    r = rt.Retargeter(V, F)
    whole = prune_weights(r.skin(V[None], r.rest_joints[None])[0])
    np.testing.assert_allclose(r.weights, whole, atol=1e-5)
    assert r.weights.shape == (len(V), 22)
    mesh = trimesh.Trimesh(V, F, process=False)
    for got, s in zip(target_samples(V, F, 512, [0, 3]), (0, 3)):
        np.testing.assert_array_equal(got, np.asarray(mesh.sample(512, seed=s), np.float32))
        np.testing.assert_array_equal(got, target_sample(V, F, 512, seed=s))
    # LBS a few frames a call on a large target (its blended maps bounded): the vertices as in CHUNK-frame calls
    scans = load_source(DEMO / "source")[:12]
    out = r.run(scans)
    monkeypatch.setattr(rt, "BLEND_FLOATS", 12 * len(V) * 3)  # 3 frames a call
    out3 = r.run(scans)
    np.testing.assert_allclose(out3["vertices"], out["vertices"], atol=1e-6)
    r.reset()
    stepped = [r.step(s) for s in scans]                       # stepping: the threads' vertex halves, 3 at a time
    got = np.concatenate([o["vertices"] for o in stepped if len(o["vertices"])] + [r.finish()["vertices"]])
    np.testing.assert_allclose(got, out["vertices"], atol=1e-5)
    flat = np.zeros_like(F)                                    # faces of no area: seeded subsets of the vertices
    a, b = target_samples(V, flat, 512, [0, 1])
    assert len(a) == 512 and not np.array_equal(a, b) and np.isin(a, V).all()
