"""The batch command under faults (issue 40): killed mid-fill it leaves no partial output, a full
disk gives one clear line and no partial file, and its progress shows on a terminal only."""
import contextlib
import io
import os
import pty
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import synthetic_bvh  # noqa: E402
from sar_addon import batch  # noqa: E402
from sar_addon.core.models import DEFAULT_MODEL  # noqa: E402
from sar_addon.core.progress import TerminalProgress  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_shows_on_a_terminal_and_not_in_a_pipe():
    tty, pipe = Terminal(), io.StringIO()
    for stream in (tty, pipe):
        shown = TerminalProgress(stream, "filling")
        for x in (0.0, 0.004, 0.5, 1.0):
            shown(x)
        shown.done()
    assert tty.getvalue() == "\rfilling   0%\rfilling  50%\rfilling 100%\r\033[K"
    assert pipe.getvalue() == ""


def test_sigkill_mid_fill_leaves_the_old_output_and_no_partial_file(tmp_path):
    """The command runs on a terminal (a pty, so that it prints its progress); once the progress
    shows, the fill is under way, and SIGKILL stops it there."""
    synthetic_bvh(tmp_path / "long.bvh", n_frames=1201)
    out = tmp_path / "out.bvh"
    out.write_text("the previous output\n")
    before = sorted(p.name for p in tmp_path.iterdir())
    master, slave = pty.openpty()
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "sar_addon.batch", str(tmp_path / "long.bvh"),
                             "--key-every", "20", "--model", str(DEFAULT_MODEL), "--output", str(out)],
                            cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=slave, env=env)
    os.close(slave)
    seen, deadline = b"", time.monotonic() + 300
    try:
        while b"%" not in seen and time.monotonic() < deadline and proc.poll() is None:
            if select.select([master], [], [], 1.0)[0]:
                with contextlib.suppress(OSError):
                    seen += os.read(master, 1024)
        assert b"filling 1140 frames" in seen, seen
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(60) == -signal.SIGKILL, "the fill ended before it was killed"
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    assert out.read_text() == "the previous output\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == before


@contextlib.contextmanager
def full_disk(tmp_path, monkeypatch):
    """A folder on a 16 KiB tmpfs (mounted here where this runs as root), else one whose writes
    raise ENOSPC past 16 KiB (a patched writer)."""
    folder = tmp_path / "tiny"
    folder.mkdir()
    mounted = os.geteuid() == 0 and subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", str(folder)],
        capture_output=True).returncode == 0
    if not mounted:
        import builtins
        real_open = builtins.open

        def small_open(path, mode="r", *a, **k):
            f = real_open(path, mode, *a, **k)
            if "w" in mode and str(path).startswith(str(folder)):
                write = f.write

                def limited(data):
                    if f.tell() + len(data) > 16384:
                        raise OSError(28, os.strerror(28))
                    return write(data)
                f.write = limited
            return f
        monkeypatch.setattr(builtins, "open", small_open)
    try:
        yield folder
    finally:
        if mounted:
            subprocess.run(["umount", str(folder)], check=True)


@pytest.mark.parametrize("suffix", [".bvh", ".blend"])
def test_a_full_disk_gives_one_line_and_no_partial_file(tmp_path, monkeypatch, capsys, suffix):
    synthetic_bvh(tmp_path / "clip.bvh", n_frames=121)
    with full_disk(tmp_path, monkeypatch) as folder:
        if suffix == ".blend" and not os.path.ismount(folder):
            pytest.skip("Blender's own writer needs a real full disk (a tmpfs mounted as root)")
        out = folder / f"out{suffix}"
        rc = batch.main([str(tmp_path / "clip.bvh"), "--key-every", "30", "--method", "slerp",
                         "--output", str(out)])
        _, err = capsys.readouterr()
        left = sorted(p.name for p in folder.iterdir())
    lines = err.strip().splitlines()
    assert rc == 1 and len(lines) == 1, err
    assert lines[0].startswith(f"sar_addon.batch: error: could not write {out}: "), lines[0]
    assert "nothing was written" in lines[0]
    assert left == []
