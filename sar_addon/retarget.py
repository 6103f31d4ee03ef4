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
"""
import numpy as np

_EPS = 1e-9
_MIN_SINE = 0.1  # about 6 degrees: closer to parallel, a frame's side axis is mostly noise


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
    axes, any units; rows of unmapped joints are ignored).

    A joint is aligned by the frame its two most telling child directions span (the central child
    and the left/right pair for the hips and chest); where its children give only one direction
    (a limb, or children in a line), by the smallest turn from the canonical direction, as carried
    by the parent's alignment, onto the rig's; where they give none (hands, head, toes, children
    all on the joint's head), it keeps its parent's alignment, itself perhaps the grandparent's.
    The top joint (joint_Root, which never turns in the data) is not aligned. Raises ValueError
    naming the joint when the hips, which nothing above can stand in for, give no direction.
    """
    J = len(parents)
    mapped = np.asarray(mapped, dtype=bool)
    heads = np.asarray(heads, dtype=np.float64)
    canon = np.zeros((J, 3))
    for j, p in enumerate(parents):  # the canonical rest positions (rest rotations are zero)
        canon[j] = canon[p] + offsets[j] if p >= 0 else 0.0
    size = np.ptp(heads[mapped], axis=0).max() if mapped.any() else 0.0
    tol = max(size * 1e-6, _EPS)
    children = mapped_children(parents, mapped)
    A = np.repeat(np.eye(3)[None], J, axis=0)
    for j in range(J):  # parents come first in the canonical order
        p = mapped_parent(parents, mapped, j)
        A[j] = A[p] if p >= 0 else np.eye(3)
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
            A[j] = frame(r1, second[1]) @ frame(c1, second[0]).T
        else:
            A[j] = swing(A[j] @ c1, r1) @ A[j]
    return A


def global_rotations(local, parents):
    """World rotations (..., J, 3, 3) from local ones along the canonical tree."""
    out = np.empty_like(local)
    for j, p in enumerate(parents):
        out[..., j, :, :] = local[..., j, :, :] if p < 0 else out[..., p, :, :] @ local[..., j, :, :]
    return out
