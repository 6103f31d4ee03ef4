"""The complete fill: canonical frame, interpolated base, SAR generation along the graph, smoothing.

`Inbetween.fill` is the TorchScript contract with the add-on (README, "Model interface"). Poses go
in and out as the caller has them; the module moves them into its canonical frame (root of the first
known frame at the origin of the ground plane, facing +Z) and back.
"""
from typing import List, Optional, Tuple

import torch
import torch.nn as nn
from torch import Tensor

from model.net import graph as G
from model.net.network import SARConfig, SARNet, per_joint
from model.net.rotations import (aa_to_quat, matrix_to_6d, matrix_to_quat, quat_conj, quat_mul,
                                   quat_slerp, quat_to_aa, quat_to_matrix, sixd_to_matrix)
from sar_addon.core.models import GRAPHS


def _rotate(q: Tensor, v: Tensor) -> Tensor:
    u = q[..., 1:]
    t = 2.0 * torch.cross(u, v, dim=-1)
    return v + q[..., :1] * t + torch.cross(u, t, dim=-1)


def _neighbours(known: Tensor) -> Tuple[Tensor, Tensor]:
    """Index of the nearest known frame at or before / at or after each frame, along dim 1 of
    known (B, N, ...): shaped as known, each."""
    n = known.shape[1]
    shape = [1, n] + [1] * (known.dim() - 2)
    ar = torch.arange(n, device=known.device).view(shape).expand_as(known)
    prev = torch.where(known, ar, torch.full_like(ar, -1)).cummax(1)[0]
    nxt = torch.where(known, ar, torch.full_like(ar, n)).flip(1).cummin(1)[0].flip(1)
    prev = torch.where(prev < 0, nxt, prev)
    nxt = torch.where(nxt >= n, prev, nxt)
    return prev, nxt


def _beyond(prev: Tensor, nxt: Tensor) -> Tuple[Tensor, Tensor]:
    """The known frames one further out: before `prev` and after `nxt` (each itself if none)."""
    n = prev.shape[1]
    before = torch.gather(prev, 1, (prev - 1).clamp_min(0))
    after = torch.gather(nxt, 1, (nxt + 1).clamp_max(n - 1))
    return torch.minimum(before, prev), torch.maximum(after, nxt)


def _slope(before: Tensor, after: Tensor, h0: Tensor, h1: Tensor) -> Tensor:
    """A clamped cubic's slope at a key, per component, from the changes over the intervals
    before and after it (lengths h0, h1 > 0, in frames): the parabola's through the three
    keys (the nearer neighbour weighs more), zero where the key is an extreme (as Blender's
    auto-clamped handles are), and at most three times the smaller secant, so that the
    cubic cannot overshoot its keys (Fritsch and Carlson)."""
    d0, d1 = before / h0, after / h1
    m = (h1 * d0 + h0 * d1) / (h0 + h1)
    cap = 3.0 * torch.minimum(d0.abs(), d1.abs())
    return torch.where(d0 * d1 > 0, m.sign() * torch.minimum(m.abs(), cap), torch.zeros_like(m))


def _tangents(chord: Tensor, inward: Tensor, outward: Tensor, h0: Tensor, span: Tensor,
              h1: Tensor) -> Tuple[Tensor, Tensor]:
    """Hermite tangents at a gap's two ends, in gap units (_slope times the gap's length), or
    the chord where an end has no key beyond. `chord` is the change over the gap, `inward` the
    one from the key before to the gap's start, `outward` from its end to the key after (..., 3);
    h0, span and h1 their lengths in frames, shaped to broadcast."""
    m0 = torch.where(h0 > 0, span * _slope(inward, chord, h0.clamp_min(1.0), span), chord)
    m1 = torch.where(h1 > 0, span * _slope(chord, outward, span, h1.clamp_min(1.0)), chord)
    return m0, m1


