"""sar_addon.blender.background (issue 40): a fill whose model runs on a worker thread while
Blender's data is read and written on the main thread in short ticks. It writes what the fill
of the same keys writes here and now; Esc, another file, an undo, the armature deleted or its
keys changed while it runs each leave the action exactly as it was, and one undo takes back a
finished fill. bpy as a module has no event loop: the tests tick the job as Blender's timer
would, and call the operator's modal step with the events Blender would send."""
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, model_file, synthetic_bvh, thin  # noqa: E402
import sar_addon  # noqa: E402
from sar_addon.blender import background, fcurves, fill, refill  # noqa: E402
from sar_addon.blender.fcurves import channelbag  # noqa: E402
from sar_addon.core.models import load_model  # noqa: E402
from sar_addon.ui import operators  # noqa: E402

KEYS = list(range(1, 122, 12))  # ten gaps


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    d = tmp_path_factory.mktemp("background")
    bvh = synthetic_bvh(d / "clip.bvh", n_frames=121)
    return d / "clip.bvh", load_model(model_file(d / "model.pt", bvh, base="spline"))


@pytest.fixture
def arm(clip):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar_addon.register()
    arm = import_bvh(clip[0])
    thin(arm, KEYS)
    yield arm
    for job in list(background.JOBS):
        job.drop("the test ended")
    sar_addon.unregister()


def state(obj):
    """Every stored field of every key of obj's action (fcurves.snapshot), comparable."""
    curves, groups = fcurves.snapshot(channelbag(obj))
    return {k: (n, [(name, v.tolist()) for name, v in fields]) for k, (n, fields) in curves.items()}, groups


def same(a, b):
    return a.keys() == b.keys() and all(np.array_equal(a[k], v) for k, v in b.items())


def job_of(arm, model, slice_s=background.SLICE, **options):
    return background.FillJob(arm, lambda progress: refill.refill_steps(
        arm, model=model, progress=progress, foot_lock=False, **options), slice_s=slice_s)


def test_a_background_fill_writes_what_a_fill_here_and_now_writes(clip, arm):
    _, model = clip
    job = background.run_until_done(job_of(arm, model))
    assert job.state == "done" and job.result.written == 110 and job.share == 1.0
    assert not background.running()
    got = curves_co(arm)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    again = import_bvh(clip[0])
    thin(again, KEYS)
    refill.refill_action(again, model=model, foot_lock=False)
    assert same(got, curves_co(again))


@pytest.mark.parametrize("when", ["model", "writing"])
def test_esc_leaves_the_action_exactly_as_it_was(clip, arm, when):
    before = state(arm)
    job = job_of(arm, clip[1], slice_s=0.0)  # a step a tick: it stops between bones
    writes = 0
    while not job.tick():
        writes += job.writing
        if (when == "model" and job.future is not None) or writes > 3:
            break
    assert job.state == "running"
    if when == "writing":
        assert state(arm) != before  # some bones written
    job.cancel()
    assert job.state == "cancelled" and "as it was" in job.message
    assert state(arm) == before
    assert background.run_until_done(job).state == "cancelled"  # a late tick changes nothing
    assert state(arm) == before


def test_another_file_opened_stops_the_fill_and_writes_nothing_into_it(clip, arm, tmp_path):
    other = tmp_path / "other.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(other), copy=True)
    before = curves_co(arm)
    job = job_of(arm, clip[1])
    while job.future is None:
        job.tick()
    bpy.ops.wm.open_mainfile(filepath=str(other))
    assert job.state == "dropped" and "another file was opened" in job.message
    background.run_until_done(job)
    assert same(curves_co(bpy.data.objects[job.name]), before)


def test_the_armature_deleted_during_the_fill(clip, arm):
    name, action = arm.name, arm.animation_data.action
    before = state(arm)
    job = job_of(arm, clip[1])
    while job.future is None:
        job.tick()
    bpy.data.objects.remove(arm)
    background.run_until_done(job)
    assert job.state == "failed"
    assert job.message == f"armature {name!r} was deleted during the fill; nothing was written"
    holder = bpy.data.objects.new("holder", bpy.data.armatures.new("holder"))
    holder.animation_data_create().action = action
    if hasattr(holder.animation_data, "action_slot") and action.slots:
        holder.animation_data.action_slot = action.slots[0]
    assert state(holder) == before


