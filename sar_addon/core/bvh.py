"""BVH reading and writing in plain numpy.

Rotations are kept as local quaternions so that every consumer shares one convention; the
Euler channels of the file (degrees, R = R_c0 @ R_c1 @ R_c2) only exist at the boundary.
The MOTION block is parsed in one numpy call because the Bandai corpus has ~370k frames.
Every malformed file, whatever is wrong with it, raises BVHError with a one-line message naming
the line; values that are not finite 32-bit floats (NaN, inf, 1e39: Blender's F-curves and the
model hold float32) are refused here, so that no consumer ever sees them.
"""
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import rotations as rot

_POS = ("Xposition", "Yposition", "Zposition")
_ROT = ("Xrotation", "Yrotation", "Zrotation")
_FLOAT32_MAX = float(np.finfo(np.float32).max)
_MAX_DEPTH = 256  # joints nested deeper than this are a broken file, not a skeleton


class BVHError(ValueError):
    """A malformed BVH file; the message reads "SOURCE:LINE: what is wrong"."""


@dataclass
class BVH:
    names: list            # J joint names, depth-first file order
    parents: np.ndarray    # (J,) int, -1 for the root
    offsets: np.ndarray    # (J, 3) file units
    channels: list         # J tuples of channel names, in file order
    end_sites: dict        # joint index -> (3,) End Site offset
    frame_time: float
    rotations: np.ndarray  # (F, J, 4) local quaternions (w, x, y, z)
    positions: np.ndarray  # (F, J, 3) local translations
    values: np.ndarray = None  # (F, C) the MOTION block as read (None when built in code)

    def euler_order(self, j):
        """Axis order of joint j's rotation channels, e.g. "ZXY"; "ZXY" if it has none."""
        axes = "".join(c[0] for c in self.channels[j] if c in _ROT)
        return axes or "ZXY"


def split_lines(text):
    """Lines as an editor numbers them (\\n, \\r\\n or \\r), with their endings kept."""
    return re.findall(r"[^\r\n]*(?:\r\n|\r|\n)|[^\r\n]+$", text)


def _finite(v):
    return np.isfinite(v) & (np.abs(v) <= _FLOAT32_MAX)


def _tokens(lines, first):
    """(token, line number) pairs of the HIERARCHY block; braces are tokens of their own."""
    out = []
    for n, line in enumerate(lines, start=first):
        for tok in line.replace("{", " { ").replace("}", " } ").split():
            out.append((tok, n))
    return out


class _Hierarchy:
    def __init__(self, toks, end_line, source):
        self.toks, self.i, self.end_line, self.source = toks, 0, end_line, source
        self.names, self.parents, self.offsets, self.channels, self.end_sites = [], [], [], [], {}

    def error(self, msg, line=None):
        if line is None:
            line = self.toks[self.i][1] if self.i < len(self.toks) else self.end_line
        return BVHError(f"{self.source}:{line}: {msg}")

    def next(self, what):
        if self.i >= len(self.toks):
            raise self.error(f"expected {what} before MOTION (unbalanced braces?)")
        tok, line = self.toks[self.i]
        self.i += 1
        return tok, line

    def expect(self, word):
        tok, line = self.next(word)
        if tok != word:
            raise self.error(f"expected {word}, found {tok!r}", line)

    def floats(self, n, what):
        vals = []
        for _ in range(n):
            tok, line = self.next(what)
            try:
                vals.append(float(tok))
            except ValueError:
                raise self.error(f"{what} needs {n} numbers, found {tok!r}", line) from None
            if not _finite(vals[-1]):
                raise self.error(f"{what} value {tok!r} is not a finite number", line)
        return vals

    def joint(self, parent, depth=0):
        name, line = self.next("a joint name")
        if name in ("{", "}"):
            raise self.error(f"expected a joint name, found {name!r}", line)
        if name in self.names:
            raise self.error(f"joint name {name!r} is used twice; joint names must be unique", line)
        if depth > _MAX_DEPTH:
            raise self.error(f"joints nested more than {_MAX_DEPTH} deep (unbalanced braces?)", line)
        j = len(self.names)
        self.names.append(name)
        self.parents.append(parent)
        self.expect("{")
        self.expect("OFFSET")
        self.offsets.append(self.floats(3, "OFFSET"))
        self.channels.append(self.channel_list())
        while True:
            tok, line = self.next("'}'")
            if tok == "}":
                return
            if tok == "JOINT":
                self.joint(j, depth + 1)
            elif tok == "End":
                self.expect("Site")
                self.expect("{")
                self.expect("OFFSET")
                self.end_sites[j] = np.array(self.floats(3, "OFFSET"))
                self.expect("}")
            else:
                raise self.error(f"expected JOINT, End Site or '}}', found {tok!r}", line)

    def channel_list(self):
        if self.i < len(self.toks) and self.toks[self.i][0] != "CHANNELS":
            return ()
        self.expect("CHANNELS")
        tok, line = self.next("a channel count")
        if not (tok.isascii() and tok.isdigit()):
            raise self.error(f"CHANNELS count must be an integer, found {tok!r}", line)
        names = []
        for _ in range(int(tok)):
            name, cline = self.next("a channel name")
            if name not in _POS + _ROT:
                raise self.error(f"unknown channel {name!r}; expected one of "
                                 f"{', '.join(_POS + _ROT)} (is the CHANNELS count right?)", cline)
            names.append(name)
        n_rot = sum(c in _ROT for c in names)
        n_pos = len(names) - n_rot
        if n_rot not in (0, 3) or n_pos not in (0, 3) or len(set(names)) != len(names):
            raise self.error(f"CHANNELS needs 0 or 3 distinct position and 0 or 3 distinct "
                             f"rotation channels, found {names}", line)
        return tuple(names)


