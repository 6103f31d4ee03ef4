"""Solving one filled frame on a control rig, as Rigify's own IK/FK snapping does: with the scene
at the frame (every control, switch and driver as animated), each active control is moved by the
gap between its chain's pose and the fill (a pose delta, so tweaks, pivots and stretch need no
model) and the rig is evaluated again, until the deform chains hold the fill. An IK limb's end
control takes the filled end's place (core.controls_math.positions); its base control, or the
pole, is turned about the root-to-end axis until the knee or elbow lies in the filled plane
(Rigify's `correct_rotation` and `match_pole_target` search that angle; here it is measured and
applied at once)."""
import bpy
import numpy as np
from mathutils import Matrix

from ..core.channels import rotation_channels
from ..core.controls_math import (across, affine_inverse, cross, offset, orthonormal, positions,
                                  predict, rotation_angle, segment_lengths, turn)
from .control_read import evaluated_chains, switch_values

PASSES = 24                        # most evaluations per frame (Rigify: FK 3, IK 5 to 8)
FOLLOW = 4                         # evaluations through which an IK end follows the limb's stretch
ANGLE_TOL, MOVE_TOL = 5e-4, 1e-4   # radians, armature units (0.03 degrees, 0.1 mm on Rigify's
# human): a frame is solved when no control moves by more; Blender's IK settles to about this


def solve(rig, targets, hips):
    """Move `rig`'s active controls (rig.bones, those its limbs' switches use at the scene's
    frame) until the deform chains hold `targets` ((C, 3, 3), armature axes) and the hips' head
    is at `hips`; returns the evaluations it took."""
    return Solve(rig, targets, hips).run()


