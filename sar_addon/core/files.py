"""An output file is replaced whole or not at all: written beside itself under a temporary name,
flushed to the disk, then renamed over the old one. A run killed at any point, or a disk that
fills up, leaves the old file (or none) and never a part of a new one."""
import errno
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

from .errors import FillError


@contextmanager
def replacing(path, hint="choose another --output"):
    """A temporary path beside `path` to write to; once the block ends it is synced and renamed
    over `path`. Any failure removes it; an OSError (a full disk, a lost mount) becomes one
    FillError line that names the file, the cause and `hint`."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.resolve().parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        sync_folder(path.resolve().parent)
    except OSError as e:
        full = " (the disk is full)" if e.errno in (errno.ENOSPC, errno.EDQUOT) else ""
        raise FillError(f"could not write {path}: {e.strerror or e}{full}; nothing was written, "
                        f"{hint}") from None
    finally:
        for leftover in Path(tmp).parent.glob(Path(tmp).name + "*"):  # Blender saves via NAME1
            leftover.unlink(missing_ok=True)


def sync_folder(folder):
    """Make a rename in `folder` durable (where the platform can open a folder)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
