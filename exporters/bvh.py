"""BVH (Biovision Hierarchy) reading and writing.

Conventions
-----------
* A ``CHANNELS`` list ``Zrotation Xrotation Yrotation`` is the intrinsic Euler order ``"ZXY"``:
  ``R_local = Rz @ Rx @ Ry`` (degrees in the file), applied to column vectors.
* Local translation of a joint:

  - the **root**: ``OFFSET + (Xposition, Yposition, Zposition)`` (Meredith & Maddock, "Motion
    Capture File Formats Explained": the root's translation is the sum of its offset and its
    position channels; with the usual root ``OFFSET 0 0 0`` this equals the channels), unless
    the channels are absolute: when their clip mean lies within half the OFFSET's length of the
    OFFSET (exporters that write the first frame's position as the root OFFSET), they replace
    it (:attr:`BvhData.root_offset_added` is then ``False``);
  - any **other joint** with position channels: the channel values *replace* its ``OFFSET``
    (they hold the whole local translation; in every shared clip they equal the OFFSET at
    rest, so adding them would double the bone); joints without position channels use the OFFSET.
    Blender's armature importer also replaces the OFFSET, for every joint.

  Channels missing from a joint's position triple default to the OFFSET component.
* ``FK``: ``G_j = G_parent @ R_j`` and ``p_j = p_parent + G_parent @ t_j``.
* Lengths are converted to metres with one scale per file (:data:`UNIT_SCALES`); the unit is
  detected from the skeleton's size unless given.
"""

from __future__ import annotations

import gzip
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flex2anim.atomic import atomic_write
from flex2anim.errors import InputError
from flex2anim.kinematics import end_site_positions, forward_kinematics
from flex2anim.motion import Motion
from flex2anim.rotations import euler_to_matrix, matrix_to_euler, quat_to_matrix

#: Metres per file unit.  ``"cmu"``: the CMU motion-capture "units" (ASF/AMC ``length 0.45``
#: in inches, i.e. 1 unit = 0.45 / 0.0254 ... = 0.0254 / 0.45 m = 0.056444 m).
UNIT_SCALES: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    "cmu": 0.0254 / 0.45,
}

#: Expected size of an adult in metres for unit detection: the longest path (sum of bone
#: lengths) from the first branching joint (the pelvis) to a leaf, e.g. pelvis to fingertip.
_REFERENCE_SIZE_M = 1.0

_POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
_ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")


@dataclass(frozen=True)
class BvhEndSite:
    """An ``End Site``: a leaf point with an offset (metres) from its joint."""

    name: str
    parent: int
    offset: np.ndarray