class Solve:
    """One frame's solve; `lengths` (the limbs' stretch) and `deltas` (predict) carry from one
    evaluation to the next."""

    def __init__(self, rig, targets, hips):
        self.rig, self.targets, self.hips = rig, targets, hips
        self.chains = rig.chains
        self.limbs = [tuple(rig.chain_of[j] for j in l["joints"][:3]) for l in rig.limbs.values()]
        self.ends = {rig.chain_of[j] for l in rig.limbs.values() for j in l["joints"][1:3]}
        self.lengths, self.deltas = None, None

    def run(self):
        rig, targets = self.rig, self.targets
        pose, vl = rig.obj.pose.bones, bpy.context.view_layer
        frame = [bpy.context.scene.frame_current]
        ik = {k: bool(switch_values(rig.obj, rig.cbag, l["switch"], frame)[0] < 0.5)
              for k, l in rig.limbs.items()}
        active = [c for c in rig.bones if c.limb is None or c.ik == ik[c.limb]]
        for n in range(PASSES):
            R, H = evaluated_chains(rig.obj, self.chains)
            if n < FOLLOW:
                self.lengths = segment_lengths(self.chains, self.limbs, H)
            want = positions(self.chains, self.limbs, targets, self.hips, H, self.lengths)
            self.deltas = predict(self.chains, self.ends, R, H, targets, want,
                                  self.root_move(R, H, want))
            moves = [self.move(c, pose[c.name], R, H, want, n == 0) for c in active]
            vl.update()
            if max(moves, default=0.0) <= 1.0:
                return n + 1
        return PASSES

    def root_move(self, R, H, want):
        """The root control's move: the hips' head to its place once the hips' own control has
        turned the hips about that control's head."""
        rig = self.rig
        hips = [c for c in rig.bones if c.kind == "fk" and c.joint == self.chains[0].joint]
        if not hips:
            return want[0] - H[0]
        pivot = np.array(rig.obj.pose.bones[hips[0].name].head)
        return want[0] - pivot - self.targets[0] @ R[0].T @ (H[0] - pivot)

    def move(self, c, pb, R, H, want, first):
        """Move control c by its chain's gap to the fill; returns that gap over the tolerance."""
        targets = self.targets
        k = self.rig.chain_of[self.rig.model.joint_names[c.joint]]
        M = np.array(pb.matrix)
        keep = (tuple(pb.location), tuple(pb.scale))
        if c.kind == "fk":
            delta = targets[k] @ R[k].T
            if c.follows == -1:
                M[:3, :3] = delta @ M[:3, :3]
                pb.matrix = Matrix(M)
            else:  # as its parent will move: basis' = basis W^-1 parent^-1 own W
                move = affine_inverse(self.deltas[c.follows]) @ self.deltas[k]
                pb.matrix_basis = Matrix(np.array(pb.matrix_basis) @ affine_inverse(M) @ move @ M)
            pb.location, pb.scale = keep
            return rotation_angle(delta) / ANGLE_TOL
        if c.kind == "root":
            M[:3, 3] += self.deltas[-2][:3, 3]
            path = rotation_channels(c.mode)[0]
            rotation = tuple(getattr(pb, path))
            pb.matrix = Matrix(M)
            setattr(pb, path, rotation)
            pb.scale = keep[1]
            return np.linalg.norm(want[0] - H[0]) / MOVE_TOL
        if c.kind in ("end", "free"):
            T_t, T_c = np.eye(4), np.eye(4)
            T_t[:3, :3], T_t[:3, 3] = targets[k], want[k]
            T_c[:3, :3], T_c[:3, 3] = R[k], H[k]
            pb.matrix = Matrix(T_t @ affine_inverse(T_c) @ M)
            pb.scale = keep[1]
            return max(rotation_angle(targets[k] @ R[k].T) / ANGLE_TOL,
                       np.linalg.norm(want[k] - H[k]) / MOVE_TOL)
        return self.twist(c, pb, H, first, keep) / MOVE_TOL

    def twist(self, c, pb, H, first, keep):
        """Turn an IK limb's base control (or its pole) about the root-to-end axis by the angle
        between the evaluated middle joint and the filled one, seen along that axis; returns
        how far that moves the middle joint (infinite on the first pass, which places the
        control from scratch; nothing for a straight limb, whose plane is its base's)."""
        rig, targets = self.rig, self.targets
        upper, middle, end = (rig.chain_of[j] for j in rig.limbs[c.limb]["joints"][:3])
        hip = H[upper]
        axis = H[end] - hip
        axis /= max(np.linalg.norm(axis), 1e-12)
        now = across(H[middle] - hip, axis)
        goal = across(targets[upper] @ offset(self.chains, middle), axis)
        M = np.array(pb.matrix)
        if not first and min(np.linalg.norm(now), np.linalg.norm(goal)) < MOVE_TOL:
            return 0.0
        if c.kind == "pole":
            if first:  # Rigify's match_pole_target: on the knee's side, a limb's length away
                reach = np.linalg.norm(offset(self.chains, middle)) + \
                    np.linalg.norm(offset(self.chains, end))
                M[:3, 3] = hip + (H[end] - hip) / 2 + \
                    goal / max(np.linalg.norm(goal), 1e-12) * reach
            else:
                M[:3, 3] = hip + turn(axis, now, goal) @ (M[:3, 3] - hip)
            pb.matrix = Matrix(M)
            pb.scale = keep[1]
        else:
            pre = np.array(rig.obj.convert_space(pose_bone=pb, matrix=pb.matrix_basis,
                                                 from_space='LOCAL', to_space='POSE'))
            if first:  # start from the filled rotation, as Rigify's IK snap does
                rest = orthonormal(np.array(pb.bone.matrix_local)[:3, :3])
                pre[:3, :3] = targets[upper] @ self.chains[upper].rest.T @ rest
            else:
                pre[:3, :3] = turn(axis, now, goal) @ orthonormal(pre[:3, :3])
            pb.matrix = Matrix(pre)
            pb.location, pb.scale = keep
        if first:
            return np.inf
        return abs(np.arctan2(axis @ cross(now, goal), now @ goal)) * \
            min(np.linalg.norm(now), np.linalg.norm(goal))
