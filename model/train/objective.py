"""The loss of one training step (paper section 3.3): teacher forcing along the graph, then the
model's own generation (no gradient) and the smoothing pass on it, each scored by `loss`.

One module's forward, so that DDP can average its gradients; the task and its draws come in
from the loop (trainer.py, tasks.py).
"""
import contextlib

import torch
import torch.nn as nn

from model.net.inbetween import Inbetween
from model.net.rotations import matrix_to_6d, quat_to_matrix, sixd_to_matrix


def fk(mats, root, parents, offsets, root_joint):
    """Joint positions (B, N, J, 3) from local matrices (B, N, J, 3, 3) and the root (B, N, 3)."""
    glob, pos = [], []
    for j, p in enumerate(parents):
        t = root if j == root_joint else offsets[j].expand_as(root)
        if p < 0:
            glob.append(mats[:, :, j])
            pos.append(t)
        else:
            glob.append(glob[p] @ mats[:, :, j])
            pos.append(pos[p] + (glob[p] @ t.unsqueeze(-1)).squeeze(-1))
    return torch.stack(pos, dim=2)


def masked_mean(x, m):
    """Mean of x (B, T) over the True entries of m (B, T)."""
    w = m.float()
    return (x * w).sum() / w.sum().clamp_min(1.0)


def predicted_by(order, lag=1):
    """source (B, N) long: the row whose output predicts each frame (FDAM: order[:, i-lag]
    predicts order[:, i]) in each window; the first `lag` frames in the order are known and map
    to themselves."""
    source = torch.arange(order.shape[1], device=order.device).repeat(order.shape[0], 1)
    return source.scatter(1, order[:, lag:], order[:, :-lag])


class Objective(nn.Module):
    def __init__(self, model: Inbetween, tc):
        super().__init__()
        self.model, self.tc = model, tc
        self.parents = model.parent_list

    def autocast(self, device):
        """The passes with gradients in bf16 where the recipe asks (weights and losses stay fp32);
        the generation, without gradients, always runs in fp32."""
        if self.tc.precision != "bf16":
            return contextlib.nullcontext()
        return torch.autocast(device.type, dtype=torch.bfloat16)

    def forward(self, q, r, known, graph, source, smooth, eps=None, keep=None):
        """The step's loss and its parts for the log: teacher forcing along `graph` (order,
        FDAM, targets, lag; None in parallel mode) and, when `smooth`, generation and the
        smoothing pass on its output. eps (B, latent) and keep (B,) bool draw the variation
        code from the posterior for the windows kept (the others get z = 0)."""
        net = self.model.net
        gt6d, gt_root, base6d, base_root = self.features(q, r, known)
        known = self.model.per_joint(known)
        parts, z, poses = {}, None, None
        if net.latent:
            with self.autocast(q.device):
                poses = net.encoder(gt6d, gt_root, known)
                mu, logvar = (x.float() for x in net.encode_posterior(poses, known))
            z = keep[:, None] * (mu + torch.exp(0.5 * logvar) * eps)
            kl = 0.5 * (mu ** 2 + logvar.exp() - 1.0 - logvar).sum(-1)
            parts["kl"] = masked_mean(kl[None], keep[None])
        if graph is None:
            loss = parts["smooth"] = self.smoothing(gt6d, gt_root, base6d, base_root, known,
                                                    None, z)
        else:
            loss = parts["tf"] = self.teacher_forcing(gt6d, gt_root, base6d, base_root, known,
                                                      graph[1], graph[2], source, poses, z)
            if smooth:
                k = self.tc.smooth_batch or len(q)  # the first k windows: their draws are the batch's
                parts["smooth"] = self.smoothing(
                    gt6d[:k], gt_root[:k], base6d[:k], base_root[:k], known[:k],
                    tuple(g[:k] if torch.is_tensor(g) else g for g in graph),
                    None if z is None else z[:k])
                loss = loss + parts["smooth"]
        if net.latent:
            loss = loss + self.tc.kl_weight * parts["kl"]
        return loss, parts

    def loss(self, pred6d, pred_root, gt6d, gt_root, known):
        """MSE on 6D rotations and root, plus FK joint positions and their first and second
        differences in time, on the frames not wholly `known` (B, N, J + 1) of whole sequences
        (known joints are taken from the ground truth). Per-frame errors alone let every frame
        miss independently, which is jitter; the difference terms see it, and the speed across
        the keys."""
        tc = self.tc
        pred6d, pred_root = pred6d.float(), pred_root.float()
        k = known.all(-1)
        valid = ~k
        pred6d = torch.where(known[..., :-1, None], gt6d, pred6d)
        pred_root = torch.where(known[..., -1:], gt_root, pred_root)
        rot = masked_mean(((pred6d - gt6d) ** 2).mean((-1, -2)), valid)
        root = masked_mean(((pred_root - gt_root) ** 2).mean(-1), valid)
        m = self.model
        p = fk(sixd_to_matrix(pred6d), pred_root, self.parents, m.offsets, m.root_joint)
        g = fk(sixd_to_matrix(gt6d), gt_root, self.parents, m.offsets, m.root_joint)
        e = p - g  # (B, N, J, 3)
        pos = masked_mean((e ** 2).sum(-1).mean(-1), valid)
        dist = masked_mean(e.norm(p=2, dim=-1).mean(-1), valid)
        de, dde = e[:, 1:] - e[:, :-1], e[:, 2:] - 2 * e[:, 1:-1] + e[:, :-2]
        vel = masked_mean((de ** 2).sum(-1).mean(-1), valid[:, 1:] | valid[:, :-1])
        acc2 = (dde ** 2).sum(-1).mean(-1)  # (B, N - 2), centred on frames 1..N-2
        acc = masked_mean(acc2, valid[:, 2:] | valid[:, 1:-1] | valid[:, :-2])
        hitch = masked_mean(acc2, k[:, 1:-1] & (valid[:, 2:] | valid[:, :-2]))
        return rot + root + tc.dist_weight * dist + tc.pos_weight * (
            pos + tc.vel_weight * vel + tc.acc_weight * acc + tc.hitch_weight * hitch)

    def features(self, q, r, known):
        m = self.model
        qc, rc, _, _ = m.canonical(q, r, known)
        gt6d = matrix_to_6d(quat_to_matrix(qc))
        bq, br = m.base(qc, rc, known)
        return gt6d, rc, matrix_to_6d(quat_to_matrix(bq)), br

    def teacher_forcing(self, gt6d, gt_root, base6d, base_root, known, mask, target, source,
                        poses, z):
        """One masked pass on the ground truth; `source[f]` is the row that predicts frame f, so
        the predictions line up as a sequence in time for the loss's difference terms."""
        with self.autocast(gt6d.device):
            d6, dr = self.model.net(gt6d, gt_root, known, target, 0, mask, poses, z)
        bb = torch.arange(d6.shape[0], device=d6.device)[:, None]
        return self.loss(base6d + d6[bb, source].float(), base_root + dr[bb, source].float(),
                         gt6d, gt_root, known)

    def smoothing(self, gt6d, gt_root, base6d, base_root, known, graph, z):
        x6d = torch.where(known[..., :-1, None], gt6d, base6d)
        xr = torch.where(known[..., -1:], gt_root, base_root)
        if graph is not None:
            with torch.no_grad():
                zg = None if z is None else z.detach()
                x6d, xr, _ = self.model.generate(x6d, xr, base6d, base_root, known, *graph, zg)
        with self.autocast(gt6d.device):
            s6d, sr = self.model.smooth(x6d, xr, base6d, base_root, known, None, z)
        return self.loss(s6d, sr, gt6d, gt_root, known)
