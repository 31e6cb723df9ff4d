r"""The overlay video: the reprojected 3D skeleton drawn in every view, views tiled.

Each view's frame is scaled to ``height`` pixels and the views are tiled left to right
(``columns`` per row). Limbs are coloured by side -- the subject's left blue, right red,
the trunk and head green -- and the 2D detections the 3D pose came from are small yellow
dots, so the distance between a dot and its limb end is the reprojection error.
"""

from __future__ import annotations

import math
import os

import numpy as np
from tqdm.auto import tqdm

from imupose.errors import ImuposeError
from imupose.geometry.camera import Camera
from imupose.io_safety import atomic_path
from imupose.skeleton import Skeleton
from imupose.video.io import read_frames

LEFT_BGR = (255, 128, 0)
RIGHT_BGR = (0, 0, 255)
CENTRE_BGR = (0, 200, 0)
DETECTION_BGR = (0, 255, 255)


def limb_colour(skeleton: Skeleton, child: int) -> tuple[int, int, int]:
    name = skeleton.joint_names[child]
    if skeleton.is_left(child):
        return LEFT_BGR
    if name.startswith("r"):
        return RIGHT_BGR
    return CENTRE_BGR


def draw_skeleton(image: np.ndarray, joints: np.ndarray, skeleton: Skeleton,
                  thickness: int = 3, detections: np.ndarray | None = None) -> np.ndarray:
    """Draw limbs between ``joints`` ``(J, 2)`` image px (NaN skipped) on ``image`` (BGR,
    in place) and, if given, ``detections`` ``(J, 2)`` as dots. Returns ``image``."""
    import cv2

    r = max(2, thickness)
    for parent, child in skeleton.limbs:
        a, b = joints[parent], joints[child]
        if np.isfinite(a).all() and np.isfinite(b).all():
            cv2.line(image, tuple(int(round(v)) for v in a), tuple(int(round(v)) for v in b),
                     limb_colour(skeleton, child), thickness, cv2.LINE_AA)
    for p in joints:
        if np.isfinite(p).all():
            cv2.circle(image, tuple(int(round(v)) for v in p), r, (255, 255, 255), -1,
                       cv2.LINE_AA)
    if detections is not None:
        for p in detections:
            if np.isfinite(p).all():
                cv2.circle(image, tuple(int(round(v)) for v in p), max(2, r - 1),
                           DETECTION_BGR, -1, cv2.LINE_AA)
    return image


def tile(images: list[np.ndarray], height: int, columns: int | None = None) -> np.ndarray:
    """Scale every BGR image to ``height`` rows and tile them (``columns`` per row)."""
    import cv2

    scaled = [cv2.resize(im, (max(1, round(im.shape[1] * height / im.shape[0])), height),
                         interpolation=cv2.INTER_AREA) for im in images]
    columns = columns or len(scaled)
    width = max(s.shape[1] for s in scaled)
    rows = math.ceil(len(scaled) / columns)
    canvas = np.zeros((rows * height, columns * width, 3), dtype=np.uint8)
    for i, s in enumerate(scaled):
        r, c = divmod(i, columns)
        canvas[r * height:(r + 1) * height, c * width:c * width + s.shape[1]] = s
    return canvas


def overlay_frame(frames: list[np.ndarray], pose: np.ndarray, cameras: list[Camera],
                  skeleton: Skeleton, height: int, detections: np.ndarray | None = None,
                  labels: list[str] | None = None, columns: int | None = None) -> np.ndarray:
    """One tiled overlay image for the views' ``frames`` and the 3D ``pose`` ``(J, 3)``.

    ``detections``: ``(V, J, 2)`` image px (NaN = not shown).
    """
    import cv2

    drawn = []
    for v, (frame, cam) in enumerate(zip(frames, cameras)):
        uv = cam.project(pose[None])[0]  # (J, 2)
        thick = max(2, round(3 * frame.shape[0] / max(height, 1) / 2))
        im = draw_skeleton(frame.copy(), uv, skeleton, thick,
                           None if detections is None else detections[v])
        if labels:
            cv2.putText(im, labels[v], (20, 60), cv2.FONT_HERSHEY_SIMPLEX, 1.6,
                        (255, 255, 255), 3, cv2.LINE_AA)
        drawn.append(im)
    return tile(drawn, height, columns)


