"""The numpy runtime agrees with torch (float32) on joints, rotations, weights and vertices."""
import numpy as np
import pytest
import torch

from nets import runtime_np as rnp
from nets.config import PRESETS
from nets.kinematics import forward_kinematics, linear_blend_skinning
from nets.retarget import Retargeter
from nets.skin import SKIN, prune_weights
from nets.skr import SKR
from nets.smrm import SMRM
from nets.train import save_weights

TOL = 1e-4


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(3)
    folder = tmp_path_factory.mktemp("w")
    nets = []
    for name, cls, cfg in zip(("skr", "smrm", "skin"), (SKR, SMRM, SKIN), PRESETS["compact"]):
        m = cls(cfg).eval()
        with torch.no_grad():   # move the zero-initialised transform heads off the identity
            for p in m.parameters():
                p.add_(0.02 * torch.randn_like(p))
        save_weights(m, folder / f"{name}.safetensors", "compact")
        nets.append(m)
    return folder, nets


def test_reader_matches_safetensors(weights):
    from safetensors.torch import load_file
    folder, _ = weights
    t, meta = rnp.read_safetensors(folder / "skr.safetensors")
    ref = load_file(str(folder / "skr.safetensors"))
    assert set(t) == set(ref) and all(np.array_equal(t[k], ref[k].numpy()) for k in t)
    assert "config" in meta


def test_reader_refuses_garbage(tmp_path):
    import pickle
    f = tmp_path / "x.safetensors"
    f.write_bytes(pickle.dumps({"a": 1}))
    with pytest.raises(Exception):
        rnp.read_safetensors(f)


def test_networks_agree(weights):
    folder, (skr, smrm, skin) = weights
    g = np.random.default_rng(0)
    pts = g.normal(size=(3, 700, 3)).astype(np.float32)
    n_skr = rnp.SKRNumpy(rnp._Params(rnp.read_safetensors(folder / "skr.safetensors")[0]))
    with torch.no_grad():
        assert np.abs(n_skr(pts) - skr(torch.from_numpy(pts)).numpy()).max() < TOL
        J = g.normal(size=(2, 9, 22, 3)).astype(np.float32)
        R = g.normal(size=(2, 22, 3)).astype(np.float32)
        R[:, 0, 2] = 0.9
        h = np.array([0.8, 1.1], np.float32)
        t, meta = rnp.read_safetensors(folder / "smrm.safetensors")
        import json
        n_smrm = rnp.SMRMNumpy(rnp._Params(t), json.loads(meta["config"]))
        q_t, v_t, _ = smrm(torch.from_numpy(J), torch.from_numpy(J[:, 0, 0]), torch.from_numpy(h), torch.from_numpy(R))
        q_n, v_n, _ = n_smrm(J, J[:, 0, 0], h, R)
        assert np.abs(q_n - q_t.numpy()).max() < TOL and np.abs(v_n - v_t.numpy()).max() < TOL
        n_skin = rnp.SKINNumpy(rnp._Params(rnp.read_safetensors(folder / "skin.safetensors")[0]))
        w_t = skin(torch.from_numpy(pts[:2]), torch.from_numpy(R)).numpy()
        assert np.abs(n_skin(pts[:2], R) - w_t).max() < TOL
        assert np.abs(rnp.prune_weights(w_t[0]) - prune_weights(torch.from_numpy(w_t[0])).numpy()).max() < 1e-6


def test_fk_lbs_agree():
    g = np.random.default_rng(1)
    q = g.normal(size=(4, 22, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    root, rest = g.normal(size=(4, 3)).astype(np.float32), g.normal(size=(22, 3)).astype(np.float32)
    V = g.normal(size=(300, 3)).astype(np.float32)
    W = g.random((300, 22)).astype(np.float32)
    W /= W.sum(1, keepdims=True)
    Jn, Gn = rnp.forward_kinematics(q, root, rest)
    Jt, Gt = forward_kinematics(torch.from_numpy(q), torch.from_numpy(root), torch.from_numpy(rest))
    assert np.abs(Jn - Jt.numpy()).max() < TOL
    vt = linear_blend_skinning(torch.from_numpy(V), torch.from_numpy(W), Gt, Jt, torch.from_numpy(rest)).numpy()
    assert np.abs(rnp.linear_blend_skinning(V, W, Gn, Jn, rest) - vt).max() < TOL


def test_retargeters_agree_on_a_sequence(weights, mid_body):
    folder, _ = weights
    rng = np.random.default_rng(2)
    from nets.scans import synthesize_scan
    scans = [synthesize_scan(mid_body.vertices, mid_body.faces, rng) for _ in range(6)]
    a = Retargeter(mid_body.vertices, mid_body.faces, folder)
    b = rnp.NumpyRetargeter(mid_body.vertices, mid_body.faces, folder)
    sa, sb = a.static_outputs(), b.static_outputs()
    assert np.abs(sa["rest_joints"] - sb["rest_joints"]).max() < TOL
    assert np.abs(sa["weights"] - sb["weights"]).max() < TOL
    for s in scans:
        ra, rb = a.step(s), b.step(s)
        for k in ("joints", "rotations", "root", "vertices", "source_joints"):
            assert np.abs(ra[k] - rb[k]).max() < TOL, k


def test_runtimes_agree_on_the_bundled_demo_with_shipped_weights():
    from pathlib import Path
    from nets.runtime import create_retargeter
    from nets.scanfiles import load_points_file, load_source
    demo = Path(__file__).resolve().parent.parent / "nets" / "data" / "demo"
    scans = load_source(demo / "source")
    V, F = load_points_file(demo / "target.ply")
    a, b = create_retargeter(V, F, runtime="torch"), create_retargeter(V, F, runtime="numpy")
    assert (a.runtime, b.runtime) == ("torch", "numpy")
    for k, v in a.static_outputs().items():
        assert np.abs(v - b.static_outputs()[k]).max() < TOL, k
    ra, rb = a.run(scans), b.run(scans)
    for k in ("joints", "rotations", "root", "vertices", "source_joints"):
        assert np.abs(ra[k] - rb[k]).max() < TOL, k
