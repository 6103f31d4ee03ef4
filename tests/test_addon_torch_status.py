"""Which torch the add-on reports, and from where: looked up once, not at every draw."""
import importlib.util
import sys
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

from sar_addon.ui import preferences  # noqa: E402


@pytest.fixture
def fresh():
    preferences.torch_found.cache_clear()
    yield
    preferences.torch_found.cache_clear()


def fake_site(root, version):
    site = root / "site-packages"
    (site / "torch").mkdir(parents=True)
    (site / "torch" / "__init__.py").write_text("")
    (site / f"torch-{version}.dist-info").mkdir()
    (site / f"torch-{version}.dist-info" / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: torch\nVersion: {version}\n")
    return site


def test_this_pythons_torch(fresh):
    import torch
    found = preferences.torch_found()
    assert found.version == torch.__version__ and found.source == "from Blender's Python"
    assert found.folder == str(Path(torch.__file__).resolve().parent.parent)
    assert found.label == f"PyTorch {torch.__version__}, from Blender's Python"


def test_a_torch_installed_by_the_button_is_named_so_and_looked_up_once(fresh, tmp_path, monkeypatch):
    site = fake_site(tmp_path, "9.8.7")
    monkeypatch.setattr(preferences, "torch_dir", lambda: site)
    calls = []

    def find_spec(name, *args):
        calls.append(name)
        return importlib.util.spec_from_file_location("torch", site / "torch" / "__init__.py")
    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    found = preferences.torch_found()
    assert found == ("9.8.7", "installed by Install PyTorch", str(site.resolve()))
    assert preferences.torch_found() is found and calls == ["torch"]


def test_no_torch_says_to_press_the_button(fresh, monkeypatch):
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None)
    assert preferences.torch_found() is None and not preferences.bundled()
    assert preferences.missing_text() == ("PyTorch is not installed in Blender's Python: press "
                                          "Install PyTorch in the preferences")


def test_register_looks_again(fresh, monkeypatch):
    import sar_addon
    bpy.ops.wm.read_factory_settings(use_empty=True)
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None)
    assert preferences.torch_found() is None
    monkeypatch.undo()
    monkeypatch.setattr(sys, "path", list(sys.path))  # register may add the button's folder
    sar_addon.register()
    try:
        assert preferences.torch_found().source == "from Blender's Python"
    finally:
        sar_addon.unregister()
