#!/usr/bin/env python3
"""The one entry point: set-up, tests, training, evaluation and packaging.

Every subcommand but `setup` re-runs itself inside `.venv`, creating it first if it is
missing, so that `python3 build.py test` works on a fresh clone.
"""
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
REQUIREMENTS = ROOT / "requirements.txt"
STAMP = VENV / ".requirements.sha256"


def venv_python() -> Path:
    return VENV / "bin" / "python"


def find_python311() -> str:
    if sys.version_info[:2] == (3, 11):
        return sys.executable
    found = shutil.which("python3.11")
    if found:
        return found
    sys.exit("build.py: Python 3.11 is needed (bpy 5.0 wheels are built for it); "
             "install python3.11 and run `python3.11 build.py setup`.")


def setup() -> None:
    wanted = hashlib.sha256(REQUIREMENTS.read_bytes()).hexdigest()
    if venv_python().exists() and STAMP.exists() and STAMP.read_text() == wanted:
        print("setup: .venv is up to date")
        return
    if not venv_python().exists():
        print("setup: creating .venv", flush=True)
        subprocess.run([find_python311(), "-m", "venv", str(VENV)], check=True)
    print("setup: installing requirements.txt (bpy is ~370 MB; the first run takes minutes)",
          flush=True)
    subprocess.run([str(venv_python()), "-m", "pip", "install", "--disable-pip-version-check",
                    "-q", "-r", str(REQUIREMENTS)], check=True)
    STAMP.write_text(wanted)
    print("setup: done")


def in_venv() -> bool:
    return Path(sys.prefix).resolve() == VENV.resolve()


def reexec_in_venv() -> None:
    setup()
    os.execv(str(venv_python()), [str(venv_python()), str(Path(__file__)), *sys.argv[1:]])


def run_module(module: str, args: list) -> int:
    return subprocess.call([sys.executable, "-m", module, *args], cwd=ROOT)


COMMANDS = {
    "setup": "create .venv with the pinned requirements",
    "test": "run the test suite (extra arguments go to pytest)",
    "cache": "parse the BVH data into the compressed array cache and write the split",
    "eval": "evaluate every method and regenerate docs/RESULTS.md",
    "train": "train the SAR model (resumes from its checkpoint)",
    "export": "export the trained model to TorchScript in sar_addon/",
}
MODULES = {"cache": "model.data", "eval": "model.evaluate", "train": "model.train",
           "export": "model.export"}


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
        return subprocess.call([sys.executable, "-m", "pytest", "-q", *args], cwd=ROOT)
    return run_module(MODULES[cmd], args)


if __name__ == "__main__":
    sys.exit(main())
