import pickle

import numpy as np
import pytest
import torch

from nets.config import PRESETS
from nets.retarget import Retargeter, load_network
from nets.scanfiles import InputError, load_source
from nets.skin import SKIN
from nets.skr import SKR
from nets.smrm import SMRM
from nets.config import SKRConfig
from nets.train import count_parameters, save_weights


@pytest.fixture(scope="module")
def nets_compact():
    torch.manual_seed(0)
    skr, smrm, skin = (cls(cfg).eval() for cls, cfg in zip((SKR, SMRM, SKIN), PRESETS["compact"]))
    return skr, smrm, skin


@pytest.mark.parametrize("n", [100, 1024, 3000])
def test_shapes_any_point_count(nets_compact, n):
    skr, smrm, skin = nets_compact
    pts = torch.randn(2, n, 3)
    assert skr(pts).shape == (2, 22, 3)
    w = skin(pts, torch.randn(2, 22, 3))
    assert w.shape == (2, n, 22)
    assert torch.allclose(w.sum(-1), torch.ones(2, n), atol=1e-5)


def test_skr_invariant_to_order_and_translation(nets_compact):
    skr = nets_compact[0]
    pts = torch.randn(1, 500, 3)
    with torch.no_grad():
        a = skr(pts)
        b = skr(pts[:, torch.randperm(500)])
        c = skr(pts + torch.tensor([3.0, -2.0, 1.0]))
    assert torch.allclose(a, b, atol=1e-5)
    assert torch.allclose(a + torch.tensor([3.0, -2.0, 1.0]), c, atol=1e-4)


def test_smrm_step_equals_sequence(nets_compact):
    smrm = nets_compact[1]
    J = torch.randn(1, 12, 22, 3)
    R = torch.randn(1, 22, 3)
    h = torch.tensor([0.9])
    with torch.no_grad():
        q_all, v_all, _ = smrm(J, J[:, 0, 0], h, R)
        state, prev, qs = None, J[:, 0, 0], []
        for t in range(12):
            q, _, state = smrm(J[:, t:t + 1], prev, h, R, state)
            prev = J[:, t, 0]
            qs.append(q)
    assert torch.allclose(torch.cat(qs, 1), q_all, atol=1e-5)
    assert torch.allclose(q_all.norm(dim=-1), torch.ones(1, 12, 22), atol=1e-5)


def test_paper_preset_size():
    counts = count_parameters("paper")
    total = counts["SKR"] + counts["SMRM"] + counts["SKIN"]
    assert 5e6 < total < 12e6


def write_weights(folder, nets):
    folder.mkdir(parents=True, exist_ok=True)
    for name, m in zip(("skr", "smrm", "skin"), nets):
        save_weights(m, folder / f"{name}.safetensors", "compact")


def test_retargeter_step_equals_run(nets_compact, tmp_path, mid_body):
    write_weights(tmp_path / "w", nets_compact)
    r = Retargeter(mid_body.vertices, mid_body.faces, tmp_path / "w")
    assert torch.allclose(r.weights.sum(-1), torch.ones(len(mid_body.vertices)), atol=1e-5)
    rng = np.random.default_rng(0)
    scans = [mid_body.vertices[rng.choice(len(mid_body.vertices), 1500)] for _ in range(5)]
    whole = r.run(scans)
    r.reset()
    steps = [r.step(s) for s in scans]
    for k in ("joints", "rotations", "vertices", "root"):
        assert np.allclose(np.concatenate([s[k] for s in steps]), whole[k], atol=1e-4), k


def test_weights_refuse_pickle(tmp_path):
    bad = tmp_path / "skr.safetensors"
    bad.write_bytes(pickle.dumps({"evil": 1}))
    with pytest.raises(Exception):
        load_network(bad, SKR, SKRConfig)


def test_bad_inputs(tmp_path, nets_compact):
    with pytest.raises(InputError):
        load_source(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no"):
        load_source(tmp_path / "empty")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "0001.ply").write_text("not a ply")
    with pytest.raises(InputError):
        load_source(tmp_path / "bad")
    write_weights(tmp_path / "w", nets_compact)
    with pytest.raises(InputError, match="points"):
        Retargeter(np.zeros((3, 3)), None, tmp_path / "w")
    with pytest.raises(InputError, match="metres"):
        Retargeter(np.random.default_rng(0).random((500, 3)) * 170, None, tmp_path / "w")


def test_prune_weights_hand_checked():
    from nets.skin import prune_weights
    w = torch.zeros(2, 22)
    w[0, :6] = torch.tensor([0.5, 0.2, 0.15, 0.1, 0.04, 0.01])
    w[1, 3] = 1.0
    p = prune_weights(w)
    assert torch.allclose(p[0, :4], torch.tensor([0.5, 0.2, 0.15, 0.1]) / 0.95)
    assert (p[0, 4:] == 0).all() and p[1, 3] == 1 and torch.allclose(p.sum(-1), torch.ones(2))


def test_root_filter_follows_constant_velocity_and_damps_jitter():
    from nets.filters import RootFilter
    t = np.arange(60)[:, None]
    line = np.hstack([0.04 * t, 0 * t, 0.9 + 0 * t])
    out = RootFilter().run(line)
    assert np.abs(out[30:] - line[30:]).max() < 1e-3          # no lag at constant velocity
    noisy = line + np.random.default_rng(0).normal(0, 0.02, line.shape)
    acc = lambda x: np.abs(x[2:] - 2 * x[1:-1] + x[:-2]).mean()
    assert acc(RootFilter().run(noisy)) < 0.5 * acc(noisy)
