"""The few rotation ops the network needs, in TorchScript-able torch.

Same conventions as sar_addon/core/rotations.py (the numpy reference these are tested against):
quaternions (w, x, y, z), matrices rotate column vectors, 6D = the first two matrix columns.
"""
import torch
from torch import Tensor


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz,
                        aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw], dim=-1)


def quat_conj(q: Tensor) -> Tensor:
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def aa_to_quat(aa: Tensor) -> Tensor:
    angle = aa.norm(p=2, dim=-1, keepdim=True)
    half = 0.5 * angle
    k = torch.where(angle < 1e-4, 0.5 - angle * angle / 48.0,
                    torch.sin(half) / angle.clamp_min(1e-12))
    return torch.cat([torch.cos(half), aa * k], dim=-1)


def quat_to_aa(q: Tensor) -> Tensor:
    q = q / q.norm(p=2, dim=-1, keepdim=True).clamp_min(1e-12)
    q = torch.where(q[..., :1] < 0, -q, q)
    s = q[..., 1:].norm(p=2, dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(s, q[..., :1])
    k = torch.where(s < 1e-6, 2.0 + angle * angle / 12.0, angle / s.clamp_min(1e-12))
    return q[..., 1:] * k


def quat_to_matrix(q: Tensor) -> Tensor:
    q = q / q.norm(p=2, dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    m = torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], dim=-1)
    return m.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(m: Tensor) -> Tensor:
    """Shepperd's method, as in the numpy reference."""
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    cands = torch.stack([
        torch.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
        torch.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
        torch.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
        torch.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
    ], dim=-2)  # (..., 4, 4)
    best = torch.diagonal(cands, dim1=-2, dim2=-1).argmax(-1)  # (...)
    idx = best[..., None, None].expand(best.shape + (1, 4))
    q = torch.gather(cands, -2, idx).squeeze(-2)
    q = q / q.norm(p=2, dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.where(q[..., :1] < 0, -q, q)


def matrix_to_6d(m: Tensor) -> Tensor:
    return torch.cat([m[..., :, 0], m[..., :, 1]], dim=-1)


def sixd_to_matrix(d6: Tensor) -> Tensor:
    a = d6[..., :3] / d6[..., :3].norm(p=2, dim=-1, keepdim=True).clamp_min(1e-8)
    b = d6[..., 3:] - (a * d6[..., 3:]).sum(-1, keepdim=True) * a
    b = b / b.norm(p=2, dim=-1, keepdim=True).clamp_min(1e-8)
    return torch.stack([a, b, torch.cross(a, b, dim=-1)], dim=-1)


def quat_slerp(q0: Tensor, q1: Tensor, t: Tensor) -> Tensor:
    """Shortest-path SLERP; t has q0's shape without the last axis."""
    t = t.unsqueeze(-1)
    dot = (q0 * q1).sum(-1, keepdim=True)
    # a tie (a half turn apart), as the numpy reference breaks it: by q1's rotation, not its sign
    lead = torch.gather(q1, -1, (q1 != 0).to(torch.int64).argmax(-1, keepdim=True))
    q1 = torch.where((dot < 0) | ((dot == 0) & (lead < 0)), -q1, q1)
    dot = dot.abs().clamp(max=1.0)
    theta = torch.acos(dot)
    sin = torch.sin(theta)
    near = sin < 1e-6
    safe = torch.where(near, torch.ones_like(sin), sin)
    w0 = torch.where(near, 1.0 - t, torch.sin((1.0 - t) * theta) / safe)
    w1 = torch.where(near, t, torch.sin(t * theta) / safe)
    q = w0 * q0 + w1 * q1
    return q / q.norm(p=2, dim=-1, keepdim=True).clamp_min(1e-12)
