"""Key Reduction: each generated channel as few Bezier keys as keep Blender's own evaluation of
the F-curves within a tolerance of the dense fill, so that an animator edits a handful of keys
rather than one per frame. The tolerance is where the animator sees the fill: every joint within
a distance of where the dense fill puts it (core.jointbound shares it out among the bones, and
`Reduction.bound_joints` checks it on every frame), and every rotation channel within an angle.

A fitted key has aligned handles a third of the way to each neighbour (so that the curve's time is
linear in its parameter and the value is a cubic Hermite piece), with the slope that fits the
frames on both sides best in least squares. The user's keys are never touched: their handles are
whatever Blender computes for them (auto handles follow the new neighbours, as with any key
inserted next to them), read back after each write and fitted around. Keys are added greedily at
the frame of every piece furthest over its tolerance, and the result is checked with `FCurve.evaluate` on
every filled frame, so Blender's evaluation, not this module's model of it, has the last word.
"""
import math

import bpy
import numpy as np

from ..core import jointbound, keyfit
from ..core.channels import channels_to_matrix
from .fcurves import KEY_FIELDS, values_at

_KEY = bpy.types.Keyframe.bl_rna.properties
_BEZIER, _LINEAR, _CONSTANT = keyfit.BEZIER, keyfit.LINEAR, keyfit.CONSTANT
assert all(_KEY["interpolation"].enum_items[n].value == v for n, v in
           (("BEZIER", _BEZIER), ("LINEAR", _LINEAR), ("CONSTANT", _CONSTANT)))
_ALIGNED = _KEY["handle_left_type"].enum_items["ALIGNED"].value
# The default tolerance: no rotation channel more than 2 degrees off, no joint more than 15 mm.
# On 15 held-out Bandai clips keyed every 30 frames the joints land 0.09 to 0.26 cm from the
# dense fill on average (1.3 cm at most) with a key per channel in 4 to 80 filled frames
# (python -m model.tools.bench_keys).
DEGREES, MILLIMETRES = 2.0, 15.0


def channel_tolerance(data_path, degrees, millimetres, metres_per_unit):
    """A channel's tolerance in its own unit: locations in armature units; Euler angles and the
    axis-angle's angle in radians; quaternion components half the angle (a component off by e
    turns the bone by about 2e); the axis-angle's axis components the angle in radians."""
    if data_path.endswith(".location"):
        return millimetres / 1000.0 / metres_per_unit
    angle = math.radians(degrees)
    if data_path.endswith(".rotation_quaternion"):
        return angle / 2
    return angle


