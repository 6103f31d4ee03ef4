"""The torch-bundled zips: Blender's tool builds one per platform with torch's CPU wheel inside, and
the Linux one installs and fills in a Python that has bpy but no torch, with no pip and no network.

`build.py test` runs this on bpy 5.0 and 4.5: each run installs into the bpy-only venv with its
own bpy version (`build.py setup` makes both).
"""
import os
import subprocess
import sys
import tomllib
import zipfile

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import build  # noqa: E402
from addon_clip import model_file, slerp_reference, synthetic_bvh  # noqa: E402
from addon_install import install_and_fill  # noqa: E402
from sar_addon.ui import preferences  # noqa: E402
from sar_addon.core import rotations as rot  # noqa: E402

TORCH_CPU = f"torch-{build.pinned('torch')}+cpu-cp311-cp311-manylinux_2_28_x86_64.whl"


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    """The Linux zip, built once for the module (its wheels come from pip's index or cache)."""
    if build.this_platform() != "linux-x64":
        pytest.skip("the install test runs the linux-x64 zip")
    d = tmp_path_factory.mktemp("bundle")
    bvh = synthetic_bvh(d / "clip.bvh")
    model = model_file(d / "model.pt", bvh)
    (zip_path,) = build.build_bundled(d / "dist", model=model, platforms=["linux-x64"])
    return zip_path, d / "clip.bvh", bvh


@pytest.fixture(scope="module")
def bare_python():
    """The bpy-only venv with this process's bpy version."""
    version = ".".join(map(str, bpy.app.version))
    bare = next((v for v in build.BARE_VENVS.values() if f"bpy=={version}" in build.requirements(v)), None)
    if bare is None:
        pytest.skip(f"no bpy-only venv pins bpy {version}")
    build.setup_venv(bare)
    return build.venv_python(bare)


def test_zip_declares_its_platform_and_wheels_and_no_network(bundle):
    zip_path, *_ = bundle
    assert zip_path.name == f"sar_inbetween-{build.manifest_version()}-linux_x64.zip"
    with zipfile.ZipFile(zip_path) as z:
        names = set(z.namelist())
        manifest = tomllib.loads(z.read("blender_manifest.toml").decode())
    wheels = {w.removeprefix("./") for w in manifest["wheels"]}
    assert {f"wheels/{TORCH_CPU}", *(n for n in names if n.startswith("wheels/typing_extensions-"))} == wheels
    assert wheels <= names and {"sar_model.pt", "__init__.py", "ui/preferences.py"} <= names
    assert manifest["platforms"] == ["linux-x64"] == manifest["build"]["generated"]["platforms"]
    assert manifest["permissions"] == {"files": "Read the model file"}  # no network: no pip
    source = tomllib.loads(build.MANIFEST.read_text())
    assert {k: v for k, v in manifest.items() if k not in ("platforms", "wheels", "build", "permissions")} \
        == {k: v for k, v in source.items() if k != "permissions"}


def test_installed_zip_fills_with_torch_from_the_extensions_wheels(bundle, bare_python, tmp_path):
    zip_path, bvh_path, bvh = bundle
    out = install_and_fill(bare_python, zip_path, bvh_path, tmp_path)
    assert not out["torch_before"]  # this Python has bpy but no torch
    assert out["enabled"] and out["result"] == ["FINISHED"]
    site = out["wheels_site"]  # where Blender unpacks extensions' wheels, in the temporary HOME
    assert site.startswith(str(tmp_path)) and site.endswith(os.path.join(".local", "lib", "python3.11",
                                                                          "site-packages"))
    assert out["torch_file"] == os.path.join(site, "torch", "__init__.py")
    assert out["typing_extensions_file"] == os.path.join(site, "typing_extensions.py")
    assert out["torch_version"] == f"{build.pinned('torch')}+cpu"
    assert not any(out["importable"].values())  # torch's other requirements are not needed
    assert out["bundled"] and not out["install_button"]
    assert out["found"] == {"version": out["torch_version"], "source": "bundled with the extension",
                            "folder": site}
    assert ["CHECKMARK", f"PyTorch {out['torch_version']}, bundled with the extension"] in out["status"]
    for k, keys in out["keys"].items():
        if ".rotation_" in k or k.startswith('pose.bones["Hips"].location'):
            assert [f for f, _ in keys] == list(range(1, 62)), k
        assert [c for c in keys if c[0] in (1, 31, 61)] == out["kept"][k], k  # keys kept exactly
    rq, rr = slerp_reference(bvh.rotations, bvh.positions[:, 1] * 0.01, [0, 30, 60])
    assert rot.quat_angle(np.array(out["quats"]), rq).max() < 1e-4  # the untrained model is SLERP
    np.testing.assert_allclose(out["root"], rr, atol=1e-5)


def test_unknown_platform_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ValueError, match=r"no torch wheel is known for platform haiku-x64; use "
                                         r"--platforms with some of linux-x64,windows-x64,macos-arm64"):
        build.build_bundled(tmp_path / "dist", platforms=["linux-x64", "haiku-x64"])
    assert not (tmp_path / "dist").exists()


@pytest.mark.parametrize("platform, tries", [("windows-x64", 1), ("linux-x64", 2)])
def test_wheel_not_found_is_one_line_naming_the_platform(tmp_path, monkeypatch, platform, tries):
    """pip's configured indexes first; Linux then PyTorch's CPU index (PyPI's is the CUDA build)."""
    calls = []

    def run(cmd, **kw):
        calls.append(cmd)
        return subprocess.CompletedProcess(cmd, 1, "", "WARNING: x\nERROR: No matching distribution "
                                                       "found for torch\nERROR: more\n")
    monkeypatch.setattr(build.subprocess, "run", run)
    with pytest.raises(RuntimeError) as e:
        build.download_wheels(platform, tmp_path)
    assert "\n" not in str(e.value)
    assert str(e.value).startswith(f"pip found no torch=={build.pinned('torch')}")
    assert f"for {platform} ({build.PLATFORMS[platform]}, Python 3.11) (ERROR: No matching " in str(e.value)
    assert str(e.value).endswith(f"or leave {platform} out of --platforms")
    first = calls[0]
    assert first[:4] == [sys.executable, "-m", "pip", "download"] and "--extra-index-url" not in first
    assert first[first.index("--platform") + 1] == build.PLATFORMS[platform]
    torch = f"torch=={build.pinned('torch')}" + ("+cpu" if platform.startswith("linux") else "")
    assert first[-1 - len(build.TORCH_RUNTIME):] == [torch, *build.TORCH_RUNTIME]
    assert calls[1:] == ([first + ["--extra-index-url", build.TORCH_CPU_INDEX]] if tries == 2 else [])


def test_the_add_on_pins_the_torch_that_is_bundled_and_tested():
    assert preferences.TORCH == f"torch=={build.pinned('torch')}"
