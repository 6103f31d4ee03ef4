"""Rest-pose alignment between a user's rig and the canonical skeleton (numpy only, no bpy).

The model speaks the canonical skeleton's local rotations, whose rest pose (every rotation zero)
is the Bandai-Namco one. A user's rig rests in a pose of its own: a T- or A-pose, other bone rolls,
other axes. Each canonical joint j gets an alignment A_j, a rotation in canonical axes that turns
the canonical joint's rest frame into the rig's rest pose, found from where the joint's children
sit in both rests. A pose then maps across by keeping each bone's rotation away from its rest:

    G_j = D_j A_j,    D_j = W_j L_j^T

with W_j and L_j the rig bone's posed and rest rotations (canonical axes) and G_j the canonical
joint's world rotation. At the rig's rest the canonical skeleton takes the rig's rest pose, and in
every pose each bone points the same way in both skeletons. Bone rolls cancel out of D_j, so they
need no alignment. When the rig rests in the canonical pose (a Bandai BVH import), every A_j is
the identity and the map is the plain change of axes.

A bone's direction leaves its twist open. The canonical rest is no pose a body stands in (every
bone along its joint's x axis, the legs along the spine), so a T- or A-posed rig's limbs would be
turned half around from it, and a half turn's twist is arbitrary. Such rigs are aligned from
STANDING instead, a typical standing pose of the training data: A_j = M_j S_j with S_j its world
rotations and M_j the small turns from its bones onto the rig's. Whichever of the two poses needs
the smaller turns is used.
"""
import numpy as np

from . import rotations as rot

_EPS = 1e-9
_MIN_SINE = 0.1  # about 6 degrees: closer to parallel, a frame's side axis is mostly noise
# Local rotations (w, x, y, z) of the canonical joints in a typical standing pose: the average
# (principal eigenvector) of every second frame of the 68 walking clips of Bandai-Namco dataset-1.
STANDING = np.array([
    [1.0, 0.0, 0.0, 0.0], [0.7109, -0.0228, -0.0172, 0.7027], [0.7027, 0.7089, -0.0429, 0.0427],
    [0.9986, 0.0087, -0.0001, 0.0531], [0.9999, -0.0104, -0.003, -0.0126],
    [0.9997, -0.0263, 0.0026, -0.0007], [0.4823, -0.5093, -0.5145, -0.4933],
    [0.8412, 0.0193, -0.0248, -0.5398], [0.9375, 0.0302, -0.3462, 0.0155],
    [0.9875, 0.0492, -0.0103, 0.1494], [0.4908, 0.5431, -0.5152, 0.4458],
    [0.8524, 0.0219, 0.0115, -0.5224], [0.9426, 0.0481, -0.3298, 0.0215],
    [0.9856, 0.0567, -0.0377, 0.1551], [0.0193, -0.1385, 0.0331, -0.9896],
    [0.9538, -0.0007, 0.3004, 0.0003], [0.876, 0.0168, -0.482, -0.0016],
    [0.9819, -0.0032, -0.1892, 0.0035], [0.0642, 0.989, 0.0012, -0.1329],
    [0.9583, -0.0004, 0.2858, 0.0002], [0.8761, -0.0447, -0.4783, 0.041],
    [0.983, -0.005, -0.1834, 0.0042]])


def mapped_children(parents, mapped):
    """{mapped joint: [(mapped descendant, joints on the path after the joint)]}, nearest only:
    a path stops at the first mapped joint, so unmapped canonical joints are stepped over."""
    out = {j: [] for j in range(len(parents)) if mapped[j]}
    for k in range(len(parents)):
        if not mapped[k]:
            continue
        path, a = [k], parents[k]
        while a >= 0 and not mapped[a]:
            path.append(a)
            a = parents[a]
        if a >= 0:
            out[a].append((k, path[::-1]))
    return out


def mapped_parent(parents, mapped, j):
    """The nearest mapped canonical ancestor of joint j, or -1."""
    a = parents[j]
    while a >= 0 and not mapped[a]:
        a = parents[a]
    return a


