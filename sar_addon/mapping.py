"""Bone names -> the canonical skeleton's joints, by name alone (plain Python, no bpy).

Names are split into namespace (``mixamorig:``), deform prefix (``DEF-``), side, base word and
segment number; the base word is looked up in an alias table. Rigs that mean different things by
one word (``LeftShoulder`` is a clavicle beside ``LeftArm`` but the upper arm beside ``LeftElbow``)
are told apart by which other names exist, because the hierarchy is not always at hand.
"""
import re

CANONICAL = ("joint_Root", "Hips", "Spine", "Chest", "Neck", "Head",
             "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L",
             "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R",
             "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L",
             "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R")
CANONICAL_PARENTS = (-1, 0, 1, 2, 3, 4, 3, 6, 7, 8, 3, 10, 11, 12, 1, 14, 15, 16, 1, 18, 19, 20)
CORE = ("Hips", "Spine", "UpperLeg_L", "LowerLeg_L", "Foot_L", "UpperLeg_R", "LowerLeg_R", "Foot_R",
        "UpperArm_L", "LowerArm_L", "UpperArm_R", "LowerArm_R")

# base word (lower case, no separators) -> canonical joint without its side
_SIDED = {
    "shoulder": "Shoulder", "clavicle": "Shoulder", "collar": "Shoulder", "collarbone": "Shoulder",
    "upperarm": "UpperArm", "uparm": "UpperArm", "arm": "UpperArm", "humerus": "UpperArm",
    "lowerarm": "LowerArm", "forearm": "LowerArm", "elbow": "LowerArm", "radius": "LowerArm",
    "hand": "Hand", "wrist": "Hand",
    "upperleg": "UpperLeg", "upleg": "UpperLeg", "thigh": "UpperLeg", "femur": "UpperLeg",
    "hip": "UpperLeg",
    "lowerleg": "LowerLeg", "leg": "LowerLeg", "shin": "LowerLeg", "knee": "LowerLeg",
    "calf": "LowerLeg", "tibia": "LowerLeg",
    "foot": "Foot", "ankle": "Foot",
    "toes": "Toes", "toe": "Toes", "toebase": "Toes", "ball": "Toes",
}
_CENTRAL = {"jointroot": "joint_Root", "hips": "Hips", "pelvis": "Hips", "chest": "Chest",
            "thorax": "Chest", "upperchest": "Chest", "neck": "Neck", "lowerneck": "Neck",
            "head": "Head"}
_SPINE = {"lowerback": 0, "spine": 1, "upperback": 2}  # rank along the chain

_NAMESPACE = re.compile(r"^.*[:|]")
_PREFIX = re.compile(r"^(DEF|def)[-_.]")
_SIDE_RULES = (  # (pattern, whether the base word must be a known limb word)
    (re.compile(r"^(?P<base>.+?)[._\- ](?P<side>[LlRr])(?P<num>[._]\d+)?$"), False),  # thigh.L.001
    (re.compile(r"^(?P<side>[LlRr])[._\- ](?P<base>.+)$"), False),                     # L_Hand
    (re.compile(r"^(?P<base>.*?)(?P<side>Left|Right|left|right|LEFT|RIGHT)(?P<rest>.*)$"), False),
    (re.compile(r"^(?P<side>[LR])(?P<base>[A-Z][A-Za-z]+\d*)$"), True),                # LHand
    (re.compile(r"^(?P<side>[lr])(?P<base>[a-z]+\d*)$"), True),                        # lfemur
)
_NUMBER = re.compile(r"^(?P<word>.*?)[._]?(?P<num>\d+)?$")


def _split(name):
    """(side 'L'/'R'/None, base word, segment number) of one bone name."""
    core = _PREFIX.sub("", _NAMESPACE.sub("", name))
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
    for name in names:
        side, word, num = parts[name]
        if side is None:
            if word in _SPINE:
                spine.append((_SPINE[word], num, name))
            elif word in _CENTRAL and num == 0:
                out.setdefault(_CENTRAL[word], name)
            continue
        joint = _SIDED.get(word)
        if joint is None or num:
            continue
        if word == "shoulder" and not has_upper_arm:
            joint = "UpperArm"  # LeftShoulder/LeftElbow/LeftWrist rigs
        out.setdefault(f"{joint}_{side}", name)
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
    if "Hips" not in out:  # CMU's ASF-derived files call the pelvis "root"
        out.update({"Hips": n for n in names if parts[n] == (None, "root", 0)})
    return {j: out[j] for j in CANONICAL if j in out}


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
