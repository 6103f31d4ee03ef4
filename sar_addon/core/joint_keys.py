"""A joint keyed on a partly known frame is met smoothly, not in a one-frame step.

The model keeps a known joint exactly where it is given, but the frames beside it are generated,
and a model that has not learnt partial knowledge (the shipped one's per-joint terms) aims them
where it would have put that joint itself: the joint then jumps to its key and back. Here each
such joint is turned on its unknown frames by the amount its path around the key (the midpoint
of the frames either side) misses the key, in full next to the key and eased to nothing at the
joint's next known frames either side, so that the path runs through its key.
"""
import numpy as np

from . import rotations as rot
from .pins import eased


def _miss(quats, root, f, j):
    """How far joint j's path around frame f misses its value there: a rotation vector (3,)
    for a joint, a displacement for the root's position (j == J)."""
    if j < quats.shape[1]:
        mid = rot.quat_slerp(quats[f - 1, j], quats[f + 1, j], 0.5)
        return rot.quat_to_aa(rot.quat_mul(rot.quat_conj(mid), quats[f, j]))
    return root[f] - 0.5 * (root[f - 1] + root[f + 1])


def meet_joint_keys(quats, root, keys, frames, known):
    """Canonical poses (quats (F, J, 4), root (F, 3)), with whole keys at `keys` and the partly
    known frames `frames` (P,) (indices into F) knowing `known` (P, J + 1): each known joint's
    unknown frames turned onto its key as above. Known values come back unchanged."""
    quats, root = np.array(quats, dtype=np.float64), np.array(root, dtype=np.float64)
    F, J = quats.shape[:2]
    inner = (frames > 0) & (frames < F - 1)
    for j in range(J + 1):
        at = frames[inner & known[:, j]]
        if not len(at):
            continue
        anchors = np.union1d(keys, frames[known[:, j]])
        values = {a: np.zeros(3) for a in anchors}
        for f in at:
            values[f] = _miss(quats, root, f, j)
        free = np.setdiff1d(np.arange(anchors[0], anchors[-1] + 1), anchors)
        shift = eased(anchors, np.array([values[a] for a in anchors]), free)  # (n, 3)
        if j < J:
            quats[free, j] = rot.quat_mul(quats[free, j], rot.aa_to_quat(shift))
        else:
            root[free] += shift
    return quats, root