def swing(a, b):
    """The smallest rotation matrix that turns direction a (3,) onto direction b (3,)."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis, c = np.cross(a, b), float(np.dot(a, b))
    s = np.linalg.norm(axis)
    if s < _EPS:
        if c > 0:
            return np.eye(3)
        # half turn about any axis orthogonal to a
        other = np.eye(3)[np.argmin(np.abs(a))]
        axis = np.cross(a, other)
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1.0 - c) * kx @ kx


def frame(up, side):
    """An orthonormal frame (columns) whose second axis is `up` and first is `side` made
    orthogonal to it."""
    y = up / np.linalg.norm(up)
    x = side - np.dot(side, y) * y
    x /= np.linalg.norm(x)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def _apart(a, b):
    """Whether directions a and b are far enough from parallel to span a frame."""
    return np.linalg.norm(np.cross(a, b)) > _MIN_SINE * np.linalg.norm(a) * np.linalg.norm(b)


def _directions(j, children, names, canon, heads, tol):
    """(canonical, rig) rest vectors from joint j that may orient it, the preferred first: the
    central child, each left-right pair's difference, then each child. A child that sits on j's
    head (a zero-length bone) lends its own central child's direction, and so on down."""
    def reach(k):
        while np.linalg.norm(heads[k] - heads[j]) <= tol and children[k]:
            k = sorted(children[k], key=lambda c: names[c[0]].endswith(("_L", "_R")))[0][0]
        return canon[k] - canon[j], heads[k] - heads[j]

    vec = {names[k]: reach(k) for k, _ in children[j]}
    central = [v for n, v in vec.items() if not n.endswith(("_L", "_R"))]
    pairs = [(vec[n][0] - vec[n[:-2] + "_R"][0], vec[n][1] - vec[n[:-2] + "_R"][1])
             for n in vec if n.endswith("_L") and n[:-2] + "_R" in vec]
    sided = [v for n, v in vec.items() if n.endswith(("_L", "_R"))]
    return [(c, r) for c, r in central + pairs + sided
            if np.linalg.norm(c) > _EPS and np.linalg.norm(r) > tol]


def alignments(names, parents, offsets, mapped, heads):
    """A (J, 3, 3), in canonical axes, for a rig whose mapped joints rest at `heads` (J, 3) (canonical
    axes, any units; rows of unmapped joints are ignored), from the canonical rest or from
    STANDING, whichever fits the rig's rest with the smaller turns (see the module docstring).

    A joint is aligned by the frame its two most telling child directions span (the central child
    and the left/right pair for the hips and chest); where its children give only one direction
    (a limb, or children in a line), by the smallest turn from the canonical direction, as carried
    by the parent's alignment, onto the rig's; where they give none (hands, head, toes, children
    all on the joint's head), it turns as its parent, itself perhaps turning as the grandparent.
    The top joint (joint_Root, which never turns in the data) is not aligned. Raises ValueError
    naming the joint when the hips, which nothing above can stand in for, give no direction.
    """
    rest = np.repeat(np.eye(3)[None], len(parents), axis=0)
    A, turn = _align(names, parents, offsets, mapped, heads, rest)
    if len(parents) == len(STANDING):
        S = global_rotations(rot.quat_to_matrix(STANDING), parents)
        A_standing, turn_standing = _align(names, parents, offsets, mapped, heads, S)
        if turn_standing < turn - 1e-6:  # a tie keeps the rest: a Bandai import stays exact
            return A_standing
    return A


def _align(names, parents, offsets, mapped, heads, S):
    """(A, total turn in radians of the limbs onto the rig's) from the pose of world rotations S."""
    J = len(parents)
    mapped = np.asarray(mapped, dtype=bool)
    heads = np.asarray(heads, dtype=np.float64)
    canon = np.zeros((J, 3))
    for j, p in enumerate(parents):  # the canonical joints' positions in that pose
        canon[j] = canon[p] + S[p] @ offsets[j] if p >= 0 else 0.0
    size = np.ptp(heads[mapped], axis=0).max() if mapped.any() else 0.0
    tol = max(size * 1e-6, _EPS)
    children = mapped_children(parents, mapped)
    M, turn = np.repeat(np.eye(3)[None], J, axis=0), 0.0
    for j in range(J):  # parents come first in the canonical order
        p = mapped_parent(parents, mapped, j)
        M[j] = M[p] if p >= 0 else np.eye(3)
        if not mapped[j] or not children[j] or parents[j] < 0:
            continue  # the top joint's child offset is where the hips start, not a bone
        found = _directions(j, children, names, canon, heads, tol)
        if not found:
            if p < 0 or parents[p] < 0:
                raise ValueError(f"joint {names[j]}: every mapped child "
                                 f"({', '.join(names[k] for k, _ in children[j])}) sits on its head, "
                                 f"so its rest orientation is unknown")
            continue
        (c1, r1), second = found[0], None
        for c, r in found[1:]:
            if _apart(c1, c) and _apart(r1, r):
                second = c, r
                break
        if second is not None:
            M[j] = frame(r1, second[1]) @ frame(c1, second[0]).T
        else:
            a = M[j] @ c1
            turn += np.arccos(np.clip(a @ r1 / np.linalg.norm(a) / np.linalg.norm(r1), -1.0, 1.0))
            M[j] = swing(a, r1) @ M[j]
    return M @ S, turn


def global_rotations(local, parents):
    """World rotations (..., J, 3, 3) from local ones along the canonical tree."""
    out = np.empty_like(local)
    for j, p in enumerate(parents):
        out[..., j, :, :] = local[..., j, :, :] if p < 0 else out[..., p, :, :] @ local[..., j, :, :]
    return out
