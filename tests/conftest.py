import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared"


@pytest.fixture(scope="session")
def shared():
    if not (SHARED / "vectors").is_dir():
        pytest.skip("../shared is not next to the repository")
    return SHARED


@pytest.fixture(scope="session")
def mid_body():
    from nets.engine.bodies import get_bodies
    return get_bodies([{k: 0.5 for k in ("gender", "age", "muscle", "weight", "height", "proportions")}], ["mid"])[0]


@pytest.fixture(scope="session")
def random_weights(tmp_path_factory):
    """A weights folder written by ``save_weights`` from compact models whose every parameter was moved off its
    initialisation (so that zero-initialised heads take part): skr (votes head), smrm, skin, and
    skr_global (the global head). Returns (folder, {name: torch model in eval mode})."""
    import dataclasses

    import torch

    from nets.core.config import PRESETS
    from nets.models.skin import SKIN
    from nets.models.skr import SKR
    from nets.models.smrm import SMRM
    from nets.training.train import save_weights

    def perturbed(model, seed):
        g = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            for p in model.parameters():
                p.add_(0.02 * torch.randn(p.shape, generator=g))
        return model.eval()

    torch.manual_seed(3)
    folder = tmp_path_factory.mktemp("random_weights")
    skr_cfg, smrm_cfg, skin_cfg = PRESETS["compact"]
    models = {"skr": perturbed(SKR(skr_cfg), 1), "smrm": perturbed(SMRM(smrm_cfg), 2),
              "skin": perturbed(SKIN(skin_cfg), 3),
              "skr_global": perturbed(SKR(dataclasses.replace(skr_cfg, head="global")), 4)}
    for name, m in models.items():
        save_weights(m, folder / f"{name}.safetensors", "compact")
    return folder, models