class OverlayWriter:
    """The overlay ``.mp4`` (``mp4v``) written instant by instant, as the poses come.

    The videos are decoded again, in step with :meth:`add`; the file is atomic like every
    output (:mod:`imupose.io_safety`): it goes to a temporary file with the same
    extension, which replaces ``path`` at :meth:`commit` (:meth:`abort`, or an instant
    that no video can supply before the first frame, leaves ``path`` as it was).

    Args:
        videos: one path per view. first_frames: ``(V,)`` the frame number of each view
            at the first instant (instants are consecutive frames). count: instants.
    """

    def __init__(self, path: str | os.PathLike, videos: list[str], first_frames: np.ndarray,
                 count: int, cameras: list[Camera], skeleton: Skeleton, fps: float,
                 height: int = 720, columns: int | None = None, progress: bool = False
                 ) -> None:
        self.path, self.videos, self.cameras, self.skeleton = path, videos, cameras, skeleton
        self.fps, self.height, self.columns = fps, height, columns
        self._readers = [read_frames(p, int(first_frames[v]), count)
                         for v, p in enumerate(videos)]
        self._writer = None
        self._ended = False
        self._atomic = atomic_path(path)
        self._tmp = self._atomic.__enter__()
        self._bar = tqdm(total=count, desc="overlay", unit="frame", disable=not progress)

    def add(self, frames: np.ndarray, poses_3d: np.ndarray,
            detections: np.ndarray | None = None) -> None:
        """Draw instants ``frames`` ``(n, V)`` (frame numbers, for the labels) with poses
        ``(n, J, 3)`` mm and optional detections ``(n, V, J, 2)`` image px."""
        import cv2

        for n in range(len(frames)):
            if self._ended:
                return
            images = [next(r, None) for r in self._readers]
            if any(im is None for im in images):
                self._ended = True  # a video ended early: the overlay stops there
                return
            labels = [f"{os.path.basename(self.videos[v])} #{int(frames[n, v])}"
                      for v in range(len(self.videos))]
            canvas = overlay_frame(images, poses_3d[n], self.cameras, self.skeleton,
                                   self.height, None if detections is None else detections[n],
                                   labels, self.columns)
            if self._writer is None:
                h, w = canvas.shape[:2]
                self._writer = cv2.VideoWriter(os.fspath(self._tmp),
                                               cv2.VideoWriter_fourcc(*"mp4v"),
                                               float(self.fps or 30.0), (w, h))
                if not self._writer.isOpened():
                    self.abort()
                    raise ImuposeError(f"{self.path}: OpenCV cannot write an mp4v video here")
            self._writer.write(canvas)
            self._bar.update(1)

    def _close_inputs(self) -> None:
        for r in self._readers:
            r.close()
        self._readers = []
        self._bar.close()

    def commit(self) -> bool:
        """Finish the file; False (and no file) when not one instant was drawn."""
        self._close_inputs()
        if self._atomic is None:
            return False
        if self._writer is None:
            self.abort()
            return False
        self._writer.release()
        atomic, self._atomic = self._atomic, None
        atomic.__exit__(None, None, None)
        return True

    def abort(self) -> None:
        """Drop the temporary file; ``path`` stays as it was."""
        self._close_inputs()
        if self._writer is not None:
            self._writer.release()
        if self._atomic is not None:
            atomic, self._atomic = self._atomic, None
            atomic.__exit__(_NoFrames, _NoFrames(), None)


def write_overlay(path: str | os.PathLike, videos: list[str], frames: np.ndarray,
                  poses_3d: np.ndarray, cameras: list[Camera], skeleton: Skeleton, fps: float,
                  height: int = 720, detections: np.ndarray | None = None,
                  progress: bool = False, columns: int | None = None) -> None:
    """Write the overlay ``.mp4`` of all instants at once (:class:`OverlayWriter`).

    Args:
        frames: ``(N, V)`` consecutive frame numbers of each view per instant.
        poses_3d: ``(N, J, 3)`` mm. detections: optional ``(N, V, J, 2)`` image px.
    """
    w = OverlayWriter(path, videos, frames[0], len(frames), cameras, skeleton, fps, height,
                      columns, progress)
    try:
        w.add(frames, poses_3d, detections)
    except BaseException:
        w.abort()
        raise
    w.commit()


class _NoFrames(Exception):
    """No frame could be read: nothing replaces the output."""
