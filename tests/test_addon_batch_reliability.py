"""Never lose the user's motion (issue 11): each way a careless run lost or poisoned data, and each
unclear or late error, gets one line naming the problem, exit code 1, no output file, and an
untouched input; the operator puts the action back on any failure and one undo removes a fill."""
import hashlib
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, model_file, synthetic_bvh, thin  # noqa: E402
import sar_addon  # noqa: E402
from sar_addon import batch  # noqa: E402
from sar_addon.blender import fcurves, fill  # noqa: E402
from sar_addon.blender.fcurves import channelbag  # noqa: E402
from sar_addon.core.bvh import read_bvh, split_lines  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FRAMES = 95


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A 95-frame BVH, an untrained model file, a .blend keyed on 1, 31, 61 and 91, and broken
    model files (fewer frames than asked; values of 1e30)."""
    d = tmp_path_factory.mktemp("rel")
    bvh = synthetic_bvh(d / "clip.bvh", n_frames=FRAMES)
    model = model_file(d / "model.pt", bvh)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = import_bvh(d / "clip.bvh")
    thin(arm, [1, 31, 61, 91])
    bpy.ops.wm.save_as_mainfile(filepath=str(d / "keys.blend"))
    return {"dir": d, "bvh": d / "clip.bvh", "clip": bvh, "model": model, "blend": d / "keys.blend",
            "short": broken_model(model, d / "short.pt", 0), "huge": broken_model(model, d / "huge.pt", 1)}


def broken_model(good, path, how):
    import torch
    from typing import Tuple
    from model.net.export import script

    class Broken(torch.nn.Module):
        def __init__(self, inner, how: int):
            super().__init__()
            self.inner = inner
            self.joint_names = list(inner.joint_names)
            self.parent_list = list(inner.parent_list)
            self.register_buffer("offsets", inner.offsets.clone())
            self.max_frames, self.version, self.fps, self.how = int(inner.max_frames), "broken", float(inner.fps), how

        @torch.jit.export
        def fill(self, rotations: torch.Tensor, root: torch.Tensor, known: torch.Tensor, graph: str,
                 spacing: int) -> Tuple[torch.Tensor, torch.Tensor]:
            r, t = self.inner.fill(rotations, root, known, graph, spacing)
            if self.how == 0:
                return r[:, :-1], t[:, :-1]
            return r * 0 + 1e30, t

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return x

    script(Broken(torch.jit.load(str(good)), how)).save(str(path))
    return path


def digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def run(capsys, *args):
    rc = batch.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def refused(capsys, tmp_path, inputs, *args, message, output=None):
    """Run the batch command, expect exit code 1 with `message` on one error line, no output file
    (`output`, default out.bvh, added to the arguments unless they name one) and every input byte
    for byte as before."""
    before = {p: digest(p) for p in inputs}
    out = Path(output) if output else tmp_path / "out.bvh"
    if "--output" not in args:
        args += ("--output", out)
    rc, _, err = run(capsys, *args)
    assert rc == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sar_addon.batch: error: "), err
    assert message in lines[0], lines[0]
    assert not out.exists() or out in inputs or out.is_dir()
    assert {p: digest(p) for p in inputs} == before
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    return lines[0]


def frame_lines(path):
    lines = split_lines(Path(path).read_text())
    m = next(i for i, l in enumerate(lines) if l.strip() == "MOTION")
    return lines[:m + 3], [l for l in lines[m + 3:] if l.split()]


def bvh_with(files, tmp_path, name, frame, column, value):
    """A copy of the clip with one motion value replaced (frame counted from 0)."""
    head, rows = frame_lines(files["bvh"])
    row = rows[frame].split()
    row[column] = value
    rows[frame] = " ".join(row) + "\n"
    path = tmp_path / name
    path.write_text("".join(head + rows))
    return path


# ---- 1. the output is never the input ------------------------------------------------------

def test_1_output_is_never_the_input(files, tmp_path, capsys):
    src = tmp_path / "v.bvh"
    src.write_bytes(files["bvh"].read_bytes())
    original = src.read_bytes()
    for same in (src, tmp_path / "sub" / ".." / "v.bvh"):
        (tmp_path / "sub").mkdir(exist_ok=True)
        refused(capsys, tmp_path, [src], src, "--key-every", "30", "--method", "bezier",
                "--output", same,
                message=f"output {same} is the input; give another --output, or --overwrite to "
                        f"replace it (the input is kept as v.bvh.bak)")
        assert not (tmp_path / "v.bvh.bak").exists()
    rc, _, err = run(capsys, src, "--key-every", "30", "--method", "bezier", "--output", src, "--overwrite")
    assert rc == 0, err
    assert (tmp_path / "v.bvh.bak").read_bytes() == original and src.read_bytes() != original
    filled = src.read_bytes()
    refused(capsys, tmp_path, [src], src, "--key-every", "30", "--method", "bezier", "--output", src,
            "--overwrite", message="v.bvh.bak already exists and --overwrite never "
                                                        "replaces a backup; move it away first")
    assert src.read_bytes() == filled and (tmp_path / "v.bvh.bak").read_bytes() == original


# ---- 2. ranges are clipped to the clip and never delete frames -------------------------------

@pytest.mark.parametrize("frames, keys, note", [
    ("1:1000", [1, 31, 61, 91], "--frames 1:1000 clipped to 1:95, the clip's frames 1..95"),
    ("-100:50", [1, 31], "--frames -100:50 clipped to 1:50, the clip's frames 1..95"),
])
def test_2_frames_are_clipped_and_nothing_outside_the_keys_changes(files, tmp_path, capsys, frames, keys, note):
    out = tmp_path / "o.bvh"
    rc, stdout, err = run(capsys, files["bvh"], "--key-every", "30", f"--frames={frames}",
                          "--method", "bezier", "--output", out)
    assert rc == 0, err
    assert note in stdout and f"kept {len(keys)} keys ({', '.join(map(str, keys))})" in stdout
    head_in, rows_in = frame_lines(files["bvh"])
    head_out, rows_out = frame_lines(out)
    assert head_out == head_in and len(rows_out) == FRAMES
    changed = [f + 1 for f in range(FRAMES) if rows_out[f] != rows_in[f]]  # Blender frames
    assert changed == [f for f in range(keys[0] + 1, keys[-1]) if f not in keys]


# ---- 3. a .blend's keys: kept frames must hold keys, and only the span changes ---------------

@pytest.mark.parametrize("args, message", [
    (["--keys", "1,31,75"], "frame(s) 75 hold no key on every mapped bone's channel (whole-pose keys "
                            "are on 1, 31, 61, 91); keep keyed frames (--keys), or key the whole pose there first"),
    (["--key-every", "20"], "frame(s) 21, 41, 81 hold no key"),
])
def test_3_blend_keys_are_never_dropped_for_frames_without_keys(files, tmp_path, capsys, args, message):
    refused(capsys, tmp_path, [files["blend"]], files["blend"], *args, "--method", "slerp",
            output=tmp_path / "out.blend", message=message)


def test_3_blend_fill_changes_only_the_kept_keys_span(files, tmp_path, capsys):
    out = tmp_path / "out.blend"
    rc, _, err = run(capsys, files["blend"], "--keys", "1,61", "--method", "slerp", "--output", out)
    assert rc == 0, err
    bpy.ops.wm.open_mainfile(filepath=str(files["blend"]))
    before = curves_co(bpy.data.objects["clip"])
    bpy.ops.wm.open_mainfile(filepath=str(out))
    after = curves_co(bpy.data.objects["clip"])
    for key, co in before.items():
        kept = co[(co[:, 0] <= 1) | (co[:, 0] >= 61)]
        np.testing.assert_array_equal(after[key][(after[key][:, 0] <= 1) | (after[key][:, 0] >= 61)], kept)
        if "rotation" in key[0]:
            assert after[key][:, 0].tolist() == list(range(1, 62)) + [91]


# ---- 4. NaN or infinite values are refused, whatever the method -----------------------------

@pytest.mark.parametrize("method", ["sar", "slerp", "bezier"])
@pytest.mark.parametrize("column, value, channel", [(15, "nan", "Spine Zrotation"),
                                                    (6, "inf", "Hips Xposition")])
def test_4_non_finite_bvh_values_are_refused(files, tmp_path, capsys, method, column, value, channel):
    bad = bvh_with(files, tmp_path, "bad.bvh", 30, column, value)
    line = len(frame_lines(bad)[0]) + 31
    refused(capsys, tmp_path, [bad], bad, "--key-every", "30", "--method", method, "--model", files["model"],
            message=f"{bad}:{line}: frame 30 (counting from 0), channel {channel}, is {value}, not a finite number")


def test_4_non_finite_blend_key_is_refused_with_bezier(files, tmp_path, capsys):
    bpy.ops.wm.open_mainfile(filepath=str(files["blend"]))
    fc = channelbag(bpy.data.objects["clip"]).fcurves.find('pose.bones["Hips"].location', index=2)
    co = np.empty(2 * len(fc.keyframe_points), np.float32)
    fc.keyframe_points.foreach_get("co", co)
    co[3] = np.nan  # the key on frame 31
    fc.keyframe_points.foreach_set("co", co)
    bad = tmp_path / "nan.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(bad))
    refused(capsys, tmp_path, [bad], bad, "--keys", "1,31,61", "--method", "bezier", output=tmp_path / "o.blend",
            message="bone 'Hips' has a NaN or infinite value at frame 31; fix that key first")


# ---- 5. keys outside the clip ---------------------------------------------------------------

@pytest.mark.parametrize("args, message", [
    (["--keys", "1,31,500"], "--keys 500 lie(s) outside the clip's frames 1..95; keep frames inside it"),
    (["--keys", "0,30,60"], "--keys 0 lie(s) outside the clip's frames 1..95 (a BVH's first frame is frame 1)"),
    (["--keys", "1,31,61", "--frames", "1:40"],
     "--keys 61 lie(s) outside frames 1..40 (--frames within the clip's frames 1..95)"),
])
def test_5_keys_outside_the_clip_are_refused(files, tmp_path, capsys, args, message):
    refused(capsys, tmp_path, [files["bvh"]], files["bvh"], *args, "--method", "slerp", message=message)


# ---- 6. a broken model file is named, and nothing is written --------------------------------

@pytest.mark.parametrize("which, message", [("short", "returned shapes"), ("huge", "far outside any pose")])
def test_6_broken_model_output_is_refused(files, tmp_path, capsys, which, message):
    line = refused(capsys, tmp_path, [files["bvh"], files[which]], files["bvh"], "--key-every", "30",
                   "--model", files[which], message=message)
    assert f"model file {files[which]}" in line


# ---- 7. malformed BVH files get FILE:LINE, not Blender's traceback ---------------------------

MALFORMED = {
    "empty": (b"", ":1: missing HIERARCHY"),
    "truncated": (None, None),
    "binary": (b"HIERARCHY\nROOT \x89PNG\r\n\x1a\n\x00\xff", ":2: byte 0x89 is not text (UTF-8)"),
    "non-numeric": (None, "non-numeric value 'abc'"),
}


@pytest.mark.parametrize("kind", list(MALFORMED))
def test_7_malformed_bvh_gets_one_line(files, tmp_path, capsys, kind):
    data, message = MALFORMED[kind]
    text = files["bvh"].read_text()
    if kind == "truncated":
        data = text[:text.index("JOINT Chest")].encode() + b"MOTION\n"
        message = f":{len(data.splitlines())}: expected '}}' before MOTION (unbalanced braces?)"
    elif kind == "non-numeric":
        data = bvh_with(files, tmp_path, "x.bvh", 3, 5, "abc").read_bytes()
    bad = tmp_path / f"{kind}.bvh"
    bad.write_bytes(data)
    refused(capsys, tmp_path, [bad], bad, "--key-every", "30", "--method", "slerp",
            message=f"{bad}{message}" if kind != "non-numeric" else message)


def test_7_command_line_prints_one_line_and_no_traceback(files, tmp_path):
    bad = tmp_path / "bad.bvh"
    bad.write_bytes(b"\x00\x01garbage")
    done = subprocess.run([sys.executable, "-m", "sar_addon.batch", str(bad), "--key-every", "30",
                           "--output", str(tmp_path / "o.bvh")], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 1
    assert done.stderr.strip() == f"sar_addon.batch: error: {bad}:1: missing HIERARCHY; a BVH file starts with it"
    assert not (tmp_path / "o.bvh").exists()


# ---- 8. output paths are checked before the fill --------------------------------------------

def read_only_folder(tmp_path):
    if os.geteuid() == 0:  # root writes anywhere it may; /sys refuses even root
        return Path("/sys")
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    return d


@pytest.mark.parametrize("where, message", [
    ("missing/o.bvh", "does not exist; create it or choose another --output"),
    ("o.fbx", "must end in .blend or .bvh"),
    ("READONLY/o.bvh", "is not writable"),
    ("clip.txt/o.bvh", "is not a folder"),
    (".", "is a folder"),
])
def test_8_bad_output_paths_fail_before_anything_runs(files, tmp_path, capsys, where, message):
    (tmp_path / "clip.txt").write_text("")
    out = tmp_path / where if "READONLY" not in where else read_only_folder(tmp_path) / "o.bvh"
    # a missing model file would fail the fill: the output is checked first
    line = refused(capsys, tmp_path, [files["bvh"]], files["bvh"], "--key-every", "30", "--model",
                   tmp_path / "no-model.pt", "--output", out, output=out, message=message)
    assert "model" not in line.replace(str(tmp_path), "")


# ---- 9. precise messages -------------------------------------------------------------------

@pytest.mark.parametrize("args, message", [
    (["--key-every", "0"], "--key-every must be at least 1 frame, not 0"),
    (["--key-every", "-5"], "--key-every must be at least 1 frame, not -5"),
    (["--keys", ""], "--keys is empty; give the frames to keep separated by commas, e.g. --keys 1,31,61"),
    (["--keys", "1"], "--keys '1' names one frame; a fill needs at least two"),
    (["--keys", "1,x"], "--keys '1,x' must be whole frames separated by commas"),
    (["--frames", "300:400", "--key-every", "30"], "--frames 300:400 lies outside the clip's frames 1..95"),
    (["--frames", "50:10", "--key-every", "30"], "--frames 50:10 is empty"),
    ([], "every frame of 1..95 holds a key, so there is nothing to fill; choose the frames to keep"),
])
def test_9_precise_messages(files, tmp_path, capsys, args, message):
    refused(capsys, tmp_path, [files["bvh"]], files["bvh"], *args, "--method", "slerp", message=message)


@pytest.mark.parametrize("frame_time", ["0", "-0.01", "nan"])
def test_9_frame_time_must_be_positive(files, tmp_path, capsys, frame_time):
    bad = tmp_path / "ft.bvh"
    bad.write_text(re.sub(r"Frame Time: .*", f"Frame Time: {frame_time}", files["bvh"].read_text()))
    assert bad.read_text() != files["bvh"].read_text()
    refused(capsys, tmp_path, [bad], bad, "--key-every", "30", "--method", "slerp",
            message="Frame Time must be a positive number of seconds (1/30 s is 0.0333333)")


def test_9_input_folder_and_missing_input(files, tmp_path, capsys):
    refused(capsys, tmp_path, [], tmp_path, "--key-every", "30",
            message=f"input {tmp_path} is a folder; give a .bvh or .blend file")
    refused(capsys, tmp_path, [], tmp_path / "none.bvh", "--key-every", "30",
            message=f"input {tmp_path / 'none.bvh'} does not exist")


# ---- 10. a fill is deterministic -------------------------------------------------------------

def test_10_two_sar_fills_write_identical_bytes(files, tmp_path, capsys):
    outs = [tmp_path / f"{i}.bvh" for i in range(3)]
    for out in outs[:2]:
        rc, _, err = run(capsys, files["bvh"], "--key-every", "30", "--output", out)  # the shipped model
        assert rc == 0, err
    subprocess.run([sys.executable, "-m", "sar_addon.batch", str(files["bvh"]), "--key-every", "30",
                    "--output", str(outs[2])], cwd=ROOT, check=True, capture_output=True)
    assert outs[0].read_bytes() == outs[1].read_bytes() == outs[2].read_bytes()
    assert outs[0].read_bytes() != files["bvh"].read_bytes()


# ---- the operator: nothing changes on failure, one undo removes a fill ----------------------

@pytest.fixture
def keyed(files):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar_addon.register()
    arm = import_bvh(files["bvh"])
    thin(arm, [1, 31, 61, 91])
    yield arm
    sar_addon.unregister()


def key_state(obj):
    cbag = channelbag(obj)
    curves, groups = fcurves.snapshot(cbag)
    return {k: (n, [(name, v.tolist()) for name, v in state]) for k, (n, state) in curves.items()}, groups


def test_operator_failure_leaves_the_action_exactly_as_before(files, keyed, monkeypatch):
    before = key_state(keyed)
    with pytest.raises(RuntimeError, match=f"model file {files['huge']} returned .* far outside any pose"):
        bpy.ops.anim.sar_fill(model_path=str(files["huge"]))
    assert key_state(keyed) == before
    co = curves_co(keyed)
    calls = []

    def crash(fc, *args, **kwargs):  # a bug half-way through writing keys
        calls.append(fc)
        if len(calls) == 5:
            raise IndexError("simulated")
        return real(fc, *args, **kwargs)
    real = fcurves.write_curve
    monkeypatch.setattr(fill, "write_curve", crash)
    with pytest.raises(RuntimeError, match=r"the fill failed \(IndexError: simulated\); the action is unchanged"):
        bpy.ops.anim.sar_fill(model_path=str(files["model"]))
    assert len(calls) == 5 and key_state(keyed) == before
    after = curves_co(keyed)
    assert after.keys() == co.keys() and all(np.array_equal(after[k], co[k]) for k in co)


def test_one_undo_removes_a_fill(files, keyed):
    before = curves_co(keyed)
    bpy.ops.ed.undo_push(message="before the fill")
    # as the UI calls it: an undo step of its own ('EXEC_DEFAULT', undo=True)
    assert bpy.ops.anim.sar_fill('EXEC_DEFAULT', True, model_path=str(files["model"])) == {"FINISHED"}
    key = 'pose.bones["Head"].rotation_euler', 0
    assert len(curves_co(bpy.data.objects["clip"])[key]) == 91 > len(before[key])
    bpy.ops.ed.undo()
    after = curves_co(bpy.data.objects["clip"])
    assert after.keys() == before.keys() and all(np.array_equal(after[k], before[k]) for k in before)
