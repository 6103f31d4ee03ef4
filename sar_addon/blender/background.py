"""A fill that leaves Blender free: its model runs on a worker thread (torch releases the GIL),
and every read and write of Blender's data runs on the main thread in short steps, which a
timer (the operator's modal timer) drives through `FillJob.tick`.

A job's steps are fill.fill_steps or refill.refill_steps. Before its first write the job takes
a snapshot of the action, so that a cancel (Esc) or a failure puts every key back as it was;
it finishes as one operator, so one undo takes back a finished fill. What stops a job: Esc
(`cancel`), another file loaded or an undo (handlers: `drop`, which touches no data, since
Blender is about to replace it), the armature deleted or its keys changed while the model ran
(a FillError, the action put back). Tests drive a job with `run_until_done`, as Blender's
timer would.
"""
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import bpy
from bpy.app.handlers import persistent

from ..core.errors import FillError
from .fcurves import channelbag, fingerprint, restore, snapshot
from .fill import WRITING, Work

SLICE = 0.02    # seconds of main-thread work a tick does before it hands Blender back
TICK = 0.01     # seconds between the operator's ticks
JOBS = []       # the jobs under way, which the handlers stop
WORKER = ThreadPoolExecutor(1, thread_name_prefix="sar-background")


class Stopped(Exception):
    """Raised on the worker thread, at the model's next progress report, once a job stops."""


class FillJob:
    """One background fill of `obj`'s action through the steps that `steps(progress)` makes
    (fill.fill_steps or refill.refill_steps given `progress`; see the module's docstring)."""

    def __init__(self, obj, steps, slice_s=SLICE):
        self.name, self.pointer = obj.name, obj.as_pointer()
        self.slice_s = slice_s
        self.state = "running"  # then "done", "failed", "cancelled" or "dropped"
        self.share, self.result, self.message = 0.0, None, ""
        self.future, self.expected, self.saved = None, None, None
        self.writing = False    # in its write steps: the operator keeps Blender's input meanwhile
        self.longest = 0.0      # the longest tick, seconds: the main thread's stall
        self.stop = threading.Event()
        self.steps = steps(self.progress)
        JOBS.append(self)

    def progress(self, share):
        """The model's progress (on the worker thread); stops the model once the job stops."""
        if self.stop.is_set():
            raise Stopped
        self.share = share

    def obj(self):
        """The armature, or a FillError once it is deleted."""
        obj = bpy.data.objects.get(self.name)
        if obj is None or obj.as_pointer() != self.pointer:
            raise FillError(f"armature {self.name!r} was deleted during the fill; "
                            f"{'its action was put back' if self.saved else 'nothing was written'}")
        return obj

    def tick(self):
        """Run the job's main-thread steps for about `slice_s` seconds, or until its model runs
        off the main thread; True once the job has ended (`state` says how)."""
        start = time.perf_counter()
        try:
            if self.state == "running":
                self.advance(start)
        finally:
            self.longest = max(self.longest, time.perf_counter() - start)
        return self.state != "running"

    def advance(self, start):
        try:
            reply = None
            if self.future is not None:
                if not self.future.done():
                    return
                reply, self.future = self.future.result(), None
                if fingerprint(self.obj()) != self.expected:
                    raise FillError(f"the keys of {self.name!r} changed during the fill; "
                                    f"the action is as it was, fill again")
            while True:
                item = self.steps.send(reply)
                reply = None
                if isinstance(item, Work):
                    self.expected = fingerprint(self.obj())
                    self.future = WORKER.submit(item.run)
                    return
                if item == WRITING and self.saved is None:
                    self.writing, self.saved = True, snapshot(channelbag(self.obj()))
                if time.perf_counter() - start > self.slice_s:
                    return
        except StopIteration as done:
            self.result, self.share = done.value, 1.0
            self.end("done")
        except Exception as e:  # a FillError is expected; anything else is a bug, still undone
            self.message = str(e) if isinstance(e, FillError) else \
                f"the fill failed ({type(e).__name__}: {e}); the action is unchanged. Please report this"
            self.put_back()
            self.end("failed")

    def put_back(self):
        """The action as the job found it, where the job has written to it."""
        if self.saved is not None:
            obj = bpy.data.objects.get(self.name)
            if obj is not None and obj.as_pointer() == self.pointer:
                restore(channelbag(obj), self.saved)

    def cancel(self):
        """Esc: stop the job and put the action back as it was."""
        if self.state == "running":
            self.put_back()
            self.message = "the fill was cancelled; the action is as it was"
            self.end("cancelled")

    def drop(self, why):
        """Stop the job without touching Blender's data, which Blender is replacing."""
        if self.state == "running":
            self.message = f"the fill stopped: {why}"
            self.end("dropped")

    def end(self, state):
        self.state, self.writing = state, False
        self.stop.set()
        self.steps.close()
        if self in JOBS:
            JOBS.remove(self)


def running():
    """Whether a background fill is under way (one at a time: they share the model)."""
    return bool(JOBS)


def run_until_done(job, between=None, wait=0.001):
    """Tick `job` until it ends, as Blender's timer would, calling `between(job)` after each tick
    (what the user does meanwhile, in tests). Returns the job."""
    while not job.tick():
        if between is not None:
            between(job)
        time.sleep(wait)
    return job


@persistent
def on_load(*_):
    for job in list(JOBS):
        job.drop("another file was opened")


@persistent
def on_undo(*_):
    for job in list(JOBS):
        job.drop("an undo changed the action under it")


HANDLERS = ((bpy.app.handlers.load_pre, on_load), (bpy.app.handlers.undo_pre, on_undo),
            (bpy.app.handlers.redo_pre, on_undo))


def register():
    for handlers, fn in HANDLERS:
        if fn not in handlers:
            handlers.append(fn)


def unregister():
    for handlers, fn in HANDLERS:
        if fn in handlers:
            handlers.remove(fn)
    for job in list(JOBS):
        job.drop("the add-on was turned off")
