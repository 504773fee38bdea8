"""Smoke tests: each stage trains a few steps on a tiny set, its loss on a fixed batch goes down,
and it writes safetensors weights and a resumable checkpoint."""
import numpy as np
import pytest
import torch

from nets import dataset, train


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, shared):
    out = tmp_path_factory.mktemp("tiny")
    for split in ("train", "val"):
        dataset.build_split(split, 2, 0 if split == "train" else 5, 64, 256, 128, 4, out, max_clips=2)
    return train.load_data(out), out


def fixed_loss(stage):
    g = stage.g.get_state()
    stage.g.manual_seed(99)
    stage.train_mode(False)
    with torch.no_grad():
        if isinstance(stage, train.SKRStage):
            pts, j = stage._sample("train", np.arange(32), False)
            loss = torch.nn.functional.mse_loss(stage.model(pts), j).item()
        elif isinstance(stage, train.SKINStage):
            loss = stage._loss("train", np.arange(2), np.arange(4)).item()
        else:
            l_cycle, l_rot, l_smooth, l_root, *_ = stage._losses("train", 16)
            loss = (l_cycle + 0.01 * l_rot + l_root).item()
    stage.g.set_state(g)
    return loss


@pytest.mark.parametrize("name", ["skr", "smrm", "skin"])
def test_stage_trains_and_resumes(tiny, tmp_path, name):
    data, _ = tiny
    stage = train.STAGES[name]("compact", data, tmp_path, seed=0)
    if name == "skr":
        stage.n = 256
    for group in stage.opt.param_groups:      # a few steps need a larger step size than 1e-4
        group["lr"] = 1e-3
    before = fixed_loss(stage)
    res = stage.run(steps=25, minutes=5, val_every=25)
    after = fixed_loss(stage)
    assert after < before, (before, after)
    assert res["step"] == 25 and (tmp_path / f"{name}.safetensors").exists()
    log = (tmp_path / f"{name}_log.csv").read_text().splitlines()
    assert log[0].startswith("step") and len(log) == 2
    # resume: a new stage continues from step 25
    again = train.STAGES[name]("compact", data, tmp_path, seed=0)
    res2 = again.run(steps=27, minutes=5, val_every=100)
    assert res2["step"] == 27
