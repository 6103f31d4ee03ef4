"""The SAR regressor (paper section 3.2): spatial pose encoder, GPT-2 temporal decoder driven by
the FDAM, MLP spatial pose decoder.

Additions to the paper:
- every input token also carries the position of the frame its output predicts (`target`), because
  with a shuffled order the next frame is no longer "the one to the right";
- a stage embedding tells the generation passes (row predicts `target`) from the smoothing pass
  (row refines its own frame);
- knowledge per joint: each joint token carries whether that joint is known, and the row that
  generates a frame also sees that frame's known joints (`cond`), so that a partly known frame is
  generated like any other, conditioned on what is known of it (docs/MODEL.md, "Per-joint keys");
- a variation code z (`latent`): every row adds a projection of it, and z = 0 adds nothing, so
  the fill with z = 0 is the one fill; training draws z from a posterior over the whole window
  (`posterior`), a conditional VAE's, so that z ~ N(0, I) draws other plausible fills.
The decoder's last layer and both per-joint terms start at zero, so an untrained model returns its
input interpolation, and a model trained before the per-joint terms existed loads unchanged.
"""
import math
from dataclasses import dataclass
from typing import List, Optional, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor


@dataclass
class SARConfig:
    n_joints: int = 22        # joints of the canonical skeleton
    joint_dim: int = 16       # spatial encoder width per joint (paper: 24)
    spatial_layers: int = 2   # spatial transformer blocks (paper: 4)
    spatial_heads: int = 4    # (paper: 12)
    width: int = 192          # temporal decoder width (paper: 1248)
    layers: int = 4           # temporal GPT-2 blocks (paper: 6)
    heads: int = 6            # (paper: 8)
    max_frames: int = 96      # longest window trained on; longer fills are split (docs/MODEL.md)
    dropout: float = 0.0
    base: str = "slerp"       # what the residual is over: "slerp" gap by gap, or "spline", a cubic
                              # through the known frames, smooth across keys (Inbetween.base)
    latent: int = 0           # width of the variation code z; 0: one fill per keys


