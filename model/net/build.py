"""An Inbetween network for a skeleton: its joints, its hips (the facing) and its mirror."""
import torch

from model.net.inbetween import Inbetween
from model.net.network import SARConfig
from sar_addon.core.skeleton import mirror_map


def hip_pair(skeleton):
    """The left and right hip joints: the root's mirrored children, the left named so."""
    kids = [j for j in range(len(skeleton.names)) if skeleton.parents[j] == skeleton.root]
    pairs = skeleton.mirror_pairs
    left = [j for j in kids if pairs[j] != j and ("L" in skeleton.names[j].split("_")[-1]
                                                  or "Left" in skeleton.names[j])]
    return left[0], int(pairs[left[0]])


def mirror_tables(skeleton):
    pairs, sign, turn, factor = mirror_map(skeleton)
    return (torch.from_numpy(pairs).long(), *(torch.tensor(x, dtype=torch.float32)
                                              for x in (sign, turn, factor)))


def make_model(cfg: SARConfig, skeleton) -> Inbetween:
    return Inbetween(cfg, list(skeleton.names), [int(p) for p in skeleton.parents],
                     torch.tensor(skeleton.offsets, dtype=torch.float32), int(skeleton.root),
                     hip_pair(skeleton), mirror_tables(skeleton))
