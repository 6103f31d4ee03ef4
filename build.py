#!/usr/bin/env python3
"""The one entry point: set-up, tests, training, evaluation and packaging.

Every subcommand but `setup` re-runs itself inside `.venv`, creating it first if it is
missing, so that `python3 build.py test` works on a fresh clone. `test` also runs the add-on
tests in `.venv-blender45` (bpy 4.5 LTS), the oldest Blender the manifest allows.
"""
import hashlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
VENVS = {VENV: ROOT / "requirements.txt",
         ROOT / ".venv-blender45": ROOT / "requirements-blender45.txt"}
# Pythons like Blender's own before anything is added to it: only the bpy and numpy pins of the
# venv they are named after, no torch. test_addon_bundle installs the torch-bundled zip into them.
BARE_VENVS = {VENV: ROOT / ".venv-bare", ROOT / ".venv-blender45": ROOT / ".venv-blender45-bare"}
BARE_PACKAGES = ("bpy", "numpy")
ADDON = ROOT / "sar_addon"
MANIFEST = ROOT / "blender_manifest.toml"


def venv_python(venv: Path = VENV) -> Path:
    return venv / "bin" / "python"


def find_python311() -> str:
    if sys.version_info[:2] == (3, 11):
        return sys.executable
    found = shutil.which("python3.11")
    if found:
        return found
    sys.exit("build.py: Python 3.11 is needed (bpy 5.0 wheels are built for it); "
             "install python3.11 and run `python3.11 build.py setup`.")


def requirements(venv: Path) -> list:
    """The pinned requirement lines `venv` is made of (a bare venv: its parent's bpy and numpy)."""
    parent = next((full for full, bare in BARE_VENVS.items() if bare == venv), venv)
    lines = [ln.strip() for ln in VENVS[parent].read_text().splitlines()
             if ln.strip() and not ln.lstrip().startswith("#")]
    return lines if parent == venv else [ln for ln in lines if ln.split("==")[0] in BARE_PACKAGES]


def pinned(name: str) -> str:
    """The version requirements.txt pins `name` to."""
    return next(ln.split("==")[1] for ln in requirements(VENV) if ln.split("==")[0] == name)


def setup_venv(venv: Path) -> None:
    """Create `venv` with its pinned requirements, unless its stamp says they are installed."""
    wanted_lines = requirements(venv)
    stamp = venv / ".requirements.sha256"
    wanted = hashlib.sha256("\n".join(wanted_lines).encode()).hexdigest()
    if venv_python(venv).exists() and stamp.exists() and stamp.read_text() == wanted:
        print(f"setup: {venv.name} is up to date")
        return
    if not venv_python(venv).exists():
        print(f"setup: creating {venv.name}", flush=True)
        subprocess.run([find_python311(), "-m", "venv", str(venv)], check=True)
    print(f"setup: installing {' '.join(wanted_lines)} into {venv.name} (bpy is ~370 MB; the first "
          f"run takes minutes)", flush=True)
    subprocess.run([str(venv_python(venv)), "-m", "pip", "install", "--disable-pip-version-check",
                    "-q", *wanted_lines], check=True)
    stamp.write_text(wanted)
    print(f"setup: {venv.name} done")


def setup() -> None:
    for venv in (*VENVS, *BARE_VENVS.values()):
        setup_venv(venv)


def in_venv() -> bool:
    return Path(sys.prefix).resolve() == VENV.resolve()


def reexec_in_venv() -> None:
    setup_venv(VENV)
    os.execv(str(venv_python()), [str(venv_python()), str(Path(__file__)), *sys.argv[1:]])


def run_module(module: str, args: list) -> int:
    return subprocess.call([sys.executable, "-m", module, *args], cwd=ROOT)


# ---- test ----------------------------------------------------------------------------------

BPY45_TESTS = ("test_addon_", "test_blender_")  # the suites that need only bpy, torch and numpy


def addon_test_args(args: list) -> list:
    """pytest arguments for the bpy 4.5 run: the add-on and Blender tests, or those of `args`'
    test paths (the other suites need the main venv's packages)."""
    def is_path(a):
        return not a.startswith("-") and (ROOT / a.split("::")[0]).exists()
    paths = [a for a in args if is_path(a)]
    options = [a for a in args if not is_path(a)]
    if not paths:
        return sorted(str(p.relative_to(ROOT)) for p in (ROOT / "tests").glob("test_*.py")
                      if p.name.startswith(BPY45_TESTS)) + options
    addon = [a for a in paths if Path(a.split("::")[0]).name.startswith(BPY45_TESTS)]
    return addon + options if addon else []


def test(args: list) -> int:
    """Both runs, labelled; fails if either fails and says which."""
    runs = [("bpy 5.0 (.venv)", sys.executable, args)]
    args45 = addon_test_args(args)
    if args45:
        setup_venv(ROOT / ".venv-blender45")
        runs.append(("bpy 4.5 LTS (.venv-blender45), add-on tests",
                     str(venv_python(ROOT / ".venv-blender45")), args45))
    results = []
    for label, python, run_args in runs:
        print(f"\n===== test: {label}: pytest -q {' '.join(run_args)}", flush=True)
        results.append((label, subprocess.call([python, "-m", "pytest", "-q", *run_args], cwd=ROOT)))
    print()
    for label, rc in results:
        print(f"test: {label}: {'passed' if rc == 0 else f'FAILED (exit {rc})'}")
    return next((rc for _, rc in results if rc), 0)


