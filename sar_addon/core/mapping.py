"""Bone names -> the canonical skeleton's joints, by name and by the armature's structure
(numpy only, no bpy).

Names are split into namespace (``mixamorig:``), deform prefix (``DEF-``), vendor prefix
(``CC_Base_``), side, base word and segment number; the base word is looked up in an alias table.
Rigs that mean different things by one word (``LeftShoulder`` is a clavicle beside ``LeftArm`` but
the upper arm beside ``LeftElbow``) are told apart by which other names exist. Where names do not
decide, the tree and rest geometry do: the feet are the lowest points, the head the highest, the
hips where legs and spine part, the arms the two widest branches of the spine, and segment lengths
place each joint along its limb.
"""
import re

import numpy as np

CANONICAL = ("joint_Root", "Hips", "Spine", "Chest", "Neck", "Head",
             "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L",
             "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R",
             "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L",
             "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R")
CANONICAL_PARENTS = (-1, 0, 1, 2, 3, 4, 3, 6, 7, 8, 3, 10, 11, 12, 1, 14, 15, 16, 1, 18, 19, 20)
# Body part -> canonical joints: strength per part, and the parts the model is trained to take
# known apart from the rest of the pose. The root is the hips' whole transform (trajectory and turn).
PARTS = {
    "root": ("joint_Root", "Hips"),
    "spine": ("Spine", "Chest", "Neck", "Head"),
    "arm_l": ("Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L"),
    "arm_r": ("Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R"),
    "leg_l": ("UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L"),
    "leg_r": ("UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"),
}
CORE = ("Hips", "Spine", "UpperLeg_L", "LowerLeg_L", "Foot_L", "UpperLeg_R", "LowerLeg_R", "Foot_R",
        "UpperArm_L", "LowerArm_L", "UpperArm_R", "LowerArm_R")

# base word (lower case, no separators) -> canonical joint without its side
_SIDED = {
    "shoulder": "Shoulder", "clavicle": "Shoulder", "collar": "Shoulder", "collarbone": "Shoulder",
    "upperarm": "UpperArm", "uparm": "UpperArm", "arm": "UpperArm", "humerus": "UpperArm",
    "shldr": "UpperArm",
    "lowerarm": "LowerArm", "forearm": "LowerArm", "elbow": "LowerArm", "radius": "LowerArm",
    "hand": "Hand", "wrist": "Hand",
    "upperleg": "UpperLeg", "upleg": "UpperLeg", "thigh": "UpperLeg", "femur": "UpperLeg",
    "hip": "UpperLeg",
    "lowerleg": "LowerLeg", "leg": "LowerLeg", "shin": "LowerLeg", "knee": "LowerLeg",
    "calf": "LowerLeg", "tibia": "LowerLeg",
    "foot": "Foot", "ankle": "Foot",
    "toes": "Toes", "toe": "Toes", "toebase": "Toes", "ball": "Toes",
}
_CENTRAL = {"jointroot": "joint_Root", "hips": "Hips", "hip": "Hips", "pelvis": "Hips",
            "chest": "Chest", "thorax": "Chest", "upperchest": "Chest", "neck": "Neck",
            "lowerneck": "Neck", "necktwist": "Neck", "head": "Head"}
_SPINE = {"lowerback": 0, "abdomen": 0, "waist": 0, "spine": 1, "upperback": 2}  # rank along the chain

_NAMESPACE = re.compile(r"^.*[:|]")
_PREFIX = re.compile(r"^(DEF|def)[-_.]")
_VENDOR = re.compile(r"^CC_Base_")  # Character Creator / iClone
_SIDE_RULES = (  # (pattern, whether the base word must be a known limb word)
    (re.compile(r"^(?P<base>.+?)[._\- ](?P<side>[LlRr])(?P<num>[._]\d+)?$"), False),  # thigh.L.001
    (re.compile(r"^(?P<side>[LlRr])[._\- ](?P<base>.+)$"), False),                     # L_Hand
    (re.compile(r"^(?P<base>.*?)(?P<side>Left|Right|left|right|LEFT|RIGHT)(?P<rest>.*)$"), False),
    (re.compile(r"^(?P<side>[LR])(?P<base>[A-Z][A-Za-z]+\d*)$"), True),                # LHand
    (re.compile(r"^(?P<side>[lr])(?P<base>[A-Z][A-Za-z]+\d*)$"), True),                # lShldr
    (re.compile(r"^(?P<side>[lr])(?P<base>[a-z]+\d*)$"), True),                        # lfemur
)
_NUMBER = re.compile(r"^(?P<word>.*?)[._]?(?P<num>\d+)?$")


