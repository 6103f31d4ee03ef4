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


def pytest_unconfigure(config):
    """bpy 4.5 hangs in its C++ teardown at process exit once Rigify has been imported beside
    torch (seen here with bpy 4.5.15 and torch 2.13; bpy 5.0 exits normally). The results are
    reported by then, so leave at once with pytest's exit status."""
    bpy = sys.modules.get("bpy")
    if bpy is None or bpy.app.version >= (5, 0, 0) or "rigify" not in sys.modules:
        return
    import os
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(int(getattr(config, "_sar_exitstatus", 0)))


def pytest_sessionfinish(session, exitstatus):
    session.config._sar_exitstatus = exitstatus
