"""The canonical skeleton (the Bandai-Namco hierarchy) as code, for demos and tests without data."""
import numpy as np

from sar_addon.core.mapping import CANONICAL, CANONICAL_PARENTS
from sar_addon.core.bvh import BVH
from sar_addon.core.skeleton import Skeleton

# OFFSETs (cm) of data/dataset-1_bow_active_001.bvh, the hierarchy all Bandai clips share
OFFSETS = np.array([
    [0, 0, 0], [0.847027, 93.984, -452.225], [15.7357, 0, 0], [8.98455, -0.406207, 0],
    [16.3773, 0, 0], [6.45672, 0, 0],
    [12.9942, -0.242716, 4.98039], [5.34809, 0, 0], [24.3286, 0, 0], [22.2916, 0, 0],
    [12.9945, -0.242716, -4.98039], [-5.34813, 0, 0], [-24.3289, 0, 0], [-22.2915, 0, 0],
    [-2.19248, -6.46944, 0], [39.0811, 0, 0], [40.9854, 0, 0], [11.7543, 0, 0],
    [-2.19251, 6.46944, 0], [-39.0811, 0, 0], [-40.9854, 0, 0], [-11.7543, 0, 0]])
CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
HIPS = CANONICAL.index("Hips")


def skeleton():
    """The canonical skeleton in metres, Hips carrying the trajectory."""
    return Skeleton(names=CANONICAL, parents=np.array(CANONICAL_PARENTS), offsets=OFFSETS * 0.01,
                    root=HIPS)


def canonical_bvh(quats, hips_cm, frame_time=1 / 30):
    """A Bandai-style BVH of local rotations (F, 22, 4) and Hips positions (F, 3) in centimetres."""
    quats = np.asarray(quats, dtype=np.float64)
    positions = np.broadcast_to(OFFSETS, (len(quats), len(CANONICAL), 3)).copy()
    positions[:, HIPS] = hips_cm
    return BVH(names=list(CANONICAL), parents=np.array(CANONICAL_PARENTS), offsets=OFFSETS,
               channels=[CHANNELS] * len(CANONICAL),
               end_sites={j: np.zeros(3) for j in (5, 9, 13, 17, 21)},
               frame_time=frame_time, rotations=quats, positions=positions)