class Reduction:
    """Key Reduction of one fill: each channel reduced within a first tolerance (`reduce`), then
    the joints checked (`bound_joints`). `tolerance` is (degrees, millimetres): no rotation
    channel strays more than the angle, no joint (the heads of the mapped bones, hands and toes
    included) further than the distance from where the dense fill puts it. A rig whose joints
    only Blender can pose from its channels (controls through constraints and IK) cannot be
    checked so: each of its channels gets SHARE of the angle or of the distance, about what the
    first tolerances give the bones that reach furthest."""

    def __init__(self, rig, frames, values, tolerance, metres):
        self.rig, self.frames, self.values, self.metres = rig, frames, values, metres
        self.degrees, self.millimetres = tolerance
        self.bound = self.millimetres / 1000.0 / metres  # armature units
        self.positions = rig.joint_positions(values, frames)
        self.channels = {}  # (bone, channel): [fcurve, frames it fills (mask), tolerances, knots]
        if self.positions is not None:
            self.parents = rig.mapped_parents()
            reaches = jointbound.reach(self.positions, self.parents)
            self.radians = jointbound.first_radians(reaches, self.bound, math.radians(self.degrees))

    def reduce(self, b, c, fc, mine):
        """Reduce channel c of mapped bone b (its curve `fc`) on the frames `mine` within its first
        tolerance: the degrees shared out by what the bone moves, and the location's SHARE of the
        distance, where the joints are checked (else SHARE of either)."""
        path = self.rig.bones[b].curves[c][0]
        if self.positions is None:
            tol = jointbound.SHARE * channel_tolerance(path, self.degrees, self.millimetres,
                                                       self.metres)
        else:
            tol = channel_tolerance(path, math.degrees(self.radians[b]),
                                    jointbound.SHARE * self.millimetres, self.metres)
        tol = np.full(int(mine.sum()), tol)
        knots = reduce_curve(fc, self.frames[mine], self.values[b][mine, c], tol)
        self.channels[b, c] = [fc, mine, tol, knots]

    def written(self):
        """The fitted keys on all the channels, as the fill reports them."""
        return sum(len(ch[3]) for ch in self.channels.values())

    def sample(self, b):
        """Bone b's channels (F, C) as Blender evaluates its curves now, at every frame."""
        bone = self.rig.bones[b]
        return np.stack([values_at(self.channels[b, c][0] if (b, c) in self.channels else fc,
                                   self.frames, default)
                         for c, (_, _, fc, default) in enumerate(bone.curves)], axis=1)

    def bound_joints(self, max_rounds=32):
        """Check every joint on every filled frame against the dense fill, by the rig's own
        kinematics of Blender's evaluation of the reduced curves, and where one is too far key
        tighter the bone that moves it most there, until none is; yields after each round."""
        if self.positions is None:
            return
        rig, got = self.rig, [self.sample(b) for b in range(len(self.rig.bones))]
        dense = [g.copy() for g in got]  # the user's own keys where a bone has them, else the fill
        for (b, c), (_, mine, _, _) in self.channels.items():
            dense[b][mine, c] = self.values[b][mine, c]
        at = rig.joint_positions(dense, self.frames)
        root = next(b for b, bone in enumerate(rig.bones) if bone.is_root)
        for _ in range(max_rounds):
            angles = np.stack([jointbound.rotation_angles(
                channels_to_matrix(d[:, :bone.n_rot], bone.mode),
                channels_to_matrix(g[:, :bone.n_rot], bone.mode))
                for bone, d, g in zip(rig.bones, dense, got)], axis=1)
            n_rot = rig.bones[root].n_rot
            shifts = np.linalg.norm(got[root][:, n_rot:] - dense[root][:, n_rot:], axis=1)
            found = jointbound.culprits(at, rig.joint_positions(got, self.frames), angles, shifts,
                                        self.parents, root, self.bound)
            if not len(found[0]):
                return
            for b in self.tighten(*found, dense, got):
                got[b] = self.sample(b)
            yield
        raise RuntimeError("key reduction did not bring every joint within its bound")

    def tighten(self, frames, bones, location, dense, got):
        """At each of `frames`, lower the tolerance of the channels of bone `bones` (its location
        where `location`, else its rotation) that are furthest off there to half their error
        there, so that each gets a key nearer that frame, and reduce those curves again; returns
        the bones changed."""
        todo = set()
        for f, b, loc in zip(frames, bones, location):
            n_rot = self.rig.bones[b].n_rot
            part = range(n_rot, len(self.rig.bones[b].curves)) if loc else range(n_rot)
            err = {c: abs(got[b][f, c] - dense[b][f, c]) for c in part if (b, c) in self.channels}
            for c, e in err.items():
                fc, mine, tol, _ = self.channels[b, c]
                if mine[f] and 0 < e >= 0.5 * max(err.values()):
                    i = int(np.count_nonzero(mine[:f]))
                    tol[i] = min(tol[i], e / 2)
                    todo.add((b, c))
        for b, c in todo:
            fc, mine, tol, knots = self.channels[b, c]
            self.channels[b, c][3] = reduce_curve(fc, self.frames[mine], self.values[b][mine, c],
                                                  tol, knots)
        return {b for b, _ in todo}


def _read(kp, name, width, dtype=np.float64):
    out = np.empty(len(kp) * width, dtype=np.float32 if dtype is np.float64 else dtype)
    kp.foreach_get(name, out)
    return out.reshape(len(kp), width).astype(dtype) if width > 1 else out.astype(dtype)


