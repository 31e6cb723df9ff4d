r"""BVH motion capture: reader, forward kinematics and joint maps to imupose skeletons.

Conventions (BVH, as written by MotionBuilder, iClone and the CMU conversions)::

    local_j(f)  = [ R_j(f)  p_j(f) ]      R_j = R_c1(a1) @ R_c2(a2) @ R_c3(a3)
                  [   0       1    ]      for the rotation channels c1 c2 c3 in file order
    global_j(f) = global_parent(j)(f) @ local_j(f)
    position_j  = translation part of global_j,   rotation_j = rotation part (bvh frame)

``p_j`` is the joint's ``OFFSET``; a joint with position channels (the root) has those
axes *replaced* by the channel values (as D. Holden's widely used loader reads them; the
shipped clips have a zero root offset, so replacing and adding agree there). Angles in the file are
degrees. ``R_X(a)`` is the right-handed rotation by ``a`` about the parent's X axis.
Lengths are multiplied by the caller's ``scale`` (e.g. 10 for centimetre files -> mm).
End Sites become joints named ``<parent>_End`` without channels.

Joint maps (:data:`JOINT_MAPS`) turn the BVH joints into a :class:`~imupose.skeleton.Skeleton`
preset's joints; :func:`detect_rig` picks the map from the joint names.
"""

from __future__ import annotations

import gzip
import lzma
from dataclasses import dataclass, field
from os import PathLike

import numpy as np

from imupose.errors import ImuposeError, InputFileError

_ROT_AXES = {"xrotation": 0, "yrotation": 1, "zrotation": 2}
_POS_AXES = {"xposition": 0, "yposition": 1, "zposition": 2}