def _split(name):
    """(side 'L'/'R'/None, base word, segment number) of one bone name."""
    core = _VENDOR.sub("", _PREFIX.sub("", _NAMESPACE.sub("", name)))
    for rule, needs_alias in _SIDE_RULES:
        m = rule.match(core)
        if not m:
            continue
        side = m.group("side")[0].upper()
        base = m.group("base") + (m.groupdict().get("rest") or "")
        word, num = _word(base)
        extra = m.groupdict().get("num")
        if extra:
            num = int(extra[1:])
        if needs_alias and word not in _SIDED:
            continue  # "lowerback" is not a left "owerback"
        if word:
            return side, word, num
    word, num = _word(core)
    return None, word, num


def _word(text):
    m = _NUMBER.match(text)
    word = re.sub(r"[^a-z]", "", m.group("word").lower())
    return word, int(m.group("num")) if m.group("num") else 0


def map_bones(names):
    """{canonical joint: bone name} for the joints these bone names cover.

    Where DEF- bones exist (a generated Rigify rig) only they are considered, since the rig's
    controls repeat the same words. A limb word with a segment number (``DEF-thigh.L.001``,
    a twist segment) is skipped; on the spine the numbers order the chain.
    """
    names = list(names)
    if any(_PREFIX.match(_NAMESPACE.sub("", n)) for n in names):
        names = [n for n in names if _PREFIX.match(_NAMESPACE.sub("", n))]
    parts = {n: _split(n) for n in names}
    words = {(s, w) for s, w, _ in parts.values()}
    has_upper_arm = any(w in ("arm", "upperarm", "uparm", "humerus") for _, w in words)
    out = {}
    spine = []  # (number, name) of the spine chain, for Rigify and Mixamo numbering
    central = []  # (number, joint, name): the lowest number wins (Chest over Chest2, neck_01)
    for name in names:
        side, word, num = parts[name]
        if side is None:
            if word in _SPINE:
                spine.append((_SPINE[word], num, name))
            elif word in _CENTRAL:
                central.append((num, _CENTRAL[word], name))
            continue
        joint = _SIDED.get(word)
        if joint is None or num:
            continue
        if word == "shoulder" and not has_upper_arm:
            joint = "UpperArm"  # LeftShoulder/LeftElbow/LeftWrist rigs
        out.setdefault(f"{joint}_{side}", name)
    for _, joint, name in sorted(central, key=lambda c: c[0]):
        out.setdefault(joint, name)
    spine.sort()
    rigify = any(parts[n][1] == "spine" and n.rstrip("0123456789").endswith(".") for _, _, n in spine)
    chain = [n for _, _, n in spine]
    if rigify:  # spine = hips, .001-.002 spine, .003 chest, .004 neck, last = head
        by_num = {parts[n][2]: n for n in chain}
        for joint, num in (("Hips", 0), ("Spine", 1), ("Chest", 3), ("Neck", 4)):
            if num in by_num:
                out.setdefault(joint, by_num[num])
        if max(by_num) >= 5:
            out.setdefault("Head", by_num[max(by_num)])
    elif chain:
        out.setdefault("Spine", chain[0])
        if len(chain) > 1:
            out.setdefault("Chest", chain[-1])
    roots = [n for n in names if parts[n] == (None, "root", 0)]
    if roots:  # CMU's ASF-derived files call the pelvis "root"; Unreal's root is above the pelvis
        out.setdefault("Hips" if "Hips" not in out else "joint_Root", roots[0])
    return {j: out[j] for j in CANONICAL if j in out}


# ---- structure ------------------------------------------------------------------------------

_UP = np.array([0.0, 1.0, 0.0])      # canonical axes: Y up,
_FORWARD = np.array([0.0, 0.0, 1.0])  # the character faces +Z, so its left is +X
_SHORT = 0.6  # at a wrist or ankle the next segment (hand, foot: 0.2-0.4 of the one before) is
# short; at an elbow or knee it is not (forearm, shin: 0.8-1.05 of the upper arm, thigh)