class Inbetween(nn.Module):
    version: str
    fps: float
    max_frames: int
    joint_names: List[str]
    parent_list: List[int]
    root_joint: int
    level_ratio: int
    base_kind: str
    known_per_joint: bool
    latent: int
    graph_kinds: List[str]
    mirror_pairs: Tensor
    mirror_sign: Tensor
    mirror_turn: Tensor
    mirror_factor: Tensor

    def __init__(self, cfg: SARConfig, joint_names: List[str], parents: List[int],
                 offsets: Tensor, root_joint: int, hips: Tuple[int, int],
                 mirror: Tuple[Tensor, Tensor, Tensor, Tensor],
                 version: str = "0.1.0", fps: float = 30.0):
        super().__init__()
        self.net = SARNet(cfg)
        self.version = version
        self.fps = fps
        self.max_frames = cfg.max_frames
        self.joint_names = list(joint_names)
        self.parent_list = list(parents)
        self.root_joint = root_joint
        self.level_ratio = 4
        if cfg.base not in ("slerp", "spline"):
            raise ValueError(f"base must be slerp or spline, not {cfg.base!r}")
        self.base_kind = cfg.base
        self.known_per_joint = True  # fill takes known (B, N, J + 1); files before it do not
        self.latent = cfg.latent  # width of fill's variation code z; 0: one fill per keys
        # an attribute: TorchScript reads no globals. "smoothing" is stage three alone, over the
        # frames as given: the key windows of sar_addon.core.sequence
        self.graph_kinds = list(GRAPHS) + ["parallel", "smoothing"]
        self.register_buffer("parents", torch.tensor(parents, dtype=torch.long))
        self.register_buffer("offsets", offsets.to(torch.float32))
        # left minus right hip offset, in the root joint's frame: gives the facing direction
        self.register_buffer("across", (offsets[hips[0]] - offsets[hips[1]]).to(torch.float32))
        # the skeleton's left/right mirror (sar_addon.core.skeleton.mirror_map): plain
        # attributes, not state, so that checkpoints and state dicts hold weights alone
        self.mirror_pairs, self.mirror_sign, self.mirror_turn, self.mirror_factor = mirror

    # ---- frames and features -------------------------------------------------------------

    def per_joint(self, known: Tensor) -> Tensor:
        """known (B, N), one flag a frame, or (B, N, J + 1), one a joint and the root's position
        last, as (B, N, J + 1)."""
        return per_joint(known, len(self.joint_names))

    def canonical(self, quats: Tensor, root: Tensor, known: Tensor) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
        """Move (B, N, J, 4), (B, N, 3) into the canonical frame of the first wholly known frame
        (known (B, N, J + 1)); returns the yaw and the shift."""
        known = self.per_joint(known)
        first = known.all(-1).long().argmax(1)  # (B,)
        b = torch.arange(quats.shape[0], device=quats.device)
        q_ref = quats[b, first, self.root_joint]  # (B, 4)
        a = _rotate(q_ref, self.across.expand(q_ref.shape[0], 3))
        yaw = torch.atan2(-a[:, 2], a[:, 0])  # heading of cross(across, up) about +Y
        zero = torch.zeros_like(yaw)
        qy = torch.stack([torch.cos(-0.5 * yaw), zero, torch.sin(-0.5 * yaw), zero], -1)  # (B, 4)
        shift = root[b, first] * torch.tensor([1.0, 0.0, 1.0], device=root.device)  # (B, 3)
        root_c = _rotate(qy[:, None], root - shift[:, None])
        hips = quat_mul(qy[:, None], quats[:, :, self.root_joint])
        quats_c = torch.cat([quats[:, :, :self.root_joint], hips.unsqueeze(2),
                             quats[:, :, self.root_joint + 1:]], dim=2)
        return quats_c, root_c, qy, shift

    def uncanonical(self, quats: Tensor, root: Tensor, qy: Tensor, shift: Tensor) -> Tuple[Tensor, Tensor]:
        inv = quat_conj(qy)[:, None]
        hips = quat_mul(inv, quats[:, :, self.root_joint])
        quats = torch.cat([quats[:, :, :self.root_joint], hips.unsqueeze(2),
                           quats[:, :, self.root_joint + 1:]], dim=2)
        return quats, _rotate(inv, root) + shift[:, None]

    def base(self, quats: Tensor, root: Tensor, known: Tensor) -> Tuple[Tensor, Tensor]:
        """The residual's base, through the wholly known frames (known (B, N, J + 1)); a partly
        known frame's joints reach the fill as its condition and its tokens, not through the
        base (docs/MODEL.md, "Per-joint keys": a base bent through them made the residual, which
        was learnt over whole-key bases, overshoot). "slerp": SLERP between the nearest known
        frames (rotations), linear root, which has a corner at every key. "spline": a cubic
        Hermite through the known frames, in each gap's start pose's tangent space, whose slopes
        come from the known frames beyond the gap as well, so that arms that swing through a key
        keep swinging; with no known frame beyond either end it is the SLERP."""
        known = self.per_joint(known)
        prev, nxt = _neighbours(known.all(-1, keepdim=True).expand_as(known))  # (B, N, J + 1)
        n = known.shape[1]
        t = torch.arange(n, device=known.device).view(1, n, 1).expand_as(prev)
        span = (nxt - prev).clamp_min(1)
        w = (t - prev).to(torch.float32) / span.to(torch.float32)  # (B, N, J + 1)
        pj, pr, nj, nr = prev[..., :-1], prev[..., -1:], nxt[..., :-1], nxt[..., -1:]
        q0 = torch.gather(quats, 1, pj[..., None].expand(quats.shape))
        q1 = torch.gather(quats, 1, nj[..., None].expand(quats.shape))
        r0 = torch.gather(root, 1, pr.expand(root.shape))
        r1 = torch.gather(root, 1, nr.expand(root.shape))
        wj, wr = w[..., :-1], w[..., -1:]
        if self.base_kind != "spline":
            return quat_slerp(q0, q1, wj), r0 + (r1 - r0) * wr
        pp, nn_ = _beyond(prev, nxt)
        qa = torch.gather(quats, 1, pp[..., :-1, None].expand(quats.shape))
        qb = torch.gather(quats, 1, nn_[..., :-1, None].expand(quats.shape))
        ra = torch.gather(root, 1, pp[..., -1:].expand(root.shape))
        rb = torch.gather(root, 1, nn_[..., -1:].expand(root.shape))
        h0 = (prev - pp).to(torch.float32)[..., None]  # (B, N, J + 1, 1)
        h1 = (nn_ - nxt).to(torch.float32)[..., None]
        s = span.to(torch.float32)[..., None]
        w1 = w[..., None]
        # Hermite basis: the chord's weight, the start and end tangents'
        hc = w1 * w1 * (3.0 - 2.0 * w1)
        h10 = w1 * (1.0 - w1) * (1.0 - w1)
        h11 = w1 * w1 * (w1 - 1.0)
        rm0, rm1 = _tangents(r1 - r0, r0 - ra, rb - r1, h0[:, :, -1], s[:, :, -1], h1[:, :, -1])
        r = r0 + hc[:, :, -1] * (r1 - r0) + h10[:, :, -1] * rm0 + h11[:, :, -1] * rm1
        chord = quat_to_aa(quat_mul(quat_conj(q0), q1))  # (B, N, J, 3): the gap, from its start
        inward = quat_to_aa(quat_mul(quat_conj(qa), q0))  # its axis is the same in either frame
        # into the chord's log coordinates: to first order, turned by half the chord (the
        # inverse right Jacobian of the exponential map)
        outward = _rotate(aa_to_quat(0.5 * chord), quat_to_aa(quat_mul(quat_conj(q1), qb)))
        qm0, qm1 = _tangents(chord, inward, outward, h0[:, :, :-1], s[:, :, :-1], h1[:, :, :-1])
        x = hc[:, :, :-1] * chord + h10[:, :, :-1] * qm0 + h11[:, :, :-1] * qm1
        return quat_mul(q0, aa_to_quat(x)), r

    def mirror(self, quats: Tensor, root: Tensor) -> Tuple[Tensor, Tensor]:
        """The left/right mirror image of poses (B, N, J, 4) and root (B, N, 3)."""
        dev = quats.device
        q = quat_mul(quats[:, :, self.mirror_pairs.to(dev)] * self.mirror_sign.to(dev),
                     self.mirror_turn.to(dev))
        return q, root * self.mirror_factor.to(dev)

    def mirror_known(self, known: Tensor) -> Tensor:
        """known (B, N, J + 1) of the mirror image: each joint's flag goes to its counterpart."""
        pairs = self.mirror_pairs.to(known.device)
        return torch.cat([known[:, :, :-1][:, :, pairs], known[:, :, -1:]], dim=2)

    # ---- SAR ------------------------------------------------------------------------------

    def graphs(self, known: Tensor, kind: str, spacing: int) -> Tuple[Tensor, Tensor, Tensor]:
        """Order (B, N), FDAM (B, N, N) and targets (B, N) for each window (known (B, N) or
        (B, N, J + 1)): the wholly known frames lead; a partly known frame is generated,
        conditioned on what is known, and in the pipeline a lone one (G.lone_frames) is a level-1
        keyframe."""
        known = self.per_joint(known)
        orders: List[Tensor] = []
        masks: List[Tensor] = []
        targets: List[Tensor] = []
        gkind = "pipeline" if kind == "pipeline_nosmooth" else kind
        wholly = known.all(-1)
        rows: List[List[bool]] = wholly.tolist()
        lone: List[List[bool]] = G.lone_frames(known).tolist()
        for i in range(len(rows)):
            if i > 0 and rows[i] == rows[i - 1] and lone[i] == lone[i - 1]:  # batches usually share one known set
                orders.append(orders[-1])
                masks.append(masks[-1])
                targets.append(targets[-1])
                continue
            pins: List[int] = []
            for t in range(len(lone[i])):
                if lone[i][t]:
                    pins.append(t)
            keyframes: Optional[List[int]] = None
            if len(pins) > 0:
                keyframes = pins
            order, deps, _ = G.build_graph(rows[i], gkind, spacing, keyframes, self.level_ratio)
            m, tgt = G.fdam(order, deps, G.lag(gkind), sum(rows[i]))
            orders.append(torch.tensor(order, dtype=torch.long))
            masks.append(m)
            targets.append(tgt)
        dev = known.device
        return (torch.stack(orders).to(dev), torch.stack(masks).to(dev),
                torch.stack(targets).to(dev))

    def generate(self, rot6d: Tensor, root: Tensor, base6d: Tensor, base_root: Tensor,
                 known: Tensor, order: Tensor, mask: Tensor, target: Tensor, lag: int = 1,
                 z: Optional[Tensor] = None) -> Tuple[Tensor, Tensor, Tensor]:
        """Stages one and two, `lag` frames per step along `order` (G.lag: the row `lag` places
        back predicts each), with cached keys and values (known (B, N, J + 1); a generated frame
        keeps its known joints). Also returns every frame's encoded pose (B, N, C) as it ends:
        each frame is encoded once, when it is fed, and the smoothing pass that follows reads
        them rather than encoding the window again. z (B, latent): the variation code.
        A window's steps start at its first
        generated frame, so with two frames a step the windows whose known frames differ in
        number by an odd count go in calls of their own."""
        known = self.per_joint(known)
        nk = known.all(-1).sum(1)  # (B,)
        parity = (nk - nk.min()) % lag
        if not bool((parity > 0).any()):
            return self._generate(rot6d, root, base6d, base_root, known, order, mask, target, lag,
                                  z)
        poses = rot6d.new_zeros(rot6d.shape[0], rot6d.shape[1], self.net.width)
        rot6d, root = rot6d.clone(), root.clone()
        for p in range(lag):
            at = torch.nonzero(parity == p).flatten()
            if len(at) > 0:
                g6, gr, gp = self._generate(rot6d[at], root[at], base6d[at], base_root[at],
                                            known[at], order[at], mask[at], target[at], lag,
                                            None if z is None else z[at])
                rot6d[at], root[at], poses[at] = g6, gr, gp
        return rot6d, root, poses

    def _generate(self, rot6d: Tensor, root: Tensor, base6d: Tensor, base_root: Tensor,
                  known: Tensor, order: Tensor, mask: Tensor, target: Tensor, lag: int,
                  z: Optional[Tensor]) -> Tuple[Tensor, Tensor, Tensor]:
        """`generate` for windows whose first generated frames are a multiple of `lag` apart in
        the order. The wholly known frames lead every order, so the rows that predict only
        known frames go through in one call (a prefill, as a language model reads its prompt):
        a window with ten context frames saves ten sequential steps."""
        known = self.per_joint(known)
        bsz, n = known.shape[:2]
        caches = self.net.new_caches(bsz, n, known.device)
        rot6d = rot6d.clone()
        root = root.clone()
        poses = rot6d.new_zeros(bsz, n, self.net.width)  # (B, N, C)
        # a row's token but its frame's pose, for all rows in two calls, not two per step; then
        # everything a step reads but the frame it is fed, in step order (row order[:, i]
        # predicts tgt[:, i]), so that a step indexes only the frames being generated
        terms = self.net.row_terms(rot6d, root, known, target, 0, z)  # (B, N, C)
        joint_terms = self.net.encoder.joint_terms(known)  # (B, N, J + 1, d)
        bb = torch.arange(bsz, device=known.device).unsqueeze(1)
        tgt = target[bb, order]  # (B, N)
        keep = known[bb, tgt]  # (B, N, J + 1): a target's known joints, kept as given
        terms, joint_terms, mask = terms[bb, order], joint_terms[bb, order], mask[bb, order]
        given6d, given_root = rot6d[bb, tgt], root[bb, tgt]
        base6d, base_root = base6d[bb, tgt], base_root[bb, tgt]
        first = int(known.all(-1).sum(1).min())  # the first position of the order some window generates
        fed = max(first - lag, 0)  # the rows before the first step's, which predict known frames
        if fed > 0:
            rows = order[:, :fed]
            x = self.net.encoder.encode(rot6d[bb, rows], root[bb, rows], joint_terms[:, :fed])
            poses[bb, rows] = x
            self.net.step(x, terms[:, :fed], rows, mask[:, :fed], caches)
        for s in range(first, n, lag):
            # feed the rows of the frames made by the last step, fed..s - 1; those up to e - 1
            # predict frames (the rest, at the end of the order, only hold their frames' place)
            e = min(s, n - lag)
            rows = order[:, fed:s]
            x = self.net.encoder.encode(rot6d[bb, rows], root[bb, rows], joint_terms[:, fed:s])
            poses[bb, rows] = x
            d6, dr = self.net.step(x, terms[:, fed:s], rows, mask[:, fed:s], caches)
            d6, dr = d6[:, :e - fed], dr[:, :e - fed]
            rot6d[bb, tgt[:, fed:e]] = torch.where(keep[:, fed:e, :-1, None], given6d[:, fed:e],
                                                   base6d[:, fed:e] + d6)
            root[bb, tgt[:, fed:e]] = torch.where(keep[:, fed:e, -1:], given_root[:, fed:e],
                                                  base_root[:, fed:e] + dr)
            fed = s
        last = order[:, fed:]  # the frames no row is fed: the last step's
        poses[bb, last] = self.net.encoder.encode(rot6d[bb, last], root[bb, last],
                                                  joint_terms[:, fed:])
        return rot6d, root, poses

    def smooth(self, rot6d: Tensor, root: Tensor, base6d: Tensor, base_root: Tensor,
               known: Tensor, poses: Optional[Tensor] = None, z: Optional[Tensor] = None
               ) -> Tuple[Tensor, Tensor]:
        """Stage three: every frame again, in parallel, conditioned on every frame. Like every
        other output it is a residual over the base, not over its own noisy input: a
        correction of the input would have to reproduce each frame's noise to cancel it.
        `poses`: the frames' encoded poses from `generate`, where it ran (training leaves them
        out, so that the smoothing's loss reaches the spatial encoder)."""
        known = self.per_joint(known)
        bsz, n = known.shape[:2]
        full = torch.ones(bsz, n, n, dtype=torch.bool, device=known.device)
        tgt = torch.arange(n, device=known.device).expand(bsz, n)
        d6, dr = self.net(rot6d, root, known, tgt, 1, full, poses, z)
        return (torch.where(known[..., :-1, None], rot6d, base6d + d6),
                torch.where(known[..., -1:], root, base_root + dr))

    def prepare(self, quats: Tensor, root: Tensor, known: Tensor, given: bool = False
                ) -> Tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Canonical features of the input (known (B, N, J + 1)), with unknown joints set to the
        base (or, when `given`, kept as they are)."""
        known = self.per_joint(known)
        quats_c, root_c, qy, shift = self.canonical(quats, root, known)
        bq, br = self.base(quats_c, root_c, known)
        base6d = matrix_to_6d(quat_to_matrix(bq))
        rot6d, root_in = matrix_to_6d(quat_to_matrix(quats_c)), root_c
        if not given:
            rot6d = torch.where(known[..., :-1, None], rot6d, base6d)
            root_in = torch.where(known[..., -1:], root_in, br)
        return rot6d, root_in, base6d, br, qy, shift

    def fill_quats(self, quats: Tensor, root: Tensor, known: Tensor, kind: str,
                   spacing: int = 8, z: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """known (B, N) or (B, N, J + 1); `kind` "smoothing" is stage three alone, over the
        unknown frames as given; z (B, latent) the variation code, None the one fill."""
        known = self.per_joint(known)
        rot6d, root_c, base6d, base_root, qy, shift = self.prepare(quats, root, known,
                                                                   kind == "smoothing")
        poses: Optional[Tensor] = None
        if kind != "parallel" and kind != "smoothing":
            order, mask, target = self.graphs(known, kind, spacing)
            rot6d, root_c, poses = self.generate(rot6d, root_c, base6d, base_root, known, order,
                                                 mask, target, G.lag(kind), z)
        if G.smooths(kind) or kind == "parallel" or kind == "smoothing":
            rot6d, root_c = self.smooth(rot6d, root_c, base6d, base_root, known, poses, z)
        q = matrix_to_quat(sixd_to_matrix(rot6d))
        return self.uncanonical(q, root_c, qy, shift)

    def fill_both(self, quats: Tensor, root: Tensor, known: Tensor, kind: str,
                  spacing: int, mirrored: bool, z: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """The fill of the poses and of their mirror image in one batch, averaged (`join`), or,
        without `mirrored`, the first alone. Trained on both sides, the model errs differently
        on each; the average is more accurate and smoother, and the fill is exactly
        mirror-symmetric (docs/MODEL.md)."""
        if not mirrored:
            return self.fill_quats(quats, root, known, kind, spacing, z)
        b = quats.shape[0]
        mq, mr = self.mirror(quats, root)
        known = self.per_joint(known)
        zz: Optional[Tensor] = None
        if z is not None:
            zz = torch.cat([z, z])
        q, r = self.fill_quats(torch.cat([quats, mq]), torch.cat([root, mr]),
                               torch.cat([known, self.mirror_known(known)]), kind, spacing, zz)
        return self.join(q[:b], r[:b], q[b:], r[b:])

    def join(self, q: Tensor, r: Tensor, mq: Tensor, mr: Tensor) -> Tuple[Tensor, Tensor]:
        """The average of a fill (quats (B, N, J, 4), root) and its mirror image's fill, which
        is mirrored back first."""
        back, back_r = self.mirror(mq, mr)
        back = torch.where((q * back).sum(-1, keepdim=True) < 0, -back, back)
        q = q + back
        return q / q.norm(p=2, dim=-1, keepdim=True), 0.5 * (r + back_r)

    def fill_long(self, quats: Tensor, root: Tensor, known: Tensor, kind: str,
                  spacing: int, mirrored: bool, z: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """Sequences longer than max_frames, one at a time. A gap too long for one window first
        gets coarse keyframes from a pass over a time-downsampled window (an extra keyframe level);
        then the sequence is cut at wholly known frames into windows of at most max_frames frames
        (known (B, N, J + 1))."""
        w = self.max_frames
        out_q: List[Tensor] = []
        out_r: List[Tensor] = []
        for b in range(quats.shape[0]):
            q, r, k = quats[b:b + 1].clone(), root[b:b + 1].clone(), known[b:b + 1].clone()
            zb: Optional[Tensor] = None
            if z is not None:
                zb = z[b:b + 1]
            keys: List[int] = torch.nonzero(k[0].all(-1)).flatten().tolist()
            for i in range(len(keys) - 1):
                a, e = keys[i], keys[i + 1]
                if e - a > w - 1:
                    step = (e - a + w - 2) // (w - 1)
                    m = (e - a + step - 1) // step
                    idx = torch.tensor([a + (j * (e - a) + m // 2) // m for j in range(m + 1)])
                    ck = k[:, idx].clone()
                    cq, cr = self.fill_both(q[:, idx], r[:, idx], ck, kind, spacing, mirrored, zb)
                    q[:, idx], r[:, idx] = cq, cr
                    k[0, idx] = True
            cuts: List[int] = torch.nonzero(k[0].all(-1)).flatten().tolist()
            s, i = 0, 0
            while s < cuts[-1]:
                while i + 1 < len(cuts) and cuts[i + 1] - s <= w - 1:
                    i += 1
                e = cuts[i]
                wq, wr = self.fill_both(q[:, s:e + 1], r[:, s:e + 1], k[:, s:e + 1], kind,
                                        spacing, mirrored, zb)
                q[:, s:e + 1], r[:, s:e + 1] = wq, wr
                s = e
            out_q.append(q)
            out_r.append(r)
        return torch.cat(out_q), torch.cat(out_r)

    def _checked(self, rotations: Tensor, root: Tensor, known: Tensor, graph: str,
                 z: Optional[Tensor] = None) -> Tensor:
        """known as (B, N, J + 1), once the inputs are found to be what `fill` takes."""
        if graph not in self.graph_kinds:
            raise ValueError("graph must be one of " + ", ".join(self.graph_kinds))
        if rotations.dim() != 4 or rotations.shape[2] != len(self.joint_names) or rotations.shape[3] != 3:
            raise ValueError("rotations must be (B, N, J, 3) axis-angle for the model's J joints")
        frames = rotations.shape[:2]
        if root.shape != frames + (3,) or not (
                known.shape == frames or known.shape == frames + (len(self.joint_names) + 1,)):
            raise ValueError("root must be (B, N, 3) and known (B, N) or (B, N, J + 1), matching "
                             "rotations")
        if z is not None and (z.dim() != 2 or z.shape[0] != rotations.shape[0]
                              or z.shape[1] != self.latent):
            raise ValueError(f"z must be (B, {self.latent}): one variation code a window"
                             + ("" if self.latent else "; this model has none, leave z out"))
        known = self.per_joint(known)
        if not bool(known[:, 0].all()) or not bool(known[:, -1].all()):
            raise ValueError("the first and last frames of every window must be wholly known")
        return known

    def _output(self, rotations: Tensor, root: Tensor, known: Tensor, q: Tensor,
                r: Tensor) -> Tuple[Tensor, Tensor]:
        """The fill (quats, root) as `fill` returns it: axis-angle, the known values as given."""
        return (torch.where(known[..., :-1, None], rotations, quat_to_aa(q)),
                torch.where(known[..., -1:], root, r))

    @torch.jit.export
    def fill(self, rotations: Tensor, root: Tensor, known: Tensor, graph: str = "pipeline",
             spacing: int = 8, mirrored: bool = True, z: Optional[Tensor] = None
             ) -> Tuple[Tensor, Tensor]:
        """rotations (B, N, J, 3) axis-angle, root (B, N, 3) metres, known (B, N) bool, or
        (B, N, J + 1) for knowledge per joint (the root's position last);
        `spacing` is the pipeline's stage-one keyframe spacing in frames; `mirrored` averages
        the fill with its mirror image's (fill_both); z (B, latent) is a variation code per
        window (None, or zeros: the one fill). Every graph reads only the known frames but
        "smoothing", which refines the unknown frames as given."""
        known = self._checked(rotations, root, known, graph, z)
        with torch.no_grad():
            if rotations.shape[1] > self.max_frames:
                q, r = self.fill_long(aa_to_quat(rotations), root, known, graph, spacing, mirrored,
                                      z)
            else:
                q, r = self.fill_both(aa_to_quat(rotations), root, known, graph, spacing, mirrored,
                                      z)
        return self._output(rotations, root, known, q, r)

    @torch.jit.export
    def fill_side(self, rotations: Tensor, root: Tensor, known: Tensor, graph: str = "pipeline",
                  spacing: int = 8, side: int = 0, z: Optional[Tensor] = None
                  ) -> Tuple[Tensor, Tensor]:
        """One half of `fill`'s mirror average, for windows of at most max_frames frames: side 0
        the windows' fill, side 1 their mirror image's (quats (B, N, J, 4), root), to be averaged
        by `join_sides`. The two halves of one window run as two calls side by side
        (sar_addon.core.sequence.TorchModel), where one call of both is a chain of steps that a
        second thread cannot share."""
        known = self._checked(rotations, root, known, graph, z)
        if rotations.shape[1] > self.max_frames:
            raise ValueError("fill_side takes windows of at most max_frames frames; use fill")
        quats = aa_to_quat(rotations)
        with torch.no_grad():
            if side == 0:
                return self.fill_quats(quats, root, known, graph, spacing, z)
            mq, mr = self.mirror(quats, root)
            return self.fill_quats(mq, mr, self.mirror_known(known), graph, spacing, z)

    @torch.jit.export
    def join_sides(self, rotations: Tensor, root: Tensor, known: Tensor, q: Tensor, r: Tensor,
                   mq: Tensor, mr: Tensor) -> Tuple[Tensor, Tensor]:
        """`fill`'s result from its two halves (fill_side 0 and 1) of the same inputs."""
        known = self.per_joint(known)
        q, r = self.join(q, r, mq, mr)
        return self._output(rotations, root, known, q, r)


# weights that models from before per-joint knowledge lack; they start at zero (network.py)
PER_JOINT_WEIGHTS = ("net.encoder.joint_known", "net.cond.weight")
# and the variation code's projection, which files without a latent lack (empty: latent 0)
OPTIONAL_WEIGHTS = PER_JOINT_WEIGHTS + ("net.latent_in",)


def load_weights(model: Inbetween, state: dict) -> None:
    """Load `state` into `model`, which may be newer than the weights by the per-joint terms
    and an empty latent alone (the model then fills as the weights' own model did)."""
    missing, unexpected = model.load_state_dict(state, strict=False)
    wrong = [k for k in missing if k not in OPTIONAL_WEIGHTS] + list(unexpected)
    if wrong:
        raise KeyError(f"weights do not fit the model: {', '.join(wrong[:5])}")


def config_of(scripted) -> SARConfig:
    """The SARConfig of an exported (scripted) Inbetween, read back from its weights and blocks;
    dropout, which leaves no trace there, takes its default."""
    sd = scripted.state_dict()

    def count(prefix):
        return len({k[len(prefix):].split(".")[0] for k in sd if k.startswith(prefix)})

    return SARConfig(n_joints=len(scripted.joint_names), joint_dim=sd["net.encoder.joint_in.weight"].shape[0],
                     spatial_layers=count("net.encoder.blocks."),
                     spatial_heads=int(getattr(scripted.net.encoder.blocks, "0").heads),
                     width=sd["net.ln_f.weight"].shape[0], layers=count("net.blocks."),
                     latent=sd["net.latent_in"].shape[0] if "net.latent_in" in sd else 0,
                     heads=int(getattr(scripted.net.blocks, "0").heads), max_frames=int(scripted.max_frames),
                     base=str(getattr(scripted, "base_kind", "slerp")))  # files before 0.1.0+sar-v14
