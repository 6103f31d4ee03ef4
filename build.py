#!/usr/bin/env python3
"""The one entry point: set-up, tests, training, evaluation and packaging.

Every subcommand but `setup` re-runs itself inside `.venv`, creating it first if it is
missing, so that `python3 build.py test` works on a fresh clone. `test` also runs the add-on
tests in `.venv-blender45` (bpy 4.5 LTS), the oldest Blender the manifest allows.
"""
import hashlib
import importlib.util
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
ADDON = ROOT / "sar_addon"
MANIFEST = ROOT / "blender_manifest.toml"
MODEL = ADDON / "sar_model.pt"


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


def setup_venv(venv: Path) -> None:
    """Create `venv` with its pinned requirements, unless its stamp says they are installed."""
    requirements = VENVS[venv]
    stamp = venv / ".requirements.sha256"
    wanted = hashlib.sha256(requirements.read_bytes()).hexdigest()
    if venv_python(venv).exists() and stamp.exists() and stamp.read_text() == wanted:
        print(f"setup: {venv.name} is up to date")
        return
    if not venv_python(venv).exists():
        print(f"setup: creating {venv.name}", flush=True)
        subprocess.run([find_python311(), "-m", "venv", str(venv)], check=True)
    print(f"setup: installing {requirements.name} into {venv.name} (bpy is ~370 MB; the first run "
          f"takes minutes)", flush=True)
    subprocess.run([str(venv_python(venv)), "-m", "pip", "install", "--disable-pip-version-check",
                    "-q", "-r", str(requirements)], check=True)
    stamp.write_text(wanted)
    print(f"setup: {venv.name} done")


def setup() -> None:
    for venv in VENVS:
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


def build_extension(out_dir: Path, model: Path = MODEL) -> Path:
    """Build and validate the extension zip in `out_dir`, with `model` bundled as sar_model.pt.

    The zip's root must be the add-on package (manifest beside __init__.py), so the package is
    staged with the manifest in a temporary folder; Blender's own tool builds and checks it.
    """
    model = Path(model)
    if not model.is_file():
        raise FileNotFoundError(f"{model} is missing; create it with `python3 build.py export`")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    zip_path = out_dir / f"sar_inbetween-{manifest_version()}.zip"
    python, tool = sys.executable, str(blender_ext())
    with tempfile.TemporaryDirectory() as tmp:
        stage = Path(tmp) / "sar_inbetween"
        shutil.copytree(ADDON, stage, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "sar_model.pt"))
        shutil.copy2(MANIFEST, stage / MANIFEST.name)
        shutil.copy2(model, stage / "sar_model.pt")
        zip_path.unlink(missing_ok=True)
        for cmd in ([python, tool, "build", "--source-dir", str(stage), "--output-filepath", str(zip_path)],
                    [python, tool, "validate", str(zip_path)]):
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode:
                raise RuntimeError(f"blender_ext {cmd[2]} failed: {(done.stdout + done.stderr).strip()}")
    return zip_path


def package(args: list) -> int:
    if args:
        print(f"build.py: package takes no arguments, not {' '.join(args)}", file=sys.stderr)
        return 2
    zip_path = build_extension(ROOT / "dist", MODEL)
    print(f"package: built and validated {zip_path.relative_to(ROOT)} "
          f"({zip_path.stat().st_size / 1e6:.1f} MB)")
    return 0


COMMANDS = {
    "setup": "create .venv and .venv-blender45 with the pinned requirements",
    "demo": "key a few poses, fill them with SAR and Blender's default: out/demo.blend and PNGs",
    "test": "run the test suite, then the add-on tests on bpy 4.5 (extra arguments go to pytest)",
    "cache": "parse the BVH data into the compressed array cache and write the split",
    "eval": "evaluate every method and regenerate docs/RESULTS.md",
    "train": "train the SAR model (resumes from its checkpoint)",
    "export": "export the trained model to TorchScript in sar_addon/",
    "bench": "measure latency, throughput, bpy fill and write speed, memory: docs/BENCH.md",
    "package": "build and validate the extension zip dist/sar_inbetween-VERSION.zip",
}
MODULES = {"cache": "model.data", "eval": "model.evaluate", "train": "model.train",
           "export": "model.export", "demo": "model.demo",
           "bench": "model.bench"}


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
    if cmd == "package" and not MODEL.is_file():
        sys.exit(f"build.py: {MODEL.relative_to(ROOT)} is missing; create it with `python3 build.py export`")
    if not in_venv():
        reexec_in_venv()
    if cmd == "test":
        return test(args)
    if cmd == "package":
        return package(args)
    return run_module(MODULES[cmd], args)


if __name__ == "__main__":
    sys.exit(main())