@dataclass(frozen=True)
class BvhData:
    """The contents of a BVH file.

    Attributes:
        path: the file read.
        joint_names: ``J`` joint names, parent-first (file order).
        parents: ``J`` parent indices, ``-1`` for the root.
        offsets: ``(J, 3)`` ``OFFSET`` of each joint from its parent, metres, parent frame.
        channels: per joint, its channel names in file order.
        end_sites: the ``End Site`` leaves (named ``<joint>_End``).
        frames: ``(F, C)`` raw channel values as in the file (file units, degrees).
        frame_time: seconds per frame.
        scale: metres per file unit.
        units: the unit name (a key of :data:`UNIT_SCALES`).
        root_offset_added: whether the root's position channels add to its OFFSET (see
            the module doc) rather than replace it.
    """

    path: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: tuple[BvhEndSite, ...]
    frames: np.ndarray
    frame_time: float
    scale: float
    units: str
    root_offset_added: bool = True

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def num_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def channel_offsets(self) -> np.ndarray:
        """``(J,)`` index of each joint's first channel in a frame row."""
        counts = np.array([len(c) for c in self.channels])
        return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)

    def rotation_order(self, joint: int) -> str:
        """Intrinsic Euler order of a joint's rotation channels (e.g. ``"ZXY"``), ``""`` if none."""
        return "".join(c[0] for c in self.channels[joint] if c in _ROTATION_CHANNELS)

    def local_rotations(self) -> np.ndarray:
        """``(F, J, 3, 3)`` local rotation matrices (identity for joints without rotation channels).

        A joint with fewer than three rotation channels composes the ones it has in file order.
        """
        out = np.broadcast_to(np.eye(3), (self.num_frames, self.num_joints, 3, 3)).copy()
        start = self.channel_offsets()
        groups: dict[str, list[tuple[int, list[int]]]] = {}
        for j, names in enumerate(self.channels):
            cols = [start[j] + k for k, c in enumerate(names) if c in _ROTATION_CHANNELS]
            if cols:
                order = self.rotation_order(j)
                groups.setdefault(order, []).append((j, cols))
        for order, members in groups.items():
            joints = [j for j, _ in members]
            angles = np.deg2rad(self.frames[:, np.array([c for _, c in members])])
            if len(order) == 3:
                out[:, joints] = euler_to_matrix(angles, order)
            else:
                for k, axis in enumerate(order):
                    one = np.zeros(angles.shape[:-1] + (3,))
                    one[..., "XYZ".index(axis)] = angles[..., k]
                    out[:, joints] = out[:, joints] @ euler_to_matrix(one, "XYZ")
        return out

    def local_translations(self) -> np.ndarray:
        """``(F, J, 3)`` local translation of each joint from its parent, metres (see module doc)."""
        out = np.broadcast_to(self.offsets, (self.num_frames, self.num_joints, 3)).copy()
        start = self.channel_offsets()
        for j, names in enumerate(self.channels):
            for k, name in enumerate(names):
                if name in _POSITION_CHANNELS:
                    axis = _POSITION_CHANNELS.index(name)
                    value = self.frames[:, start[j] + k] * self.scale
                    added = j == 0 and self.root_offset_added
                    out[:, j, axis] = value + (self.offsets[j, axis] if added else 0.0)
        return out

    def global_positions(self, end_sites: bool = False) -> np.ndarray:
        """World positions by FK, metres: ``(F, J, 3)``, or ``(F, J + E, 3)`` with end sites last."""
        translations = self.local_translations()
        pos, grot = forward_kinematics_varying(self.local_rotations(), translations, self.parents)
        if not end_sites or not self.end_sites:
            return pos
        parents = tuple(e.parent for e in self.end_sites)
        ends = end_site_positions(pos, grot, parents, np.stack([e.offset for e in self.end_sites]))
        return np.concatenate([pos, ends], axis=1)