def _header_value(line, key, n, source, cast):
    if not line.strip().startswith(key):
        raise BVHError(f"{source}:{n}: expected '{key} ...', found {line.strip()!r}")
    try:
        return cast(line.split(":", 1)[1].strip())
    except ValueError:
        raise BVHError(f"{source}:{n}: {key} needs a number, found {line.strip()!r}") from None


def _channel_label(names, channels, col):
    for name, chans in zip(names, channels):
        if col < len(chans):
            return f"{name} {chans[col]}"
        col -= len(chans)
    return f"column {col}"


def _numbers(text, count):
    """The `count` numbers of whitespace-separated `text` in one numpy call (a Python list of
    strings for a 30,000-frame clip costs seconds and half a gigabyte), or None if any is not a
    number as Python's float reads it."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # numpy's "unmatched data"
        try:
            values = np.fromstring(text, dtype=np.float64, sep=" ")
        except (DeprecationWarning, ValueError):
            values = None
    if values is not None and values.size == count:
        return values
    try:  # the forms numpy's reader declines but float accepts (1_000, unicode digits)
        return np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        return None


def _non_numeric(lines, first, source):
    """The slow path, only on error: find the first value that is not a number."""
    for n, line in enumerate(lines, start=first):
        for v in line.split():
            try:
                float(v)
            except ValueError:
                return BVHError(f"{source}:{n}: non-numeric value {v!r}")
    return BVHError(f"{source}:{first}: frame values are not numbers")


def parse_bvh(text, source="<string>"):
    """The BVH of `text`; BVHError ("SOURCE:LINE: what is wrong") for any malformed file."""
    lines = [l.rstrip("\r\n") for l in split_lines(text)]
    starts = [i for i, l in enumerate(lines) if l.strip() in ("HIERARCHY", "MOTION")]
    kinds = [lines[i].strip() for i in starts]
    if "HIERARCHY" not in kinds:
        raise BVHError(f"{source}:1: missing HIERARCHY; a BVH file starts with it")
    if "MOTION" not in kinds:
        raise BVHError(f"{source}:{len(lines)}: missing MOTION block after the hierarchy")
    h, m = starts[kinds.index("HIERARCHY")], starts[kinds.index("MOTION")]
    if m < h:
        raise BVHError(f"{source}:{m + 1}: MOTION comes before HIERARCHY")

    hier = _Hierarchy(_tokens(lines[h + 1:m], h + 2), m + 1, source)
    hier.expect("ROOT")
    hier.joint(-1)
    if hier.i < len(hier.toks):
        tok, line = hier.toks[hier.i]
        raise hier.error(f"unexpected {tok!r} after the root joint closed "
                         f"(unbalanced braces, or a second ROOT)", line)

    if m + 2 >= len(lines):
        raise BVHError(f"{source}:{m + 1}: MOTION needs 'Frames:' and 'Frame Time:' lines")
    n_frames = _header_value(lines[m + 1], "Frames:", m + 2, source, int)
    frame_time = _header_value(lines[m + 2], "Frame Time:", m + 3, source, float)
    if n_frames < 0:
        raise BVHError(f"{source}:{m + 2}: Frames must not be negative, found {n_frames}")
    if not (_finite(frame_time) and frame_time > 0):
        raise BVHError(f"{source}:{m + 3}: Frame Time must be a positive number of seconds "
                       f"(1/30 s is 0.0333333), found {frame_time:g}")
    frame_lines = lines[m + 3:]
    width = sum(len(c) for c in hier.channels)
    counts = [len(l.split()) for l in frame_lines]
    for n, count in enumerate(counts, start=m + 4):
        if count and count != width:
            raise BVHError(f"{source}:{n}: frame has {count} values, the hierarchy "
                           f"declares {width} channels")
    rows = sum(c > 0 for c in counts)
    if rows != n_frames:
        raise BVHError(f"{source}:{m + 2}: Frames says {n_frames} but {rows} frame lines follow")
    values = _numbers("\n".join(frame_lines), n_frames * width)
    if values is None:
        raise _non_numeric(frame_lines, m + 4, source)
    values = values.reshape(n_frames, width)
    bad = ~_finite(values)
    if bad.any():
        f, c = np.argwhere(bad)[0]
        n = m + 4 + [i for i, r in enumerate(frame_lines) if r.split()][f]
        raise BVHError(f"{source}:{n}: frame {f} (counting from 0), channel "
                       f"{_channel_label(hier.names, hier.channels, c)}, is {values[f, c]:g}, "
                       f"not a finite number; fix or remove that frame")

    J = len(hier.names)
    offsets = np.array(hier.offsets, dtype=np.float64)
    rotations = rot.quat_identity((n_frames, J))
    positions = np.broadcast_to(offsets, (n_frames, J, 3)).copy()
    by_order = {}  # Euler order -> ([joints], [value columns]); one conversion per order
    col = 0
    for j, chans in enumerate(hier.channels):
        pos = [col + chans.index(c) for c in _POS if c in chans]
        if pos:
            positions[:, j] = values[:, pos]
        rot_idx = [i for i, c in enumerate(chans) if c in _ROT]
        if rot_idx:
            group = by_order.setdefault("".join(chans[i][0] for i in rot_idx), ([], []))
            group[0].append(j)
            group[1].append([col + i for i in rot_idx])
        col += len(chans)
    for order, (joints, cols) in by_order.items():
        mats = rot.euler_to_matrix(np.radians(values[:, cols]), order)  # (F, Jg, 3, 3)
        rotations[:, joints] = rot.matrix_to_quat(mats)
    return BVH(names=hier.names, parents=np.array(hier.parents, dtype=int), offsets=offsets,
               channels=hier.channels, end_sites=hier.end_sites, frame_time=frame_time,
               rotations=rotations, positions=positions, values=values)


def read_text(path, source=None):
    """A BVH file's text, newlines untouched; BVHError naming the line of a byte that is not text
    (`source`, default the file's name, starts the message)."""
    path = Path(path)
    data = path.read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise BVHError(f"{source or path.name}:{line}: byte 0x{data[e.start]:02x} is not text (UTF-8); "
                       f"is this a BVH file?") from None


def read_bvh(path):
    path = Path(path)
    return parse_bvh(read_text(path), source=path.name)


def _euler_degrees(quats, order):
    """Euler triples (F, 3) in degrees, kept continuous from frame to frame so curves never jump."""
    e = rot.matrix_to_euler(rot.quat_to_matrix(quats), order)  # (F, 3)
    for f in range(1, len(e)):
        e[f] = rot.euler_continuity(e[f], e[f - 1])
    return np.degrees(e)


def format_bvh(bvh, precision=6):
    """BVH text with each joint's own channel layout; `precision` is decimals after the point."""
    out = ["HIERARCHY"]
    children = {j: [] for j in range(len(bvh.names))}
    for j, p in enumerate(bvh.parents):
        if p >= 0:
            children[int(p)].append(j)
    num = f"{{:.{precision}f}}"

    def vec(v):
        return " ".join(num.format(x) for x in v)

    def emit(j, depth):
        pad = "  " * depth
        kind = "ROOT" if bvh.parents[j] < 0 else "JOINT"
        out.append(f"{pad}{kind} {bvh.names[j]}")
        out.append(pad + "{")
        out.append(f"{pad}  OFFSET {vec(bvh.offsets[j])}")
        if bvh.channels[j]:
            out.append(f"{pad}  CHANNELS {len(bvh.channels[j])} {' '.join(bvh.channels[j])}")
        for c in children[j]:
            emit(c, depth + 1)
        if j in bvh.end_sites:
            out.extend([f"{pad}  End Site", f"{pad}  {{",
                        f"{pad}    OFFSET {vec(bvh.end_sites[j])}", f"{pad}  }}"])
        out.append(pad + "}")

    roots = [j for j, p in enumerate(bvh.parents) if p < 0]
    if len(roots) != 1:
        raise ValueError(f"a BVH file has exactly one root joint, this skeleton has {len(roots)}")
    emit(roots[0], 0)

    F = bvh.rotations.shape[0]
    cols = []
    for j, chans in enumerate(bvh.channels):
        euler = None
        if any(c in _ROT for c in chans):
            order = bvh.euler_order(j)
            euler = dict(zip(order, _euler_degrees(bvh.rotations[:, j], order).T))
        for c in chans:
            cols.append(bvh.positions[:, j, "XYZ".index(c[0])] if c in _POS else euler[c[0]])
    values = np.stack(cols, axis=1) if cols else np.zeros((F, 0))
    out += ["MOTION", f"Frames: {F}", f"Frame Time: {bvh.frame_time:.7g}"]
    fmt = " ".join([f"%.{precision}f"] * values.shape[1])
    out += [fmt % tuple(row) for row in values]
    return "\n".join(out) + "\n"


def write_bvh(path, bvh):
    Path(path).write_text(format_bvh(bvh))