class _Tree:
    """An armature's bones as index arrays: parent, heads and tails (canonical axes)."""

    def __init__(self, bones):
        self.names = [b[0] for b in bones]
        index = {n: i for i, n in enumerate(self.names)}
        self.parent = [index.get(b[1], -1) for b in bones]
        self.head = np.array([b[2] for b in bones], dtype=np.float64).reshape(-1, 3)
        self.tail = np.array([b[3] for b in bones], dtype=np.float64).reshape(-1, 3)
        self.children = [[] for _ in bones]
        for i, p in enumerate(self.parent):
            if p >= 0:
                self.children[p].append(i)
        points = np.concatenate([self.head, self.tail])
        self.size = float(np.ptp(points, axis=0).max()) if len(points) else 0.0

    def path(self, i):
        """Bone i and its ancestors, top first."""
        out = [i]
        while self.parent[out[-1]] >= 0:
            out.append(self.parent[out[-1]])
        return out[::-1]

    def below(self, i):
        """Bone i and every bone under it."""
        out, todo = [], [i]
        while todo:
            out.append(todo.pop())
            todo.extend(self.children[out[-1]])
        return out

    def points(self, chain):
        """[(point, bone)] along a chain of bones: each head, coincident heads merged into the
        first bone at that spot (a zero-length bone), then the last bone's tail (bone None)."""
        out = []
        for i in chain:
            if not out or np.linalg.norm(self.head[i] - out[-1][0]) > 1e-4 * self.size:
                out.append((self.head[i], i))
        out.append((self.tail[chain[-1]], None))
        return out


def _limb(tree, chain, lead):
    """Joints along a leg or arm chain: the ankle or wrist is the first point, at least two
    segments in, after which the next segment is short; the two bones before it are the
    thigh and shin (upper arm and forearm), and `lead` names the joints before and after."""
    pts = tree.points(chain)
    seg = [np.linalg.norm(b[0] - a[0]) for a, b in zip(pts[:-1], pts[1:])]
    for h in range(2, len(pts) - 1):
        if seg[h] < _SHORT * seg[h - 1]:
            break
    else:
        return {}
    before, upper, lower, end, after = lead
    out = {upper: pts[h - 2][1], lower: pts[h - 1][1], end: pts[h][1]}
    if before and h >= 3:
        out[before] = pts[h - 3][1]
    if after:
        kids = tree.children[pts[h][1]]
        dist = [np.linalg.norm(tree.head[k] - pts[h][0]) for k in kids]
        if kids and max(dist) > 1e-4 * tree.size:
            out[after] = kids[int(np.argmax(dist))]
    return out


def _upper_body(tree, paths, spine, side):
    """map_structure's arms, chest, spine, neck and head: {joint: bone index}, from the path
    `spine` from the hips to the head and `side` (bones -> "L" or "R"); nothing without two arms."""
    out = {}
    on_spine = set(spine)
    branches = [(k, i) for i in spine for k in tree.children[i] if k not in on_spine]
    reach = {k: np.linalg.norm(tree.head[tree.below(k)] - tree.head[k], axis=1).max()
             for k, _ in branches}
    arms = {}
    for k, i in sorted(branches, key=lambda b: -reach[b[0]]):
        s = side(tree.below(k))
        if s not in arms:
            arms[s] = (k, i)
    if len(arms) == 2:
        for s, (k, i) in arms.items():
            below = tree.below(k)
            tip = below[int(np.argmax(np.linalg.norm(tree.head[below] - tree.head[k], axis=1)))]
            chain = paths[tip][paths[tip].index(k):]
            out.update({f"{j}_{s}": b for j, b in _limb(
                tree, chain, ("Shoulder", "UpperArm", "LowerArm", "Hand", None)).items()})
        chest = min((spine.index(i) for _, i in arms.values()))
        out["Chest"] = spine[chest]
        if chest > 0:
            out["Spine"] = spine[0]
        after = spine[chest + 1:]
        if after:
            out["Neck"] = after[0]
        if len(after) == 2:
            out["Head"] = after[1]
        elif len(after) > 2:  # the skull is the longest segment after the neck's first
            pts = tree.points(after)
            lengths = {p[1]: np.linalg.norm(q[0] - p[0]) for p, q in zip(pts[:-1], pts[1:])}
            out["Head"] = max(after[1:], key=lambda b: lengths.get(b, 0.0))
    return out


