"""A SLERP model that records its calls, and random key chains: for the windowing tests."""
import numpy as np

from sar_addon.core import models


class Recorder(models.SlerpModel):
    """SLERP, with every call's inputs kept and the generated hips lifted by the call's number,
    so that a later window's context shows which call made it."""

    graph_kinds = ("smoothing",)  # a key's pass: SLERP again, lifted by its call's number

    def __init__(self):
        super().__init__()
        self.calls, self.kinds = [], []

    def fill(self, rotations, root, known, graph, spacing=8, mirrored=True):
        self.calls.append((rotations.copy(), root.copy(), known.copy()))
        self.kinds.append((graph, mirrored))
        r, t = super().fill(rotations, root, known, graph, spacing)
        t = t.copy()
        t[~known] += np.float32(len(self.calls))
        return r, t


def chain(keys, seed=0, joints=3):
    rng = np.random.default_rng(seed)
    keys = np.asarray(keys)
    aa = rng.normal(0, 0.4, (len(keys), joints, 3)).astype(np.float32)
    return aa, rng.normal(0, 1, (len(keys), 3)).astype(np.float32), keys