def reduce_curve(fc, frames, values, tolerance, knots=(), max_rounds=64):
    """Add to `fc` (which holds the user's keys and none at `frames` but those of `knots`, its
    fitted keys so far) as few keys as keep its evaluation within `tolerance` (one for all, or
    per frame) of `values` at every frame of `frames`; returns the fitted keys' frames."""
    kp = fc.keyframe_points
    user = {name: _read(kp, name, width, dtype) for name, width, dtype in KEY_FIELDS}
    if len(knots):  # the fitted keys are rebuilt, the user's read as they are
        ours = np.isin(np.round(user["co"][:, 0]).astype(int), knots)
        user = {name: v[~ours] for name, v in user.items()}
    user_frames = np.round(user["co"][:, 0]).astype(int)
    frames = np.asarray(frames, dtype=int)
    values = np.asarray(values, dtype=np.float64)
    at = dict(zip(frames.tolist(), values.tolist()))
    knots = {int(f) + 1 for f, i in zip(user_frames, user["interpolation"])  # easing modes:
             if i not in (_BEZIER, _LINEAR, _CONSTANT) and int(f) + 1 in at} | set(knots)  # a one-frame piece
    memo = {}
    for _ in range(max_rounds):
        ks = sorted(knots)
        _set_keys(fc, user, ks, [at[k] for k in ks], None)
        fixed = _fixed(kp, set(user_frames.tolist()))
        slopes = keyfit.fit_slopes(ks, at, fixed, frames, values, memo)
        _set_keys(fc, user, ks, [at[k] for k in ks], slopes)
        err = np.array([fc.evaluate(float(f)) for f in frames]) - values
        bad = np.abs(err) > tolerance
        if not bad.any():
            return ks
        edges = np.array(sorted(set(ks) | set(user_frames.tolist())))
        piece = np.searchsorted(edges, frames)  # frames between edges[p - 1] and edges[p]
        over = np.abs(err) / tolerance
        for p in np.unique(piece[bad]):
            mine = np.flatnonzero(piece == p)
            knots.add(int(frames[mine[np.argmax(over[mine])]]))
    raise RuntimeError(f"{fc.data_path}[{fc.array_index}]: key reduction did not converge")


def _fixed(kp, user_frames):
    """{frame: (value, left handle, right handle, interpolation)} of the user's keys, with the
    handles Blender has computed for their current neighbours."""
    co, hl, hr = _read(kp, "co", 2), _read(kp, "handle_left", 2), _read(kp, "handle_right", 2)
    interp = _read(kp, "interpolation", 1, np.int32)
    return {int(round(c[0])): (c[1], l, r, i) for c, l, r, i in zip(co, hl, hr, interp)
            if int(round(c[0])) in user_frames}


def _set_keys(fc, user, frames, values, slopes):
    """Rebuild the curve in bulk as the user's keys (`user`: every stored property, as read) and
    fitted keys at `frames`: Bezier with aligned handles a third of the way to each neighbour
    along `slopes` ({frame: slope}; None: flat, only to let Blender compute the user's handles)."""
    kp = fc.keyframe_points
    n_user, n = len(user["co"]), len(frames)
    kp.clear()
    kp.add(n_user + n)
    for name, v in user.items():
        if name not in ("co", "handle_left", "handle_right", "interpolation", "handle_left_type",
                        "handle_right_type"):
            pad = np.zeros((n,) + v.shape[1:], dtype=v.dtype)
            kp.foreach_set(name, np.concatenate([v, pad]).ravel())
    co = np.concatenate([user["co"], np.c_[frames, values]]).reshape(-1, 2)
    order = np.argsort(co[:, 0], kind="stable")
    x, y = co[order, 0], co[order, 1]
    mine = order >= n_user
    m = np.zeros(len(x)) if slopes is None else \
        np.array([slopes.get(int(round(f)), 0.0) if k else 0.0 for f, k in zip(x, mine)])
    left_dx, right_dx = np.diff(x, prepend=x[0] - 3), np.diff(x, append=x[-1] + 3)
    handles = {"handle_left": np.c_[x - left_dx / 3, y - m * left_dx / 3],
               "handle_right": np.c_[x + right_dx / 3, y + m * right_dx / 3]}
    inv = np.argsort(order)  # keys are set in the user-then-fitted order; Blender sorts them
    for name in ("handle_left", "handle_right"):
        v = np.concatenate([user[name], np.zeros((n, 2))])
        v[n_user:] = handles[name][inv][n_user:]
        kp.foreach_set(name, v.astype(np.float32).ravel())
    kp.foreach_set("co", co.astype(np.float32).ravel())
    for name, ours in (("interpolation", _BEZIER), ("handle_left_type", _ALIGNED),
                       ("handle_right_type", _ALIGNED)):
        kp.foreach_set(name, np.concatenate([user[name], np.full(n, ours)]).astype(np.int32))
    fc.update()
