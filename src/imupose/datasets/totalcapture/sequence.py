r"""One raw Total Capture sequence: files, frame alignment, ground truth and IMU directions.

Layout of the release as the TotalCapture-Toolbox organises it (file names matched
case-insensitively, since the release mixes ``acting1`` and ``Acting1``)::

    <root>/calibration.cal
    <root>/s1/acting1/gt_skel_gbl_pos.txt
                      s1_acting1_Xsens.sensors          (or acting1_Xsens_AuxFields.sensors)
                      s1_acting1_calib_imu_ref.txt
                      s1_acting1_calib_imu_bone.txt
                      acting1_BlenderZXY_YmZ.bvh        (bone offsets -> limb axes)
                      TC_S1_acting1_cam1.mp4 ... cam8.mp4

Frames of the Vicon, Xsens and video streams correspond by index (the toolbox reads frame
``i`` of each). Their counts often differ by a few frames; the toolbox silently keeps the
shortest. :func:`load_sequence` instead builds an :class:`AlignmentReport` and, by default,
raises :class:`MisalignedSequenceError` naming every stream's count; ``on_mismatch=
"truncate"`` keeps the common prefix and warns.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from imupose.errors import ImuposeError, InputFileError
from imupose.geometry.camera import Camera
from imupose.skeleton import TOTALCAPTURE16

from ..multiview_frames import (
    ImageRef,
    MultiViewFrame,
    project_ground_truth,
    toolbox_box,
    video_frame_count,
)
from .bones import (
    bone_orientations_world,
    direction_error_deg,
    limb_axes_from_bvh,
    limb_axes_from_vicon,
    limb_directions_world,
    limb_sensors,
)
from .names import ACTION_IDS
from .vicon import read_vicon_positions
from .xsens import read_imu_calibration, read_xsens_sensors

# Xsens orientations after the release's calibration agree with Vicon to a few degrees
# (Trumble et al.); a median beyond this means a wrong limb axis or formula.
AGREEMENT_WARN_DEG = 25.0


def imu_vicon_agreement_deg(limb_dirs: np.ndarray, joints_3d: np.ndarray) -> np.ndarray:
    """``(L,)`` median angle (degrees) between IMU limb directions ``(F, L, 3)`` and the
    Vicon limb directions of ``joints_3d`` ``(F, 16, 3)``; NaN readings are skipped."""
    pairs = TOTALCAPTURE16.imu_limb_indices
    vicon = joints_3d[:, pairs[:, 1]] - joints_3d[:, pairs[:, 0]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN limbs give NaN
        return np.nanmedian(direction_error_deg(limb_dirs, vicon), axis=0)


class MisalignedSequenceError(ImuposeError):
    """The streams of a sequence have different frame counts (see :class:`AlignmentReport`)."""

    def __init__(self, report: AlignmentReport) -> None:
        self.report = report
        super().__init__(report.message())


@dataclass
class AlignmentReport:
    """Frame counts of every stream of one sequence.

    Attributes:
        sequence: e.g. ``"s1/acting1"``.
        counts: stream name -> frame count (``"vicon"``, ``"xsens"``, ``"cam1"`` ...).
        problems: other defects (Xsens header count vs frames, non-consecutive indices).
    """

    sequence: str
    counts: dict[str, int]
    problems: list[str] = field(default_factory=list)

    @property
    def aligned(self) -> bool:
        return len(set(self.counts.values())) <= 1 and not self.problems

    @property
    def common_frames(self) -> int:
        return min(self.counts.values()) if self.counts else 0

    def message(self) -> str:
        counts = ", ".join(f"{k} {v}" for k, v in self.counts.items())
        text = f"{self.sequence}: frame counts differ ({counts})" if len(
            set(self.counts.values())) > 1 else f"{self.sequence}: frame counts {counts}"
        if self.problems:
            text += "; " + "; ".join(self.problems)
        return text


@dataclass
class SequencePaths:
    """The files of one sequence (``None`` where absent)."""

    directory: Path
    vicon: Path | None
    sensors: Path | None
    calib_ref: Path | None
    calib_bone: Path | None
    bvh: Path | None
    videos: dict[int, Path | None]


def _find(directory: Path | None, names: list[str]) -> Path | None:
    if directory is None or not directory.is_dir():
        return None
    by_lower = {p.name.lower(): p for p in directory.iterdir()}
    for n in names:
        if n.lower() in by_lower:
            return by_lower[n.lower()]
    return None


def _find_in(directories: list[Path | None], names: list[str]) -> Path | None:
    for d in directories:
        hit = _find(d, names)
        if hit is not None:
            return hit
    return None


def sequence_paths(root: str | Path, subject: int, action: str, subaction: int) -> SequencePaths:
    """Locate the files of ``s<subject>/<action><subaction>`` under the release ``root``.

    Two layouts are searched: the toolbox's (every file in ``s1/acting1/``) and the
    download's (``S1/imu/``, ``S1/gyro_mag/``, ``S1/vicon/acting1/``, ``S1/video/acting1/``,
    or the archives' ``s1_imu/``, ``s1_Gyro_Mag/``, ``s1_vicon/``, ``s1_video/``).
    """
    if action not in ACTION_IDS:
        raise ImuposeError(f"unknown Total Capture action {action!r}; expected {list(ACTION_IDS)}")
    seq = f"{action}{subaction}"
    root = Path(root)
    subj = _find(root, [f"s{subject}"])
    flat = _find(subj, [seq])
    directory = flat or (subj / seq if subj is not None else root / f"s{subject}" / seq)

    def sub(*names):  # S1/<name> or <root>/s1_<name>
        return [_find(subj, [n]) for n in names] + [_find(root, [f"s{subject}_{n}"])
                                                    for n in names]

    imu_dirs = [flat] + sub("imu")
    aux_dirs = [flat] + sub("gyro_mag", "imu")
    vicon_dirs = [flat] + [_find(d, [seq]) for d in sub("vicon")] + sub("vicon")
    video_dirs = [flat] + [_find(d, [seq]) for d in sub("video")] + sub("video")
    pre = f"s{subject}_{seq}"
    return SequencePaths(
        directory=directory,
        vicon=_find_in(vicon_dirs, ["gt_skel_gbl_pos.txt"]),
        sensors=_find_in(imu_dirs, [f"{pre}_Xsens.sensors", f"{seq}_Xsens.sensors"])
        or _find_in(aux_dirs, [f"{seq}_Xsens_AuxFields.sensors"]),
        calib_ref=_find_in(imu_dirs, [f"{pre}_calib_imu_ref.txt"]),
        calib_bone=_find_in(imu_dirs, [f"{pre}_calib_imu_bone.txt"]),
        bvh=_find_in(vicon_dirs + [_find(root, ["bvh"])], [f"{seq}_BlenderZXY_YmZ.bvh"]),
        videos={c: _find_in(video_dirs, [f"TC_S{subject}_{seq}_cam{c}.mp4"])
                for c in range(1, 9)},
    )


@dataclass
class TotalCaptureSequence:
    """A loaded sequence, frames aligned by index.

    Attributes:
        subject, action, subaction: e.g. ``1, "acting", 3``.
        joints_3d: ``(F, 16, 3)`` Vicon ground truth, world mm, ``totalcapture16`` order.
        limb_dirs: ``(F, 8, 3)`` IMU limb directions (world, unit, parent -> child) or None.
        q_bone_world: ``(F, 8, 4)`` bone -> world quaternions (wxyz) or None.
        videos: camera number (1-based) -> video path, for the cameras asked for.
        alignment: the frame counts found.
        imu_agreement_deg: ``(8,)`` median angle between the IMU and the Vicon limb
            directions per limb (a few degrees when the IMU conventions are right).
    """

    subject: int
    action: str
    subaction: int
    joints_3d: np.ndarray
    limb_dirs: np.ndarray | None
    q_bone_world: np.ndarray | None
    videos: dict[int, Path]
    alignment: AlignmentReport
    paths: SequencePaths
    imu_agreement_deg: np.ndarray | None = None  # (8,) median IMU vs Vicon angle per limb

    @property
    def num_frames(self) -> int:
        return int(self.joints_3d.shape[0])

    @property
    def name(self) -> str:
        return f"s{self.subject}/{self.action}{self.subaction}"

    def frames(
        self, rig: dict[int, Camera], cameras: tuple[int, ...] | None = None, step: int = 1,
        images_dir: str | Path | None = None,
    ) -> list[MultiViewFrame]:
        """Per-frame multi-view groups (video frames as images, toolbox boxes).

        Args:
            rig: camera number (1-based) -> :class:`Camera` (from ``calibration.cal``).
            cameras: the 1-based cameras to use (default: those loaded).
            step: keep every ``step``-th frame (the paper's code evaluates every 16th).
            images_dir: frames already extracted as the toolbox names them
                (:func:`toolbox_image_name`); default: decode the videos.
        """
        cameras = tuple(cameras or sorted(self.videos))
        for c in cameras:
            if c not in rig:
                raise InputFileError("calibration.cal", f"camera {c}",
                                     f"a calibration for each of cameras {cameras}",
                                     f"cameras {sorted(rig)}")
            if c not in self.videos:
                raise ImuposeError(f"{self.name}: camera {c} was not loaded")
        out = []
        root = self.joints_3d[:, TOTALCAPTURE16.root]
        for f in range(0, self.num_frames, step):
            uv, vis, centers, scales = [], [], [], []
            for c in cameras:
                p, v = project_ground_truth(self.joints_3d[f], rig[c])
                center, scale, _ = toolbox_box(root[f], rig[c], distorted=True)
                uv.append(p)
                vis.append(v)
                centers.append(center)
                scales.append(scale)
            out.append(MultiViewFrame(
                skeleton=TOTALCAPTURE16, subject=self.subject, action=ACTION_IDS[self.action],
                subaction=self.subaction, frame=f,
                images=[ImageRef(str(self.videos[c]), frame=f) if images_dir is None else
                        ImageRef(str(Path(images_dir) / toolbox_image_name(
                            self.subject, self.action, self.subaction, c, f)))
                        for c in cameras],
                cameras=[rig[c] for c in cameras], center=np.stack(centers),
                scale=np.stack(scales), joints_2d=np.stack(uv), visibility=np.stack(vis),
                joints_3d=self.joints_3d[f],
                limb_dirs=None if self.limb_dirs is None else self.limb_dirs[f],
                camera_ids=tuple(c - 1 for c in cameras),
            ))
        return out


def toolbox_image_name(subject: int, action: str, subaction: int, camera: int, frame: int) -> str:
    """The toolbox's extracted-frame path, e.g. ``s_01_act_03_subact_01_ca_01/000000.jpg``
    (camera 1-based, frame 0-based, action as its toolbox id)."""
    return (f"s_{subject:02d}_act_{ACTION_IDS[action]:02d}_subact_{subaction:02d}"
            f"_ca_{camera:02d}/{frame:06d}.jpg")


def load_rig(root_or_file: str | Path, cameras: tuple[int, ...] | None = None) -> dict[int, Camera]:
    """Cameras of ``calibration.cal`` keyed by 1-based camera number.

    Args:
        root_or_file: the release root (holding ``calibration.cal``) or the file itself.
        cameras: the camera numbers required; a missing one is an error naming the file.
    """
    from imupose.formats.calibration.totalcapture import read_totalcapture_cal

    path = Path(root_or_file)
    if path.is_dir():
        path = _find(path, ["calibration.cal"]) or path / "calibration.cal"
    if not path.is_file():
        raise InputFileError(path, "file", "the Total Capture calibration.cal", "not found")
    rig = {c + 1: cam for c, cam in enumerate(read_totalcapture_cal(path))}
    for c in cameras or ():
        if c not in rig:
            raise InputFileError(path, f"camera {c}", f"a calibration block for each of "
                                 f"cameras {tuple(cameras)}", f"{len(rig)} cameras")
    return rig


def load_sequence(
    root: str | Path,
    subject: int,
    action: str,
    subaction: int,
    cameras: tuple[int, ...] = (1, 3, 5, 7),
    on_mismatch: str = "error",
    imu: bool = True,
    limb_axes: str | np.ndarray = "bvh",
    agreement_warn_deg: float = AGREEMENT_WARN_DEG,
) -> TotalCaptureSequence:
    """Read one raw sequence: Vicon, Xsens (+ calibrations, BVH axes) and video counts.

    Args:
        root: the release root. cameras: 1-based camera numbers whose videos are counted.
        on_mismatch: ``"error"`` (raise :class:`MisalignedSequenceError`) or ``"truncate"``
            (keep the common frames, warn) when the streams' frame counts differ.
        imu: read the Xsens files and compute limb directions.
        limb_axes: the bone-frame limb axes: ``"bvh"`` (the toolbox's: child offsets in the
            sequence's BVH), ``"vicon"`` (fitted to this sequence's Vicon positions, see
            :func:`limb_axes_from_vicon`: uses ground truth) or an ``(8, 3)`` array (e.g.
            fitted on training sequences).
        agreement_warn_deg: warn when a limb's median angle between the IMU and the Vicon
            directions exceeds this (a wrong axis convention shows up as tens of degrees).
    """
    if on_mismatch not in ("error", "truncate"):
        raise ImuposeError(f"on_mismatch: expected 'error' or 'truncate', got {on_mismatch!r}")
    paths = sequence_paths(root, subject, action, subaction)
    name = f"s{subject}/{action}{subaction}"

    def need(p: Path | None, what: str) -> Path:
        if p is None:
            raise InputFileError(root, what, f"the file under s{subject}/{action}{subaction}/ "
                                 f"(toolbox layout) or S{subject}/imu, gyro_mag, vicon/"
                                 f"{action}{subaction}, video/{action}{subaction}", "not found")
        return p

    vicon = read_vicon_positions(need(paths.vicon, "gt_skel_gbl_pos.txt"))
    counts: dict[str, int] = {"vicon": vicon.num_frames}
    problems: list[str] = []
    limb_dirs = q_world = agreement = None
    if imu:
        rec = read_xsens_sensors(need(paths.sensors, f"s{subject}_{action}{subaction}"
                                                     "_Xsens.sensors"))
        counts["xsens"] = rec.num_frames
        steps = np.diff(rec.frame_index)
        if steps.size and not np.all(steps == 1):
            bad = int(np.flatnonzero(steps != 1)[0])
            problems.append(f"xsens frame index jumps from {rec.frame_index[bad]} to "
                            f"{rec.frame_index[bad + 1]}")
        ref = read_imu_calibration(need(paths.calib_ref, "*_calib_imu_ref.txt"))
        bone = read_imu_calibration(need(paths.calib_bone, "*_calib_imu_bone.txt"))
        sensors = limb_sensors(TOTALCAPTURE16)
        q_world = bone_orientations_world(rec, ref, bone, sensors)  # (F, 8, 4)
        n = min(len(q_world), vicon.num_frames)
        if isinstance(limb_axes, str) and limb_axes == "bvh":
            axes = limb_axes_from_bvh(need(paths.bvh, f"{action}{subaction}"
                                                      "_BlenderZXY_YmZ.bvh"), sensors)
        elif isinstance(limb_axes, str) and limb_axes == "vicon":
            axes = limb_axes_from_vicon(q_world[:n], vicon.to_skeleton()[:n])
        elif isinstance(limb_axes, str):
            raise ImuposeError(f"limb_axes: expected 'bvh', 'vicon' or an (8, 3) array, "
                               f"got {limb_axes!r}")
        else:
            axes = np.asarray(limb_axes, dtype=np.float64)
            if axes.shape != (len(sensors), 3):
                raise ImuposeError(f"limb_axes: expected shape ({len(sensors)}, 3), "
                                   f"got {axes.shape}")
        limb_dirs = limb_directions_world(q_world, axes)
        agreement = imu_vicon_agreement_deg(limb_dirs[:n], vicon.to_skeleton()[:n])
        bad = [f"{'->'.join(TOTALCAPTURE16.imu_limbs[k])} {agreement[k]:.0f} deg"
               for k in np.flatnonzero(agreement > agreement_warn_deg)]
        if bad:
            warnings.warn(f"{name}: IMU limb directions disagree with Vicon ({', '.join(bad)}"
                          f" median); check the limb axes (limb_axes='vicon' fits them)",
                          stacklevel=2)
    videos: dict[int, Path] = {}
    for c in cameras:
        video = need(paths.videos.get(c), f"TC_S{subject}_{action}{subaction}_cam{c}.mp4")
        videos[c] = video
        counts[f"cam{c}"] = video_frame_count(video)
    report = AlignmentReport(name, counts, problems)
    if not report.aligned:
        if on_mismatch == "error":
            raise MisalignedSequenceError(report)
        warnings.warn(f"{report.message()}; keeping the first {report.common_frames} frames",
                      stacklevel=2)
    n = report.common_frames
    return TotalCaptureSequence(
        subject=subject, action=action, subaction=subaction,
        joints_3d=vicon.to_skeleton()[:n],
        limb_dirs=None if limb_dirs is None else limb_dirs[:n],
        q_bone_world=None if q_world is None else q_world[:n],
        videos=videos, alignment=report, paths=paths, imu_agreement_deg=agreement,
    )


def check_alignment(
    root: str | Path, sequences: list[tuple[int, str, int]], cameras: tuple[int, ...] = (1, 3, 5, 7)
) -> list[AlignmentReport]:
    """Alignment reports of many sequences (``(subject, action, subaction)`` triples)."""
    reports = []
    for s, a, i in sequences:
        try:
            seq = load_sequence(root, s, a, i, cameras, on_mismatch="error")
            reports.append(seq.alignment)
        except MisalignedSequenceError as e:
            reports.append(e.report)
    return reports