def forward_kinematics_varying(
    local_rotations: np.ndarray, local_translations: np.ndarray, parents: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """FK with per-frame translations: ``(F, J, 3, 3)``, ``(F, J, 3)`` → positions, global rotations.

    The root's translation is its world position.
    """
    return forward_kinematics(local_rotations, local_translations, parents, local_translations[:, 0])


# ----------------------------------------------------------------------------------------- reading


def _read_text(path: Path) -> str:
    try:
        raw = path.read_bytes()
    except OSError as error:
        raise InputError(f"cannot read file: {error.strerror or error}", path) from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as error:
            raise InputError(f"corrupt gzip data: {error}", path) from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


class _Tokens:
    """Whitespace tokens of the HIERARCHY section with their 1-based line numbers."""

    def __init__(self, lines: list[str], path: Path) -> None:
        self.items: list[tuple[str, int]] = [
            (tok, number) for number, line in enumerate(lines, start=1) for tok in line.split()
        ]
        self.pos = 0
        self.path = path
        self.last_line = len(lines)

    def error(self, problem: str, line: int | None = None) -> InputError:
        line = line if line is not None else (self.items[self.pos][1] if self.pos < len(self.items) else self.last_line)
        return InputError(f"line {line}: {problem}", self.path)

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise self.error(f"unexpected end of HIERARCHY, expected {what}")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok != word:
            raise self.error(f"expected {word!r}, got {tok!r}", line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise self.error(f"expected a number for {what}, got {tok!r}", line) from None
        if not math.isfinite(value):
            raise self.error(f"{what} is not finite: {tok!r}", line)
        return value

    def name(self, keyword_line: int, what: str) -> str:
        """The rest of the keyword's line as a name (names may contain spaces)."""
        first, line = self.next(what)
        if line != keyword_line:
            raise self.error(f"expected {what} on the same line", keyword_line)
        parts = [first]
        while self.pos < len(self.items) and self.items[self.pos][1] == line:
            parts.append(self.items[self.pos][0])
            self.pos += 1
        return " ".join(parts)

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None


@dataclass
class _Hierarchy:
    names: list[str]
    parents: list[int]
    offsets: list[list[float]]
    channels: list[tuple[str, ...]]
    end_sites: list[tuple[str, int, list[float]]]


def _parse_joint(tokens: _Tokens, name: str, parent: int, out: _Hierarchy) -> None:
    index = len(out.names)
    if name in out.names:
        raise tokens.error(f"duplicate joint name {name!r}")
    out.names.append(name)
    out.parents.append(parent)
    tokens.expect("{")
    tokens.expect("OFFSET")
    out.offsets.append([tokens.number("OFFSET x"), tokens.number("OFFSET y"), tokens.number("OFFSET z")])
    channels: tuple[str, ...] = ()
    if tokens.peek() == "CHANNELS":
        tokens.next("CHANNELS")
        count_tok, line = tokens.next("a channel count")
        if not count_tok.isdigit():
            raise tokens.error(f"expected a channel count, got {count_tok!r}", line)
        names = [tokens.next("a channel name") for _ in range(int(count_tok))]
        for channel, channel_line in names:
            if channel not in _POSITION_CHANNELS + _ROTATION_CHANNELS:
                raise tokens.error(f"unknown channel {channel!r} of joint {name!r}", channel_line)
        channels = tuple(c for c, _ in names)
        if len(set(channels)) != len(channels):
            raise tokens.error(f"joint {name!r} repeats a channel", line)
    out.channels.append(channels)
    while True:
        tok, line = tokens.next(f"'}}' closing joint {name!r}")
        if tok == "}":
            return
        if tok == "JOINT":
            _parse_joint(tokens, tokens.name(line, "a joint name"), index, out)
        elif tok == "End":
            tokens.expect("Site")
            tokens.expect("{")
            tokens.expect("OFFSET")
            offset = [tokens.number("OFFSET x"), tokens.number("OFFSET y"), tokens.number("OFFSET z")]
            tokens.expect("}")
            suffix = "" if not any(e[1] == index for e in out.end_sites) else f"{len(out.end_sites)}"
            out.end_sites.append((f"{name}_End{suffix}", index, offset))
        else:
            raise tokens.error(f"expected 'JOINT', 'End Site' or '}}' in joint {name!r}, got {tok!r}", line)


def _parse_hierarchy(lines: list[str], path: Path) -> _Hierarchy:
    tokens = _Tokens(lines, path)
    tokens.expect("HIERARCHY")
    tok, line = tokens.next("'ROOT'")
    if tok != "ROOT":
        raise tokens.error(f"expected 'ROOT', got {tok!r}", line)
    name = tokens.name(line, "the root name")
    out = _Hierarchy([], [], [], [], [])
    _parse_joint(tokens, name, -1, out)
    if tokens.peek() is not None:
        tok, line = tokens.next("end")
        raise tokens.error(f"unexpected {tok!r} after the root joint's closing brace (one ROOT per file)", line)
    return out


_FRAMES_RE = re.compile(r"^\s*Frames\s*:\s*(\S+)\s*$")
_FRAME_TIME_RE = re.compile(r"^\s*Frame\s+Time\s*:\s*(\S+)\s*$")


def _branch_size(parents: list[int], offsets: np.ndarray, ends: list[tuple[str, int, list[float]]]) -> float:
    """Longest path length (file units) from the first branching joint (the pelvis) to a leaf."""
    branches = np.zeros(len(parents), dtype=int)
    for p in parents[1:]:
        branches[p] += 1
    for _, p, _ in ends:
        branches[p] += 1
    start = 0
    while branches[start] == 1 and start + 1 < len(parents) and parents[start + 1] == start:
        start += 1
    lengths = np.linalg.norm(offsets, axis=1)
    path = {start: 0.0}
    for j in range(start + 1, len(parents)):
        if parents[j] in path:
            path[j] = path[parents[j]] + lengths[j]
    best = max(path.values())
    for _, p, offset in ends:
        if p in path:
            best = max(best, path[p] + float(np.linalg.norm(offset)))
    return best


def detect_units(size: float) -> str:
    """The unit (key of :data:`UNIT_SCALES`) making a skeleton ``size`` closest to an adult's.

    ``size`` is the longest pelvis-to-leaf path in file units (about 1 m for an adult).
    """
    if not size > 0:
        return "m"
    return min(UNIT_SCALES, key=lambda u: abs(math.log(size * UNIT_SCALES[u] / _REFERENCE_SIZE_M)))


def read_bvh(path: str | Path, units: str | None = None) -> BvhData:
    """Read a ``.bvh`` or gzip-compressed ``.bvh.gz`` file.

    Args:
        path: the file.
        units: the file's length unit (a key of :data:`UNIT_SCALES`); detected when ``None``.

    Returns:
        :class:`BvhData` with offsets in metres and raw channel values.

    Raises:
        InputError: naming the file and line, for an unreadable or malformed file.
    """
    path = Path(path)
    if units is not None and units not in UNIT_SCALES:
        raise ValueError(f"units must be one of {sorted(UNIT_SCALES)}, got {units!r}")
    lines = _read_text(path).splitlines()
    motion_line = next((i for i, line in enumerate(lines) if line.strip() == "MOTION"), None)
    if motion_line is None:
        raise InputError("no MOTION section", path)
    hierarchy = _parse_hierarchy(lines[:motion_line], path)

    # Header: 'Frames:' and 'Frame Time:' (a repeated 'MOTION' line is tolerated).
    i = motion_line + 1
    while i < len(lines) and lines[i].strip() in ("", "MOTION"):
        i += 1
    match = _FRAMES_RE.match(lines[i]) if i < len(lines) else None
    if match is None or not match.group(1).isdigit():
        raise InputError(f"line {i + 1}: expected 'Frames: <count>'", path)
    declared = int(match.group(1))
    i += 1
    match = _FRAME_TIME_RE.match(lines[i]) if i < len(lines) else None
    try:
        frame_time = float(match.group(1)) if match else float("nan")
    except ValueError:
        frame_time = float("nan")
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise InputError(f"line {i + 1}: expected 'Frame Time: <seconds>' with a positive number", path)
    first_data = i + 1

    num_channels = sum(len(c) for c in hierarchy.channels)
    data = [(n, line) for n, line in enumerate(lines[first_data:], start=first_data + 1) if line.strip()]
    if not data:
        raise InputError("the MOTION section has no frames", path)
    counts = [len(line.split()) for _, line in data]
    for (number, _), count in zip(data, counts):
        if count != num_channels:
            raise InputError(f"line {number}: {count} values, expected {num_channels} channels", path)
    if len(data) != declared:
        raise InputError(f"'Frames: {declared}' but the file has {len(data)} frames", path)
    try:
        frames = np.array(" ".join(line for _, line in data).split(), dtype=np.float64)
    except ValueError:
        for number, line in data:
            for tok in line.split():
                try:
                    float(tok)
                except ValueError:
                    raise InputError(f"line {number}: not a number: {tok!r}", path) from None
        raise
    frames = frames.reshape(len(data), num_channels)
    if not np.all(np.isfinite(frames)):
        row = int(np.argwhere(~np.isfinite(frames))[0, 0])
        raise InputError(f"line {data[row][0]}: value is not finite", path)

    raw_offsets = np.array(hierarchy.offsets, dtype=np.float64)
    if units is None:
        units = detect_units(_branch_size(hierarchy.parents, raw_offsets, hierarchy.end_sites))
    scale = UNIT_SCALES[units]
    root_columns = [k for k, c in enumerate(hierarchy.channels[0]) if c in _POSITION_CHANNELS]
    root_axes = [_POSITION_CHANNELS.index(hierarchy.channels[0][k]) for k in root_columns]
    root_offset = raw_offsets[0, root_axes]
    absolute = bool(root_columns) and np.linalg.norm(root_offset) > 0 and bool(
        np.linalg.norm(frames[:, root_columns].mean(axis=0) - root_offset) < 0.5 * np.linalg.norm(root_offset))
    return BvhData(
        path=str(path),
        joint_names=tuple(hierarchy.names),
        parents=tuple(hierarchy.parents),
        offsets=raw_offsets * scale,
        channels=tuple(hierarchy.channels),
        end_sites=tuple(BvhEndSite(n, p, np.array(o) * scale) for n, p, o in hierarchy.end_sites),
        frames=frames,
        frame_time=frame_time,
        scale=scale,
        units=units,
        root_offset_added=not absolute,
    )


# ----------------------------------------------------------------------------------------- writing


def unwrap_euler(angles: np.ndarray, order: str) -> np.ndarray:
    """Make ``(T, ..., 3)`` Euler angles (radians) continuous along time (axis 0).

    Per frame, picks among the two equivalent Tait-Bryan solutions ``(a, b, c)`` and
    ``(a + pi, pi - b, c + pi)``, each shifted by multiples of 2 pi, the one closest to the
    previous frame's angles.  The rotations are unchanged.
    """
    if len(order) != 3 or len(set(order.upper())) != 3:
        raise ValueError(f"unwrap_euler needs a Tait-Bryan order of three distinct axes, got {order!r}")
    out = np.array(angles, dtype=np.float64, copy=True)
    two_pi = 2.0 * np.pi
    for t in range(1, out.shape[0]):
        previous = out[t - 1]
        first = out[t]
        second = first + np.array([np.pi, 0.0, np.pi])
        second[..., 1] = np.pi - first[..., 1]
        candidates = np.stack([first, second])
        candidates = candidates - two_pi * np.round((candidates - previous) / two_pi)
        cost = np.abs(candidates - previous).sum(axis=-1)
        choice = np.argmin(cost, axis=0)
        out[t] = np.take_along_axis(candidates, choice[None, ..., None], axis=0)[0]
    return out


def _format_rows(values: np.ndarray) -> str:
    return "\n".join(" ".join(f"{v:.6f}" for v in row) for row in values) + "\n"


def write_bvh(
    motion: Motion,
    path: str | Path,
    units: str = "m",
    euler_order: str = "ZXY",
) -> None:
    """Write a motion as BVH (atomically).

    Layout: ``{`` on its own line; the root has ``OFFSET 0 0 0`` and 6 channels
    (``Xposition Yposition Zposition`` then the rotations), every other joint 3 rotation
    channels in ``euler_order`` (intrinsic, e.g. ``"ZXY"`` = ``Zrotation Xrotation
    Yrotation``) and its rest offset from the motion's skeleton; the skeleton's end sites
    become ``End Site`` blocks (a leaf joint without one gets a zero ``End Site``).  Euler
    angles are unwrapped over time (no 360 degree jumps).  ``Frame Time`` has 10 decimals.

    Args:
        motion: the motion (metres).
        path: output file.
        units: ``"m"`` or ``"cm"`` for the file's lengths.
        euler_order: intrinsic rotation order of every joint (three distinct axes).

    A per-camera file is the same call on ``flex2anim.motion.camera_view_motion(motion, view)``.
    """
    if units not in ("m", "cm"):
        raise ValueError(f"units must be 'm' or 'cm', got {units!r}")
    order = euler_order.upper()
    if len(order) != 3 or set(order) != set("XYZ"):
        raise ValueError(f"euler_order must be a permutation of 'XYZ', got {euler_order!r}")
    rotations = quat_to_matrix(motion.rotations)
    root_positions = motion.root_positions
    scale = 1.0 / UNIT_SCALES[units]
    angles = np.rad2deg(unwrap_euler(matrix_to_euler(rotations, order), order))

    skeleton = motion.skeleton
    children: dict[int, list[int]] = {}
    for j, p in enumerate(skeleton.parents):
        children.setdefault(p, []).append(j)
    ends: dict[int, list[np.ndarray]] = {}
    for p, offset in zip(skeleton.end_site_parents, skeleton.end_site_offsets):
        ends.setdefault(p, []).append(offset)
    rotation_channels = " ".join(f"{axis}rotation" for axis in order)
    lines = ["HIERARCHY"]

    def vector(v: np.ndarray) -> str:
        return " ".join(f"{x * scale:.6f}" for x in v)

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        if j == 0:
            lines.append(f"ROOT {skeleton.joint_names[0]}")
            lines.append("{")
            lines.append("\tOFFSET 0.000000 0.000000 0.000000")
            lines.append(f"\tCHANNELS 6 Xposition Yposition Zposition {rotation_channels}")
        else:
            lines.append(f"{pad}JOINT {skeleton.joint_names[j]}")
            lines.append(f"{pad}{{")
            lines.append(f"{pad}\tOFFSET {vector(skeleton.offsets[j])}")
            lines.append(f"{pad}\tCHANNELS 3 {rotation_channels}")
        for child in children.get(j, []):
            emit(child, depth + 1)
        sites = ends.get(j, [] if children.get(j) else [np.zeros(3)])
        for offset in sites:
            lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {vector(offset)}", f"{pad}\t}}"])
        lines.append(f"{pad}}}")

    emit(0, 0)
    lines += ["MOTION", f"Frames: {motion.num_frames}", f"Frame Time: {1.0 / motion.fps:.10f}"]
    values = np.concatenate([root_positions * scale, angles.reshape(motion.num_frames, -1)], axis=1)
    with atomic_write(path, "w") as handle:
        handle.write("\n".join(lines) + "\n")
        handle.write(_format_rows(values))
