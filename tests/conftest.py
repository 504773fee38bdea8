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
    from nets.bodies import get_bodies
    return get_bodies([{k: 0.5 for k in ("gender", "age", "muscle", "weight", "height", "proportions")}], ["mid"])[0]
