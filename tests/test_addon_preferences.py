"""The "Install PyTorch (CPU)" button's logic, with pip replaced by a recorder (no network here)."""
import subprocess
import sys

import pytest

bpy = pytest.importorskip("bpy")

import sar_addon  # noqa: E402
from sar_addon.ui import preferences  # noqa: E402


def test_refuses_without_online_access(tmp_path):
    with pytest.raises(preferences.InstallError, match="online access is off; allow it"):
        preferences.install_torch(tmp_path / "site", online=False, run=None)
    assert not (tmp_path / "site").exists()


def test_runs_pip_for_the_cpu_build_into_the_target(tmp_path):
    calls = []

    def run(cmd, **kw):
        calls.append(cmd)
        return subprocess.CompletedProcess(cmd, 0, "", "")
    preferences.install_torch(tmp_path / "site", online=True, run=run)
    cmd = calls[-1]
    assert cmd[:4] == [sys.executable, "-m", "pip", "install"]
    assert cmd[cmd.index("--target") + 1] == str(tmp_path / "site")
    assert cmd[cmd.index("--index-url") + 1] == "https://download.pytorch.org/whl/cpu"
    assert cmd[-1] == "torch==2.13.0" and (tmp_path / "site").is_dir()


def test_pip_failure_names_pips_last_line(tmp_path):
    def run(cmd, **kw):
        return subprocess.CompletedProcess(cmd, 1, "", "Collecting torch\nERROR: No matching distribution found\n")
    with pytest.raises(preferences.InstallError, match=r"pip failed \(ERROR: No matching distribution found\)"):
        preferences.install_torch(tmp_path, online=True, run=run)


def test_installed_torch_becomes_importable(tmp_path, monkeypatch):
    site = tmp_path / "site-packages"
    (site / "fake_torch_probe").mkdir(parents=True)
    (site / "fake_torch_probe" / "__init__.py").write_text("OK = 1\n")
    monkeypatch.setattr(preferences, "torch_dir", lambda: site)
    monkeypatch.setattr(sys, "path", list(sys.path))
    preferences.add_torch_path()
    import fake_torch_probe
    assert fake_torch_probe.OK == 1


def test_button_is_off_while_online_access_is(tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar_addon.register()
    try:
        assert bpy.app.online_access is False  # bpy from PyPI runs offline
        assert not bpy.ops.preferences.sar_install_torch.poll()
        assert preferences.torch_dir().name == "site-packages"
    finally:
        sar_addon.unregister()