# ---- package -------------------------------------------------------------------------------

def manifest_version() -> str:
    import tomllib  # Python 3.11+, which only the venv is sure to be
    return tomllib.loads(MANIFEST.read_text())["version"]


def blender_ext() -> Path:
    """Blender's extension command line, as bundled in this interpreter's bpy wheel."""
    spec = importlib.util.find_spec("bpy")
    if spec is None:
        sys.exit("build.py: bpy is not installed in this Python; run `python3 build.py setup`")
    for location in spec.submodule_search_locations:
        found = sorted(Path(location).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
        if found:
            return found[-1]
    sys.exit(f"build.py: no bl_pkg/cli/blender_ext.py in {spec.origin}'s bpy; reinstall bpy")


def run_blender_ext(*args) -> None:
    cmd = [sys.executable, str(blender_ext()), *map(str, args)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(f"blender_ext {args[0]} failed: {(done.stdout + done.stderr).strip()}")


def shipped_model() -> Path:
    """The model file the add-on looks for (sar_addon.sequence.DEFAULT_MODEL; numpy, so only
    once this runs in the venv)."""
    from sar_addon.core.models import DEFAULT_MODEL
    return DEFAULT_MODEL


def stage_addon(stage: Path, model, manifest: str) -> None:
    """The zip's root must be the add-on package (manifest beside __init__.py): stage it so,
    with `model` (default: the shipped one) under the shipped model's name."""
    shipped = shipped_model()
    model = Path(model or shipped)
    if not model.is_file():
        raise FileNotFoundError(f"{model} is missing; create it with `python3 build.py export`")
    shutil.copytree(ADDON, stage, dirs_exist_ok=True,
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc", shipped.name))
    (stage / MANIFEST.name).write_text(manifest)
    shutil.copy2(model, stage / shipped.name)


def build_extension(out_dir: Path, model: Path = None) -> Path:
    """Build and validate the small extension zip in `out_dir`, with `model` bundled as
    sar_model.pt and torch left to the add-on's Install PyTorch button."""
    out_dir = Path(out_dir)
    zip_path = out_dir / f"sar_inbetween-{manifest_version()}.zip"
    with tempfile.TemporaryDirectory() as tmp:
        stage = Path(tmp) / "sar_inbetween"
        stage_addon(stage, model, MANIFEST.read_text())
        out_dir.mkdir(parents=True, exist_ok=True)
        zip_path.unlink(missing_ok=True)
        run_blender_ext("build", "--source-dir", stage, "--output-filepath", zip_path)
        run_blender_ext("validate", zip_path)
    return zip_path


# Blender's platform names and pip's wheel platform for each. torch 2.13's macOS wheel is built for
# macOS 14; its Linux wheel on PyPI is the CUDA build, so Linux asks for the "+cpu" one.
PLATFORMS = {"linux-x64": "manylinux_2_28_x86_64", "windows-x64": "win_amd64",
             "macos-arm64": "macosx_14_0_arm64"}
BLENDER_PYTHON = "3.11"  # Blender 4.5 and 5.0
TORCH_CPU_INDEX = "https://download.pytorch.org/whl/cpu"
# Of torch's requirements, `import torch` and running a TorchScript model need typing-extensions
# only. sympy, mpmath, networkx, jinja2, markupsafe, fsspec, filelock and setuptools serve
# torch.compile, torch.fx, torch.export, the hub and C++ extensions, which the add-on never uses;
# test_addon_bundle fills a clip in a Python that has none of them.
TORCH_RUNTIME = ("typing-extensions>=4.10.0",)


def this_platform() -> str:
    """This machine in Blender's platform names, as blender_ext names it."""
    import platform
    system, machine = platform.system().lower(), platform.machine().lower()
    system = {"darwin": "macos"}.get(system, system)
    machine = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64"}.get(machine, machine)
    return f"{system}-{machine}"


def download_wheels(platform: str, dest: Path) -> None:
    """pip-download torch's CPU wheel for Blender's Python on `platform`, and the wheels it runs
    with, into `dest`: from pip's configured indexes, then (Linux) PyTorch's CPU index."""
    linux = platform.startswith("linux")
    torch = f"torch=={pinned('torch')}" + ("+cpu" if linux else "")
    cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "-q", "--no-deps",
           "--only-binary", ":all:", "--platform", PLATFORMS[platform], "--python-version",
           BLENDER_PYTHON, "--implementation", "cp", "--dest", str(dest), torch, *TORCH_RUNTIME]
    for attempt in ([cmd, cmd + ["--extra-index-url", TORCH_CPU_INDEX]] if linux else [cmd]):
        done = subprocess.run(attempt, capture_output=True, text=True)
        if done.returncode == 0:
            return
    errors = [ln for ln in done.stderr.splitlines() if ln.startswith("ERROR:")]
    raise RuntimeError(f"pip found no {torch} wheel for {platform} ({PLATFORMS[platform]}, Python "
                       f"{BLENDER_PYTHON}) ({errors[0] if errors else f'exit {done.returncode}'}); "
                       f"check the network and pip's index, or leave {platform} out of --platforms")


def bundled_manifest(text: str, platforms: list, wheels: list) -> str:
    """The manifest `text` with `platforms` and `wheels` declared and no network permission:
    the bundled zips never run pip."""
    lines = [ln for ln in text.splitlines() if not ln.startswith("network =")]
    first_table = next(i for i, ln in enumerate(lines) if ln.startswith("["))
    keys = [f"platforms = {json.dumps(platforms)}", "wheels = [",
            *(f'  "./wheels/{w}",' for w in wheels), "]", ""]
    return "\n".join(lines[:first_table] + keys + lines[first_table:]) + "\n"


def build_bundled(out_dir: Path, model: Path = None, platforms=None) -> list:
    """Build and validate one zip per platform, each with torch's CPU wheel and its run-time wheels,
    which Blender installs with the extension. Every wheel is fetched before a zip is written."""
    platforms = list(platforms or [this_platform()])
    unknown = [p for p in platforms if p not in PLATFORMS]
    if unknown:
        raise ValueError(f"no torch wheel is known for platform {unknown[0]}; "
                         f"use --platforms with some of {','.join(PLATFORMS)}")
    out_dir = Path(out_dir)
    zips = [out_dir / f"sar_inbetween-{manifest_version()}-{p.replace('-', '_')}.zip" for p in platforms]
    with tempfile.TemporaryDirectory() as tmp:
        stage = Path(tmp) / "sar_inbetween"
        for p in platforms:
            download_wheels(p, stage / "wheels")
        wheels = sorted(w.name for w in (stage / "wheels").glob("*.whl"))
        stage_addon(stage, model, bundled_manifest(MANIFEST.read_text(), platforms, wheels))
        out_dir.mkdir(parents=True, exist_ok=True)
        for z in zips:
            z.unlink(missing_ok=True)
        run_blender_ext("build", "--source-dir", stage, "--output-dir", out_dir, "--split-platforms")
        for z in zips:
            run_blender_ext("validate", z)
    return zips


def package(args: list) -> int:
    import argparse
    p = argparse.ArgumentParser(prog="build.py package", description=COMMANDS["package"])
    p.add_argument("--bundle-torch", action="store_true",
                   help="one zip per platform with PyTorch (CPU) inside: no pip, no network")
    p.add_argument("--platforms", type=lambda s: s.split(","),
                   help=f"with --bundle-torch: some of {','.join(PLATFORMS)} (default: {this_platform()})")
    a = p.parse_args(args)
    if a.platforms and not a.bundle_torch:
        p.error("--platforms needs --bundle-torch")
    try:
        zips = build_bundled(ROOT / "dist", platforms=a.platforms) if a.bundle_torch else [
            build_extension(ROOT / "dist")]
    except (RuntimeError, ValueError, FileNotFoundError) as e:
        print(f"package: {e}", file=sys.stderr)
        return 1
    for z in zips:
        print(f"package: built and validated {z.relative_to(ROOT)} ({z.stat().st_size / 1e6:.1f} MB)")
    return 0


COMMANDS = {
    "setup": "create .venv and .venv-blender45 with the pinned requirements, and bpy-only twins",
    "demo": "key a few poses, fill them with SAR and Blender's default: out/demo.blend and PNGs",
    "test": "run the test suite, then the add-on tests on bpy 4.5 (extra arguments go to pytest)",
    "cache": "parse the BVH data (--data once per folder or zip) into the sharded cache, write the split",
    "eval": "evaluate every method and regenerate docs/RESULTS.md",
    "train": "train the SAR model (resumes from its checkpoint; --nproc N: N processes under torchrun)",
    "export": "export the trained model to TorchScript in sar_addon/",
    "bench": "measure latency, throughput, bpy fill and write speed, memory: docs/bench.json, docs/BENCH.md",
    "package": "build and validate dist/sar_inbetween-VERSION.zip (--bundle-torch: per-platform zips with PyTorch)",
}
MODULES = {"cache": "model.train.data", "eval": "model.eval.evaluate", "train": "model.train.trainer",
           "export": "model.net.export", "demo": "model.tools.demo",
           "bench": "model.tools.bench"}


def main() -> int:
    if len(sys.argv) < 2 or sys.argv[1] not in COMMANDS:
        print("usage: python3 build.py COMMAND [ARGS...]\n\ncommands:")
        for name, help_ in COMMANDS.items():
            print(f"  {name:8} {help_}")
        return 0 if len(sys.argv) > 1 and sys.argv[1] in ("-h", "--help") else 2
    cmd, args = sys.argv[1], sys.argv[2:]
    if cmd == "setup":
        setup()
        return 0
    if not in_venv():
        reexec_in_venv()
    if cmd == "test":
        return test(args)
    if cmd == "package":
        return package(args)
    return run_module(MODULES[cmd], args)


if __name__ == "__main__":
    sys.exit(main())