@dataclass
class BvhClip:
    """A parsed BVH file.

    Attributes:
        path: the file it came from.
        joint_names: ``n`` names; End Sites are ``<parent>_End``.
        parents: ``(n,)`` parent index, ``-1`` for the root; parents precede children.
        offsets: ``(n, 3)`` joint offsets in the parent frame, already scaled.
        channels: per joint, its channel names (lower case, file order).
        channel_index: per joint, the column of its first channel in ``motion``.
        motion: ``(F, C)`` raw channel values (degrees; positions already scaled).
        frame_time: seconds per frame.
        scale: the factor that was applied to offsets and positions.
    """

    path: str
    joint_names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    channel_index: np.ndarray
    motion: np.ndarray
    frame_time: float
    scale: float = 1.0
    _index: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self._index = {n: i for i, n in enumerate(self.joint_names)}

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time if self.frame_time > 0 else float("nan")

    def index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise ImuposeError(f"{self.path}: BVH has no joint {name!r}") from None

    def drop_frames(self, start: int = 0, stop: int | None = None, step: int = 1) -> BvhClip:
        """A copy keeping ``motion[start:stop:step]`` (e.g. ``start=1`` drops a T-pose)."""
        return BvhClip(
            self.path, self.joint_names, self.parents, self.offsets, self.channels,
            self.channel_index, self.motion[start:stop:step].copy(), self.frame_time * step,
            self.scale,
        )

    def rescaled(self, factor: float) -> BvhClip:
        """A copy with offsets and position channels multiplied by ``factor``."""
        motion = self.motion.copy()
        for j, ch in enumerate(self.channels):
            for k, c in enumerate(ch):
                if c in _POS_AXES:
                    motion[:, self.channel_index[j] + k] *= factor
        return BvhClip(
            self.path, self.joint_names, self.parents, self.offsets * factor, self.channels,
            self.channel_index, motion, self.frame_time, self.scale * factor,
        )

    def forward_kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions and rotations of every joint in every frame (bvh world frame).

        Returns:
            ``positions`` ``(F, n, 3)`` (file units x ``scale``) and ``rotations``
            ``(F, n, 3, 3)`` global joint rotations (joint frame -> bvh world).
        """
        F, n = self.num_frames, len(self.joint_names)
        pos = np.empty((F, n, 3))
        rot = np.empty((F, n, 3, 3))
        for j in range(n):
            local_rot, local_pos = self._local_transform(j)  # (F, 3, 3), (F, 3)
            p = self.parents[j]
            if p < 0:
                rot[:, j], pos[:, j] = local_rot, local_pos
            else:
                rot[:, j] = rot[:, p] @ local_rot
                pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", rot[:, p], local_pos)
        return pos, rot

    def _local_transform(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        F = self.num_frames
        local_pos = np.broadcast_to(self.offsets[j], (F, 3)).copy()
        local_rot = np.broadcast_to(np.eye(3), (F, 3, 3)).copy()
        c0 = int(self.channel_index[j])
        for k, ch in enumerate(self.channels[j]):
            values = self.motion[:, c0 + k]
            if ch in _POS_AXES:
                local_pos[:, _POS_AXES[ch]] = values
            else:
                local_rot = local_rot @ axis_rotation(_ROT_AXES[ch], np.deg2rad(values))
        return local_rot, local_pos


def axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` right-handed rotation by ``angle`` ``(...)`` radians about X/Y/Z (0/1/2)."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(c), np.zeros_like(c)
    if axis == 0:
        rows = ((one, zero, zero), (zero, c, -s), (zero, s, c))
    elif axis == 1:
        rows = ((c, zero, s), (zero, one, zero), (-s, zero, c))
    else:
        rows = ((c, -s, zero), (s, c, zero), (zero, zero, one))
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


# --------------------------------------------------------------------------- reader


class _Tokens:
    """Whitespace tokens of the hierarchy with their 1-based line numbers."""

    def __init__(self, path: str, lines: list[str]) -> None:
        self.path = path
        self.items: list[tuple[str, int]] = []
        self.motion_line: int | None = None
        for i, line in enumerate(lines, start=1):
            words = line.split()
            if words and words[0].upper() == "MOTION":
                self.motion_line = i
                break
            self.items.extend((w, i) for w in words)
        self.pos = 0

    @property
    def line(self) -> int:
        if self.pos < len(self.items):
            return self.items[self.pos][1]
        return self.items[-1][1] if self.items else 1

    def fail(self, expected: str, got: object | None = None) -> InputFileError:
        return InputFileError(self.path, f"line {self.line}", expected, got)

    def next(self, expected: str) -> str:
        if self.pos >= len(self.items):
            raise InputFileError(
                self.path, f"line {self.line}", f"{expected} (hierarchy ended early)"
            )
        tok = self.items[self.pos][0]
        self.pos += 1
        return tok

    def expect(self, word: str) -> None:
        tok = self.next(repr(word))
        if tok.upper() != word.upper():
            self.pos -= 1
            raise self.fail(repr(word), repr(tok))

    def number(self, what: str) -> float:
        tok = self.next(what)
        try:
            return float(tok)
        except ValueError:
            self.pos -= 1
            raise self.fail(what, repr(tok)) from None


# A clip's text is decompressed into memory: refuse more than this (a CMU clip is < 4 MB;
# a hostile .xz of a few kB could otherwise expand to gigabytes).
MAX_BVH_BYTES = 256 * 1024 * 1024


def read_clip_text(path: str | PathLike, max_bytes: int = MAX_BVH_BYTES) -> str:
    """The text of a ``.bvh`` file, or of a ``.bvh.xz`` / ``.bvh.gz`` one (decompressed by
    the standard library's ``lzma`` / ``gzip``, chosen by the file name)."""
    path = str(path)
    name = path.lower()
    opener, form = ((lzma.open, "xz-compressed ") if name.endswith(".xz")
                    else (gzip.open, "gzip-compressed ") if name.endswith(".gz")
                    else (open, ""))
    try:
        with opener(path, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as e:  # includes gzip.BadGzipFile
        raise InputFileError(path, "file", f"a readable {form}BVH file",
                             e.strerror or str(e)) from None
    except (lzma.LZMAError, EOFError) as e:
        raise InputFileError(path, "file", f"a readable {form}BVH file", str(e)) from None
    if len(data) > max_bytes:
        raise InputFileError(path, "file", f"a BVH text of at most {max_bytes} bytes",
                             "more")
    return data.decode("utf-8", errors="replace")


def read_bvh(path: str | PathLike, scale: float = 1.0) -> BvhClip:
    """Read a BVH file (``.bvh``, or ``.bvh.xz`` / ``.bvh.gz`` read directly).

    Args:
        path: the ``.bvh`` (``.bvh.xz``, ``.bvh.gz``) file.
        scale: factor applied to offsets and position channels (10 for cm -> mm).
    Raises:
        InputFileError: naming the file and line of the first malformed item.
    """
    path = str(path)
    lines = read_clip_text(path).splitlines()
    tok = _Tokens(path, lines)
    tok.expect("HIERARCHY")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []

    def parse_joint(parent: int, end_site: bool) -> None:
        j = len(names)
        if end_site:
            tok.expect("Site")
            names.append(f"{names[parent]}_End")
        else:
            name = tok.next("a joint name")
            if name == "{":
                tok.pos -= 1
                raise tok.fail("a joint name", "'{'")
            names.append(name)
        parents.append(parent)
        offsets.append([0.0, 0.0, 0.0])
        channels.append(())
        tok.expect("{")
        tok.expect("OFFSET")
        offsets[j] = [tok.number("an OFFSET number") for _ in range(3)]
        if not end_site:
            tok.expect("CHANNELS")
            count_tok = tok.next("a channel count")
            if not count_tok.isdigit():
                tok.pos -= 1
                raise tok.fail("a channel count (integer)", repr(count_tok))
            count = int(count_tok)
            chans = []
            for _ in range(count):
                ch = tok.next(f"{count} channel names")
                if ch.lower() not in _ROT_AXES and ch.lower() not in _POS_AXES:
                    tok.pos -= 1
                    raise tok.fail(
                        f"{count} channel names (X/Y/Z position/rotation)", repr(ch)
                    )
                chans.append(ch.lower())
            channels[j] = tuple(chans)
        while True:
            word = tok.next("'JOINT', 'End Site' or '}'")
            up = word.upper()
            if up == "}":
                return
            if end_site:
                tok.pos -= 1
                raise tok.fail("'}' closing the End Site", repr(word))
            if up == "JOINT":
                parse_joint(j, False)
            elif up == "END":
                parse_joint(j, True)
            else:
                tok.pos -= 1
                raise tok.fail("'JOINT', 'End Site' or '}'", repr(word))

    tok.expect("ROOT")
    parse_joint(-1, False)
    if tok.pos < len(tok.items):
        raise tok.fail("'MOTION' after the root joint's closing '}'", repr(tok.items[tok.pos][0]))
    if tok.motion_line is None:
        raise InputFileError(path, f"line {len(lines)}", "a MOTION section")

    channel_index = np.zeros(len(names), dtype=np.int64)
    total = 0
    for j, ch in enumerate(channels):
        channel_index[j] = total
        total += len(ch)
    motion, frame_time = _read_motion(path, lines, tok.motion_line, total)

    clip = BvhClip(
        path=path, joint_names=tuple(names), parents=np.asarray(parents, dtype=np.int64),
        offsets=np.asarray(offsets, dtype=np.float64), channels=tuple(channels),
        channel_index=channel_index, motion=motion, frame_time=frame_time, scale=1.0,
    )
    return clip if scale == 1.0 else clip.rescaled(scale)


def _read_motion(
    path: str, lines: list[str], motion_line: int, n_channels: int
) -> tuple[np.ndarray, float]:
    i = motion_line  # index of the line after MOTION (0-based == 1-based line of MOTION)
    header: dict[str, str] = {}
    for key in ("frames:", "frame time:"):
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            raise InputFileError(path, f"line {i}", f"'{key.title()} ...' after MOTION")
        line = lines[i]
        if not line.strip().lower().startswith(key):
            raise InputFileError(path, f"line {i + 1}", f"'{key.title()} <number>'", repr(line))
        header[key] = line.strip()[len(key):].strip()
        i += 1
    try:
        n_frames = int(header["frames:"])
        if n_frames < 0:
            raise ValueError
    except ValueError:
        raise InputFileError(
            path, f"line {motion_line + 1}", "a non-negative integer frame count",
            repr(header["frames:"]),
        ) from None
    try:
        frame_time = float(header["frame time:"])
    except ValueError:
        raise InputFileError(
            path, f"line {motion_line + 2}", "a frame time in seconds", repr(header["frame time:"])
        ) from None
    data_lines = [(k + 1, lines[k]) for k in range(i, len(lines)) if lines[k].strip()]
    if len(data_lines) != n_frames:
        where = data_lines[-1][0] if data_lines else i
        raise InputFileError(
            path, f"line {where}", f"{n_frames} motion lines (Frames:)", len(data_lines)
        )
    motion = np.empty((n_frames, n_channels), dtype=np.float64)
    for f, (lineno, line) in enumerate(data_lines):
        words = line.split()
        if len(words) != n_channels:
            raise InputFileError(
                path, f"line {lineno}", f"{n_channels} values (one per channel)", len(words)
            )
        try:
            motion[f] = np.array(words, dtype=np.float64)
        except ValueError:
            bad = next(w for w in words if not _is_float(w))
            raise InputFileError(
                path, f"line {lineno}", "numeric channel values", repr(bad)
            ) from None
        if not np.all(np.isfinite(motion[f])):
            raise InputFileError(path, f"line {lineno}", "finite channel values", "nan/inf")
    return motion, frame_time


def _is_float(word: str) -> bool:
    try:
        float(word)
        return True
    except ValueError:
        return False


# --------------------------------------------------------------------------- joint maps


@dataclass(frozen=True)
class JointSource:
    """How one skeleton joint is read off the BVH joints.

    ``position = sum_i w_i position(joints[i]) + R_global(joints[0]) @ local_offset`` with
    ``w`` = ``weights`` (equal weights if empty, summing to 1); ``local_offset`` is in file
    units (it is scaled with the clip).
    """

    joints: tuple[str, ...]
    weights: tuple[float, ...] = ()
    local_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class JointMap:
    """A BVH rig's joints -> a skeleton preset (``skeleton``) and its bone frames.

    Attributes:
        name: rig name (``"cc_base"``, ``"cmu_asf"``).
        skeleton: preset name the map produces.
        sources: one :class:`JointSource` per skeleton joint, in the preset's order.
        bone_joints: for each IMU limb ``(parent, child)`` of the preset, the BVH joint whose
            global rotation the limb's bone follows (the sensor is mounted on it).
        up_axis: the BVH world's up axis (0, 1, 2 for X, Y, Z).
        unit_mm: millimetres per file unit (10 for centimetre files).
        drop_first_frame: whether frame 0 is a T-pose to drop.
    """

    name: str
    skeleton: str
    sources: dict[str, JointSource]
    bone_joints: dict[tuple[str, str], str]
    up_axis: int = 1
    unit_mm: float = 10.0
    drop_first_frame: bool = False


def _s(*names: str, weights=(), offset=(0.0, 0.0, 0.0)) -> JointSource:
    return JointSource(tuple(names), tuple(weights), tuple(float(v) for v in offset))


# iClone CC_Base rig (the shared CMU conversions). Choices:
#  - root = midpoint of the two thigh heads (hip centre, like Human3.6M's pelvis), not
#    CC_Base_Hip, which sits ~10 cm above it; hips = thigh heads, knees = calf heads,
#    ankles = foot joints, shoulders = upper-arm heads (not the clavicles), elbows =
#    forearm heads, wrists = hand joints.
#  - belly = CC_Base_Spine01 (lower thoracic spine), neck = CC_Base_NeckTwist01 (neck
#    base between the shoulders, Total Capture's "Neck"), head = head centre: halfway
#    between CC_Base_Head (the skull base, ~8 cm below and behind the eyes) and the
#    midpoint of the eyes; both move rigidly with the head bone.
_CC = "CC_Base_"
CC_BASE_MAP = JointMap(
    name="cc_base",
    skeleton="totalcapture16",
    sources={
        "root": _s(_CC + "L_Thigh", _CC + "R_Thigh"),
        "rhip": _s(_CC + "R_Thigh"),
        "rknee": _s(_CC + "R_Calf"),
        "rankle": _s(_CC + "R_Foot"),
        "lhip": _s(_CC + "L_Thigh"),
        "lknee": _s(_CC + "L_Calf"),
        "lankle": _s(_CC + "L_Foot"),
        "belly": _s(_CC + "Spine01"),
        "neck": _s(_CC + "NeckTwist01"),
        "head": _s(_CC + "Head", _CC + "L_Eye", _CC + "R_Eye", weights=(0.5, 0.25, 0.25)),
        "lshoulder": _s(_CC + "L_Upperarm"),
        "lelbow": _s(_CC + "L_Forearm"),
        "lwrist": _s(_CC + "L_Hand"),
        "rshoulder": _s(_CC + "R_Upperarm"),
        "relbow": _s(_CC + "R_Forearm"),
        "rwrist": _s(_CC + "R_Hand"),
    },
    bone_joints={
        ("rhip", "rknee"): _CC + "R_Thigh", ("rknee", "rankle"): _CC + "R_Calf",
        ("lhip", "lknee"): _CC + "L_Thigh", ("lknee", "lankle"): _CC + "L_Calf",
        ("lshoulder", "lelbow"): _CC + "L_Upperarm", ("lelbow", "lwrist"): _CC + "L_Forearm",
        ("rshoulder", "relbow"): _CC + "R_Upperarm", ("relbow", "rwrist"): _CC + "R_Forearm",
    },
    up_axis=1,
    unit_mm=10.0,
    drop_first_frame=True,
)

# The original CMU ASF skeleton as BVH (amc2bvh and similar): one JOINT per ASF bone,
# placed at the bone's *start*, so "lfemur" is the hip, "ltibia" the knee, "lfoot" the
# ankle, "lhumerus" the shoulder, "lradius" the elbow, "lwrist" the wrist.
#  - root = "root" joint (the ASF root sits at the pelvis centre, where both hipjoints
#    start); belly = "upperback" (mid spine), neck = "lowerneck" (base of the neck, the end
#    of "thorax"), head = "head" end site (the head bone runs from the skull base to the
#    top of the head; its midpoint is the head centre, consistent with the CC_Base map).
CMU_ASF_MAP = JointMap(
    name="cmu_asf",
    skeleton="totalcapture16",
    sources={
        "root": _s("lhipjoint", "rhipjoint"),
        "rhip": _s("rfemur"),
        "rknee": _s("rtibia"),
        "rankle": _s("rfoot"),
        "lhip": _s("lfemur"),
        "lknee": _s("ltibia"),
        "lankle": _s("lfoot"),
        "belly": _s("upperback"),
        "neck": _s("lowerneck"),
        "head": _s("head", "head_End"),
        "lshoulder": _s("lhumerus"),
        "lelbow": _s("lradius"),
        "lwrist": _s("lwrist"),
        "rshoulder": _s("rhumerus"),
        "relbow": _s("rradius"),
        "rwrist": _s("rwrist"),
    },
    bone_joints={
        ("rhip", "rknee"): "rfemur", ("rknee", "rankle"): "rtibia",
        ("lhip", "lknee"): "lfemur", ("lknee", "lankle"): "ltibia",
        ("lshoulder", "lelbow"): "lhumerus", ("lelbow", "lwrist"): "lradius",
        ("rshoulder", "relbow"): "rhumerus", ("relbow", "rwrist"): "rradius",
    },
    up_axis=1,
    unit_mm=10.0,  # converters differ (cm, inches, ASF units): callers pass ``scale``
    drop_first_frame=False,
)

JOINT_MAPS: dict[str, JointMap] = {m.name: m for m in (CC_BASE_MAP, CMU_ASF_MAP)}


def detect_rig(clip: BvhClip) -> JointMap:
    """The joint map whose joints ``clip`` has (CC_Base or CMU ASF naming)."""
    names = set(clip.joint_names)
    for m in JOINT_MAPS.values():
        needed = {n for s in m.sources.values() for n in s.joints}
        needed |= set(m.bone_joints.values())
        if needed <= names:
            return m
    raise InputFileError(
        clip.path, "HIERARCHY", f"joint names of a known rig ({', '.join(JOINT_MAPS)})",
        ", ".join(clip.joint_names[:6]) + " ...",
    )


@dataclass
class SkeletonMotion:
    """BVH motion mapped onto a skeleton preset (still in the BVH world frame).

    Attributes:
        joints: ``(F, J, 3)`` skeleton joint positions, mm.
        bone_rotations: ``(F, L, 3, 3)`` global rotation of the bone carrying each IMU limb
            (bone frame -> BVH world), in the skeleton's ``imu_limbs`` order.
        skeleton: preset name. rig: joint map name. up_axis: the BVH world's up axis.
        frame_time: seconds per frame. path: source file.
    """

    joints: np.ndarray
    bone_rotations: np.ndarray
    skeleton: str
    rig: str
    up_axis: int
    frame_time: float
    path: str


def clip_to_skeleton(clip: BvhClip, joint_map: JointMap | None = None) -> SkeletonMotion:
    """Forward kinematics of ``clip`` and the map's skeleton joints and IMU bone frames."""
    from imupose.skeleton import get_skeleton

    joint_map = joint_map or detect_rig(clip)
    skeleton = get_skeleton(joint_map.skeleton)
    pos, rot = clip.forward_kinematics()  # (F, n, 3), (F, n, 3, 3)
    joints = np.empty((clip.num_frames, skeleton.num_joints, 3))
    for j, name in enumerate(skeleton.joint_names):
        src = joint_map.sources[name]
        idx = [clip.index(n) for n in src.joints]
        w = np.asarray(src.weights or [1.0] * len(idx), dtype=np.float64)
        p = np.einsum("fka,k->fa", pos[:, idx], w / w.sum())
        if any(src.local_offset):
            p = p + rot[:, idx[0]] @ (np.asarray(src.local_offset) * clip.scale)
        joints[:, j] = p
    bones = np.stack(
        [rot[:, clip.index(joint_map.bone_joints[tuple(limb)])] for limb in skeleton.imu_limbs],
        axis=1,
    )  # (F, L, 3, 3)
    return SkeletonMotion(
        joints=joints, bone_rotations=bones, skeleton=skeleton.name, rig=joint_map.name,
        up_axis=joint_map.up_axis, frame_time=clip.frame_time, path=clip.path,
    )


def load_motion(
    path: str | PathLike, joint_map: JointMap | str | None = None, scale: float | None = None
) -> SkeletonMotion:
    """Read a BVH clip, detect its rig, drop a leading T-pose if the rig has one, map it.

    Args:
        path: the ``.bvh`` file.
        joint_map: a :class:`JointMap` or its name; detected from the joint names if None.
        scale: millimetres per file unit; the map's ``unit_mm`` if None.
    """
    if isinstance(joint_map, str):
        if joint_map not in JOINT_MAPS:
            raise ImuposeError(f"unknown BVH rig {joint_map!r}; expected one of {list(JOINT_MAPS)}")
        joint_map = JOINT_MAPS[joint_map]
    clip = read_bvh(path, scale=1.0)
    joint_map = joint_map or detect_rig(clip)
    clip = clip.rescaled(joint_map.unit_mm if scale is None else scale)
    if joint_map.drop_first_frame:
        clip = clip.drop_frames(1)
    if clip.num_frames == 0:
        raise InputFileError(path, "MOTION", "at least one frame of motion", 0)
    return clip_to_skeleton(clip, joint_map)