class Block(nn.Module):
    """Pre-LN transformer block (GPT-2) with an optional boolean attention mask."""

    def __init__(self, width: int, heads: int, dropout: float):
        super().__init__()
        self.heads = heads
        self.ln1 = nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.ln2 = nn.LayerNorm(width)
        self.mlp = nn.Sequential(nn.Linear(width, 4 * width), nn.GELU(),
                                 nn.Linear(4 * width, width), nn.Dropout(dropout))
        self.dropout = dropout

    def _split(self, x: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
        b, t, c = x.shape
        q, k, v = self.qkv(self.ln1(x)).split(c, dim=-1)
        shape = (b, t, self.heads, c // self.heads)
        return (q.view(shape).transpose(1, 2), k.view(shape).transpose(1, 2),
                v.view(shape).transpose(1, 2))  # (B, H, T, D) each

    def _finish(self, x: Tensor, y: Tensor) -> Tensor:
        b, h, t, d = y.shape
        x = x + self.proj(y.transpose(1, 2).reshape(b, t, h * d))
        return x + self.mlp(self.ln2(x))

    def forward(self, x: Tensor, mask: Optional[Tensor]) -> Tensor:
        """x (B, T, C); mask (B, T, T) bool, mask[b, i, j]: row i may attend to column j."""
        q, k, v = self._split(x)
        m: Optional[Tensor] = None
        if mask is not None:
            m = mask.unsqueeze(1)
        p = self.dropout if self.training else 0.0
        return self._finish(x, F.scaled_dot_product_attention(q, k, v, attn_mask=m, dropout_p=p))

    def step(self, x: Tensor, cols: Tensor, mask_row: Tensor, k_cache: Tensor,
             v_cache: Tensor) -> Tensor:
        """T new rows per batch element, written into the caches at `cols` before attending.

        x (B, T, C); cols (B, T) long; mask_row (B, T, S) bool; caches (B, H, S, D), updated in
        place. Rows of one call may attend to each other only where the mask allows it.
        """
        q, k, v = self._split(x)
        idx = cols.view(cols.shape[0], 1, cols.shape[1], 1).expand(k.shape)
        k_cache.scatter_(2, idx, k)
        v_cache.scatter_(2, idx, v)
        y = F.scaled_dot_product_attention(q, k_cache, v_cache, attn_mask=mask_row.unsqueeze(1))
        return self._finish(x, y)


class SpatialEncoder(nn.Module):
    """A transformer across the joints (and a root token) of each frame, flattened to one vector."""

    def __init__(self, cfg: SARConfig):
        super().__init__()
        d = cfg.joint_dim
        self.joint_in = nn.Linear(6, d)
        self.root_in = nn.Linear(3, d)
        self.joint_emb = nn.Parameter(torch.randn(cfg.n_joints + 1, d) * 0.02)
        self.joint_known = nn.Parameter(torch.zeros(cfg.n_joints + 1, d))  # added where known
        self.blocks = nn.ModuleList([Block(d, cfg.spatial_heads, cfg.dropout)
                                     for _ in range(cfg.spatial_layers)])
        self.out = nn.Linear((cfg.n_joints + 1) * d, cfg.width)

    def forward(self, rot6d: Tensor, root: Tensor, known: Tensor) -> Tensor:
        """rot6d (B, T, J, 6), root (B, T, 3), known (B, T, J + 1): per joint, the root last."""
        return self.encode(rot6d, root, self.joint_terms(known))

    def joint_terms(self, known: Tensor) -> Tensor:
        """What each joint token adds to its pose's features (B, T, J + 1, d): which joint it is
        and whether it is known; fixed through a generation, so computed once for every row."""
        flag = partly(known).unsqueeze(-1).to(self.joint_emb.dtype)
        return self.joint_emb + flag * self.joint_known

    def encode(self, rot6d: Tensor, root: Tensor, terms: Tensor) -> Tensor:
        """`forward` with the joint terms given (B, T, J + 1, d)."""
        b, t, j, _ = rot6d.shape
        x = torch.cat([self.joint_in(rot6d), self.root_in(root).unsqueeze(2)], dim=2) + terms
        x = x.reshape(b * t, j + 1, -1)
        for blk in self.blocks:
            x = blk(x, None)
        return self.out(x.reshape(b, t, -1))  # (B, T, C)


def per_joint(known: Tensor, joints: int) -> Tensor:
    """known (B, T), one flag a frame, as (B, T, J + 1), one a joint and the root; (B, T, J + 1)
    as it is."""
    if known.dim() == 2:
        return known.unsqueeze(-1).expand(known.shape[0], known.shape[1], joints + 1)
    return known


def partly(known: Tensor) -> Tensor:
    """known (B, T, J + 1) on the partly known frames only: the per-joint terms see nothing else,
    so that whole-pose windows (every frame wholly known or not at all) go through the network
    as they did before the terms existed, whatever the terms learn."""
    return known & ~known.all(-1, keepdim=True)


def sinusoid(pos: Tensor, width: int) -> Tensor:
    """Sinusoidal embedding of integer positions (...,) -> (..., width)."""
    i = torch.arange(width // 2, device=pos.device, dtype=torch.float32)
    freq = torch.exp(-math.log(10000.0) * 2.0 * i / width)
    ang = pos.to(torch.float32).unsqueeze(-1) * freq
    return torch.cat([torch.sin(ang), torch.cos(ang)], dim=-1)


class SARNet(nn.Module):
    def __init__(self, cfg: SARConfig):
        super().__init__()
        self.width = cfg.width
        self.n_joints = cfg.n_joints
        self.encoder = SpatialEncoder(cfg)
        self.target_proj = nn.Linear(cfg.width, cfg.width)
        self.stage_emb = nn.Embedding(2, cfg.width)
        self.known_emb = nn.Embedding(2, cfg.width)
        # the known joints of the frame a row generates (6D and root, masked, with the mask)
        self.cond = nn.Linear(cfg.n_joints * 7 + 4, cfg.width, bias=False)
        nn.init.zeros_(self.cond.weight)
        self.latent = cfg.latent
        if cfg.latent:  # z = 0 adds nothing
            self.latent_in = nn.Parameter(torch.randn(cfg.latent, cfg.width) * 0.02)
        else:  # a buffer: an unused parameter would stall DDP's reduction
            self.register_buffer("latent_in", torch.zeros(0, cfg.width))
        # q(z | window): from the encoded poses of the whole window, the capture's in training
        self.posterior = nn.Sequential(nn.Linear(cfg.width, cfg.width), nn.GELU(),
                                       nn.Linear(cfg.width, 2 * cfg.latent)) if cfg.latent else nn.Identity()
        self.blocks = nn.ModuleList([Block(cfg.width, cfg.heads, cfg.dropout)
                                     for _ in range(cfg.layers)])
        self.ln_f = nn.LayerNorm(cfg.width)
        self.decoder = nn.Sequential(nn.Linear(cfg.width, cfg.width), nn.GELU(),
                                     nn.Linear(cfg.width, cfg.n_joints * 6 + 3))
        nn.init.zeros_(self.decoder[2].weight)
        nn.init.zeros_(self.decoder[2].bias)

    def condition(self, rot6d: Tensor, root: Tensor, known: Tensor) -> Tensor:
        """What a row sees of the frame it generates: its known joints (rot6d (B, T, J, 6), root
        (B, T, 3), known (B, T, J + 1)); zero for a frame with nothing or everything known."""
        k = partly(known).to(rot6d.dtype)
        kj, kr = k[..., :-1, None], k[..., -1:]
        x = torch.cat([(rot6d * kj).flatten(2), kj.flatten(2), root * kr, kr], dim=-1)
        return self.cond(x)

    def encode_posterior(self, poses: Tensor, known: Tensor) -> Tuple[Tensor, Tensor]:
        """Mean and log-variance (B, latent) of q(z | window) from its encoded poses (B, N, C),
        averaged over the frames not wholly known (known (B, N, J + 1)): what the gap does."""
        h = self.posterior[0](poses)
        w = (~known.all(-1)).to(h.dtype).unsqueeze(-1)
        h = (h * w).sum(1) / w.sum(1).clamp_min(1.0)
        out = self.posterior[2](self.posterior[1](h))
        return out[:, :self.latent], out[:, self.latent:]

    def row_terms(self, rot6d: Tensor, root: Tensor, known: Tensor, target: Tensor,
                  stage: int, z: Optional[Tensor] = None) -> Tensor:
        """What row i's token adds to its frame's encoded pose, for every row i of the window at
        once (B, N, C): its position, the frame it predicts (`target` (B, N)), whether it is
        known (known (B, N, J + 1)), the stage, the known joints of its target (`condition`) and
        the variation code z (B, latent), where given.
        None of it changes while a generation fills the unknown joints, so the steps of
        `Inbetween.generate` read it from here rather than each computing its own."""
        b, n = target.shape
        pos = torch.arange(n, device=rot6d.device).expand(b, -1)
        at = target[:, :, None]
        cond = self.condition(rot6d.gather(1, at[..., None].expand(rot6d.shape)),
                              root.gather(1, at.expand(root.shape)),
                              known.gather(1, at.expand(known.shape)))
        x = sinusoid(pos, self.width) + self.target_proj(sinusoid(target, self.width))
        x = x + self.known_emb(known.all(-1).long()) + self.stage_emb.weight[stage] + cond
        if z is not None:
            x = x + (z @ self.latent_in).unsqueeze(1)
        return x

    def decode(self, h: Tensor) -> Tuple[Tensor, Tensor]:
        out = self.decoder(self.ln_f(h))
        b, t, _ = out.shape
        return out[..., :-3].reshape(b, t, self.n_joints, 6), out[..., -3:]  # deltas

    def forward(self, rot6d: Tensor, root: Tensor, known: Tensor, target: Tensor, stage: int,
                mask: Tensor, poses: Optional[Tensor] = None, z: Optional[Tensor] = None
                ) -> Tuple[Tensor, Tensor]:
        """All rows at once: rot6d (B, N, J, 6), root (B, N, 3), known (B, N, J + 1), target
        (B, N), mask (B, N, N); `poses` (B, N, C), their SpatialEncoder output where the caller
        has it already; z (B, latent) the variation code. Returns the deltas (B, N, J, 6),
        (B, N, 3) that row i predicts for frame target[i]."""
        known = per_joint(known, self.n_joints)
        if poses is None:
            poses = self.encoder(rot6d, root, known)
        x = poses + self.row_terms(rot6d, root, known, target, stage, z)
        for blk in self.blocks:
            x = blk(x, mask)
        return self.decode(x)

    def new_caches(self, batch: int, frames: int, device: torch.device) -> List[Tensor]:
        heads = self.blocks[0].heads
        shape = (batch, heads, frames, self.width // heads)
        return [torch.zeros(shape, device=device) for _ in range(2 * len(self.blocks))]

    def step(self, poses: Tensor, terms: Tensor, rows: Tensor, mask_row: Tensor,
             caches: List[Tensor]) -> Tuple[Tensor, Tensor]:
        """T rows per batch element, the frames at `rows` (B, T): their encoded poses
        (SpatialEncoder.encode, (B, T, C)) and row_terms (B, T, C), mask_row (B, T, N). Returns
        the deltas each row predicts for its target frame."""
        x = poses + terms
        i = 0
        for blk in self.blocks:
            x = blk.step(x, rows, mask_row, caches[2 * i], caches[2 * i + 1])
            i += 1
        return self.decode(x)