def test_keys_changed_while_the_model_runs_are_kept_and_nothing_is_written(clip, arm):
    job = job_of(arm, clip[1])
    while job.future is None:
        job.tick()
    fc = channelbag(arm).fcurves[5]
    fc.keyframe_points[3].co[1] += 0.25
    fc.update()
    edited = state(arm)
    background.run_until_done(job)
    assert job.state == "failed" and "changed during the fill" in job.message
    assert state(arm) == edited


def test_one_undo_takes_back_a_finished_background_fill(clip, arm):
    name = arm.name
    before = curves_co(arm)
    bpy.ops.ed.undo_push(message="before the fill")
    assert background.run_until_done(job_of(arm, clip[1])).state == "done"
    bpy.ops.ed.undo_push(message="Fill with SAR")  # what the operator's FINISHED pushes
    assert not same(curves_co(bpy.data.objects[name]), before)
    bpy.ops.ed.undo()
    assert same(curves_co(bpy.data.objects[name]), before)


def test_an_undo_during_the_fill_stops_it(clip, arm):
    bpy.ops.ed.undo_push(message="the keys")
    fc = channelbag(arm).fcurves[5]
    fc.keyframe_points[3].co[1] += 0.25
    bpy.ops.ed.undo_push(message="an edit")
    job = job_of(arm, clip[1])
    while job.future is None:
        job.tick()
    bpy.ops.ed.undo()
    assert job.state == "dropped" and "an undo" in job.message


class Op(SimpleNamespace):
    """The operator's state as invoke leaves it, with its own methods bound."""
    cancel = operators.ANIM_OT_sar_fill.cancel
    modal = operators.ANIM_OT_sar_fill.modal

    def finished(self, context, result):
        self.reports.append(("INFO", result.written))
        return {'FINISHED'}

    def report(self, kind, message):
        self.reports.append((next(iter(kind)), message))


def context_of(wm):
    return SimpleNamespace(window_manager=wm, workspace=SimpleNamespace(status_text_set=lambda t: None))


class WM:
    def __init__(self):
        self.shares, self.removed = [], []

    def progress_update(self, x):
        self.shares.append(x)

    def progress_end(self):
        pass

    def event_timer_remove(self, timer):
        self.removed.append(timer)


def event(kind, value="NOTHING"):
    return SimpleNamespace(type=kind, value=value)


@pytest.mark.parametrize("esc", [False, True])
def test_the_operators_modal_step(clip, arm, esc):
    """Blender's events pass through while the model runs, and are held while it writes; timer
    ticks advance the job and its progress; Esc cancels; the end removes the timer."""
    before = state(arm)
    wm = WM()
    op = Op(job=job_of(arm, clip[1]), timer="timer", reports=[])
    ctx = context_of(wm)
    assert op.modal(ctx, event("TIMER")) == {'RUNNING_MODAL'}
    assert op.modal(ctx, event("MOUSEMOVE")) == {'PASS_THROUGH'}
    if esc:
        assert op.modal(ctx, event("ESC", "PRESS")) == {'CANCELLED'}
        assert op.reports == [("WARNING", "the fill was cancelled; the action is as it was")]
        assert state(arm) == before
    else:
        out = {'RUNNING_MODAL'}
        while out == {'RUNNING_MODAL'}:
            if op.job.writing:
                assert op.modal(ctx, event("LEFTMOUSE", "PRESS")) == {'RUNNING_MODAL'}
            out = op.modal(ctx, event("TIMER"))
        assert out == {'FINISHED'} and op.reports == [("INFO", 110)]
    assert wm.removed == ["timer"] and not background.running()


def test_the_operator_invoked_without_a_window_fills_at_once(clip, arm, tmp_path):
    """bpy as a module has no window: INVOKE_DEFAULT (the button) fills as EXEC_DEFAULT does."""
    path = tmp_path / "model.pt"
    path.write_bytes(open(clip[1].path, "rb").read())
    assert bpy.ops.anim.sar_fill('INVOKE_DEFAULT', model_path=str(path),
                                 use_foot_lock=False) == {'FINISHED'}
    assert len(curves_co(arm)['pose.bones["Hips"].location', 0]) == 121


def test_a_fill_is_refused_while_another_runs(clip, arm):
    job = job_of(arm, clip[1])
    assert background.running() and not bpy.ops.anim.sar_fill.poll()
    job.cancel()
    assert bpy.ops.anim.sar_fill.poll()