def map_structure(bones):
    """{canonical joint: bone name} from the armature's tree and rest geometry alone.

    `bones` are (name, parent name or None, head, tail) in canonical axes (Y up, facing +Z), any
    units. The two feet are the lowest bone and the lowest one whose common ancestor with it sits
    well above the floor; the head is the highest; the hips are where the three part, and their
    parent, if any, is the top joint. The arms are the two branches off the spine that reach
    furthest; left is left of where the toes point (else of +Z); the chest is where they branch.
    Rigs it cannot read (no legs below, no spine above) give what was found, perhaps nothing.
    """
    tree = _Tree(bones)
    if not tree.names or tree.size <= 0:
        return {}
    height = np.minimum(tree.head[:, 1], tree.tail[:, 1])
    top = np.maximum(tree.head[:, 1], tree.tail[:, 1])
    floor, span = height.min(), top.max() - height.min()
    paths = [tree.path(i) for i in range(len(tree.names))]

    def common(*bones):
        n = 0
        while all(len(paths[b]) > n and paths[b][n] == paths[bones[0]][n] for b in bones):
            n += 1
        return paths[bones[0]][n - 1] if n else -1

    foot_a = int(np.argmin(height))
    foot_b = next((int(b) for b in np.argsort(height, kind="stable") if b != foot_a
                   and (c := common(foot_a, b)) >= 0 and tree.head[c, 1] > floor + 0.3 * span), None)
    head_top = int(np.argmax(top))
    if foot_b is None:
        return {}
    hips = common(foot_a, foot_b, head_top)
    if hips < 0 or hips in (foot_a, foot_b, head_top):
        return {}
    out = {"Hips": hips}
    if tree.parent[hips] >= 0:
        out["joint_Root"] = tree.parent[hips]
    legs = [paths[f][paths[f].index(hips) + 1:] for f in (foot_a, foot_b)]
    spine = paths[head_top][paths[head_top].index(hips) + 1:]
    found = [_limb(tree, leg, (None, "UpperLeg", "LowerLeg", "Foot", "Toes")) for leg in legs]
    toes = [tree.head[f["Toes"]] - tree.head[f["Foot"]] for f in found if "Toes" in f]
    forward = np.sum(toes, axis=0) if toes else _FORWARD
    forward = forward - (forward @ _UP) * _UP
    if np.linalg.norm(forward) < 1e-6 * tree.size:
        forward = _FORWARD
    left = np.cross(_UP, forward / np.linalg.norm(forward))

    def side(bones):
        return "L" if (tree.head[bones].mean(axis=0) - tree.head[hips]) @ left > 0 else "R"

    sides = [side([leg[-1]]) for leg in legs]  # by the feet: the thighs may share a pelvis
    if sides[0] != sides[1]:
        for s, f in zip(sides, found):
            out.update({f"{j}_{s}": b for j, b in f.items()})
    out.update(_upper_body(tree, paths, spine, side))
    return {j: tree.names[out[j]] for j in CANONICAL if j in out}


def auto_map(bones):
    """({canonical joint: bone name}, {joint: "name" or "structure"}): names where they are
    clear, the structure elsewhere (so names also settle what the geometry leaves open). A name is
    clear when it agrees with the tree: the bone it names hangs below the bone of the joint's
    mapped canonical parent (the top joint's is above the hips), and no other joint has it.
    """
    names = [b[0] for b in bones]
    parent = {b[0]: b[1] for b in bones}
    by_name, by_structure = map_bones(names), map_structure(bones)

    def ancestors(bone):
        out = []
        while parent.get(bone) is not None:
            bone = parent[bone]
            out.append(bone)
        return out

    out, why = {}, {}
    order = ["Hips", "joint_Root"] + [j for j in CANONICAL if j not in ("Hips", "joint_Root")]
    for joint in order:
        j = CANONICAL.index(joint)
        p = CANONICAL_PARENTS[j]
        while p >= 0 and CANONICAL[p] not in out:
            p = CANONICAL_PARENTS[p]
        above = out.get(CANONICAL[p]) if p >= 0 else None
        for reason, found in (("name", by_name), ("structure", by_structure)):
            bone = found.get(joint)
            if bone is None or bone in out.values():
                continue
            if joint == "joint_Root":
                ok = "Hips" in out and bone in ancestors(out["Hips"])
            else:
                ok = above is None or above in ancestors(bone)
            if ok:
                out[joint], why[joint] = bone, reason
                break
    return {j: out[j] for j in CANONICAL if j in out}, {j: why[j] for j in CANONICAL if j in why}


def coverage(mapping):
    """(mapped joints, all canonical joints)."""
    return len(mapping), len(CANONICAL)


def missing_core(mapping):
    return [j for j in CORE if j not in mapping]


def check_core(mapping):
    """Refuse a mapping that lacks a core joint: the model cannot pose a body without it."""
    missing = missing_core(mapping)
    if missing:
        raise ValueError(f"no bone found for the core joint(s) {', '.join(missing)}; rename the "
                         f"bones (e.g. thigh.L, LeftUpLeg, UpperLeg_L) so that they can be mapped")


def twist_chain(bone, parent, taken=()):
    """[bone, its twist segments]: the children named bone.001, bone.002, ..., each the child of
    the one before and mapped to no joint of its own (`taken`), as Rigify splits DEF-thigh.L
    into DEF-thigh.L and DEF-thigh.L.001. `parent` is {bone: parent bone or None}; a joint's
    pose is its whole chain's, from the first segment's head to the last one's tail."""
    chain = [bone]
    while True:
        segment = f"{bone}.{len(chain):03d}"
        if segment in taken or parent.get(segment) != chain[-1]:
            return chain
        chain.append(segment)
