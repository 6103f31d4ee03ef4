import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data" / "bandai-namco"


@pytest.fixture(scope="session")
def bandai_dir():
    if not DATA.is_dir():
        pytest.skip("../shared/data/bandai-namco is absent")
    return DATA
