"""Add-on preferences: which PyTorch the add-on uses, where it comes from, and how to get one.

The per-platform zips (`build.py package --bundle-torch`) carry torch's CPU wheel, which Blender
installs with the extension into its extensions' site-packages: nothing to do, no network. The
small zip carries none: its "Install PyTorch (CPU)" button runs pip inside Blender's own Python
into the extension's user directory, which Blender keeps across updates of the extension, and
only when the user allows online access.
"""
import functools
import importlib.metadata
import importlib.util
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import bpy

TORCH = "torch==2.13.0"
TORCH_INDEX = "https://download.pytorch.org/whl/cpu"


class InstallError(RuntimeError):
    """The install cannot run or failed; the message says why and what to do."""


def torch_dir():
    """site-packages in the extension's user directory (kept across updates of the extension);
    not created here, since register() asks for it at every start (install_torch creates it)."""
    try:
        return Path(bpy.utils.extension_path_user(__package__, path="site-packages"))
    except ValueError:  # loaded as a plain module, not an installed extension
        return Path(bpy.utils.user_resource("EXTENSIONS", path=".user/sar_inbetween/site-packages"))


@functools.cache
def bundled():
    """True in the zips that carry torch's wheel (in wheels/ at the extension's root)."""
    return any((Path(__file__).resolve().parents[1] / "wheels").glob("torch-*.whl"))


class TorchFound(NamedTuple):
    version: str
    source: str
    folder: str

    @property
    def label(self):
        return f"PyTorch {self.version}, {self.source}"


@functools.cache
def torch_found():
    """The torch that `import torch` loads, or None; looked up once, not at every draw of the
    panel (register and the install clear it). Found without importing torch, which takes seconds."""
    spec = importlib.util.find_spec("torch")
    if spec is None or not spec.origin:
        return None
    site = Path(spec.origin).resolve().parent.parent
    version = next((d.version for d in importlib.metadata.distributions(name="torch", path=[str(site)])),
                   "(version unknown)")
    if site == torch_dir().resolve():
        source = "installed by Install PyTorch"
    elif site.is_relative_to(Path(bpy.utils.user_resource("EXTENSIONS", path=".local")).resolve()):
        source = "bundled with the extension" if bundled() else "from another extension's wheels"
    else:
        source = "from Blender's Python"
    return TorchFound(version, source, str(site))


def missing_text():
    """Why there is no torch, and what to do."""
    if bundled():
        return "PyTorch's bundled wheel is not installed: reinstall the zip made for this platform"
    return "PyTorch is not installed in Blender's Python: press Install PyTorch in the preferences"


def add_torch_path():
    """Make a torch installed by the button importable."""
    path = str(torch_dir())
    if Path(path).is_dir() and path not in sys.path:
        sys.path.append(path)


def pip_command(target):
    return [sys.executable, "-m", "pip", "install", "--disable-pip-version-check",
            "--target", str(target), "--index-url", TORCH_INDEX,
            "--extra-index-url", "https://pypi.org/simple", TORCH]


def install_torch(target, *, online, run=subprocess.run):
    """pip-install the CPU build of torch into `target`; raise InstallError with the reason."""
    if not online:
        raise InstallError("online access is off; allow it (Preferences > System > Network) or "
                           "install torch by hand as the README says")
    Path(target).mkdir(parents=True, exist_ok=True)
    if importlib.util.find_spec("pip") is None:
        run([sys.executable, "-m", "ensurepip", "--upgrade"], capture_output=True, text=True)
    proc = run(pip_command(target), capture_output=True, text=True)
    if proc.returncode != 0:
        lines = [ln for ln in (proc.stderr or proc.stdout or "").splitlines() if ln.strip()]
        raise InstallError(f"pip failed ({lines[-1].strip() if lines else f'exit {proc.returncode}'}); "
                           f"check the network, or install torch by hand as the README says")


class PREFERENCES_OT_sar_install_torch(bpy.types.Operator):
    """Download the CPU build of PyTorch into the extension's user directory"""
    bl_idname = "preferences.sar_install_torch"
    bl_label = "Install PyTorch (CPU)"

    @classmethod
    def poll(cls, context):
        if bundled():
            cls.poll_message_set("This build of the extension bundles PyTorch")
            return False
        if not bpy.app.online_access:
            cls.poll_message_set("Allow online access in Preferences > System > Network")
            return False
        return True

    def execute(self, context):
        target = torch_dir()
        try:
            install_torch(target, online=bpy.app.online_access)
        except InstallError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        add_torch_path()
        torch_found.cache_clear()
        self.report({'INFO'}, f"Installed {TORCH} into {target}")
        return {'FINISHED'}


class SARPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    def draw(self, context):
        layout = self.layout
        found = torch_found()
        if found:
            layout.label(text=found.label, icon='CHECKMARK')
            layout.label(text=found.folder, icon='FILE_FOLDER')
            return
        layout.label(text=missing_text(), icon='ERROR')
        if bundled():
            return  # no button: these zips never run pip
        if not bpy.app.online_access:
            layout.label(text="Allow online access (Preferences > System > Network) to install it")
        layout.operator(PREFERENCES_OT_sar_install_torch.bl_idname, icon='IMPORT')


classes = (PREFERENCES_OT_sar_install_torch, SARPreferences)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    add_torch_path()
    torch_found.cache_clear()
    _register()


def unregister():
    _unregister()
