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


def write_overlay(path: str | os.PathLike, videos: list[str], frames: np.ndarray,
                  poses_3d: np.ndarray, cameras: list[Camera], skeleton: Skeleton, fps: float,
                  height: int = 720, detections: np.ndarray | None = None,
                  progress: bool = False, columns: int | None = None) -> None:
    """Write the overlay ``.mp4`` (``mp4v``).

    Args:
        frames: ``(N, V)`` consecutive frame numbers of each view per instant.
        poses_3d: ``(N, J, 3)`` mm. detections: optional ``(N, V, J, 2)`` image px.
    """
    import cv2

    N, V = frames.shape
    readers = [read_frames(p, int(frames[0, v]), N) for v, p in enumerate(videos)]
    writer = None
    try:
        # Atomic like every output (imupose.io_safety): the video goes to a temporary file
        # with the same extension, which replaces ``path`` once complete.
        with atomic_path(path) as tmp:
            for n in tqdm(range(N), desc="overlay", unit="frame", disable=not progress):
                images = [next(r, None) for r in readers]
                if any(im is None for im in images):
                    break
                labels = [f"{os.path.basename(videos[v])} #{int(frames[n, v])}"
                          for v in range(V)]
                canvas = overlay_frame(images, poses_3d[n], cameras, skeleton, height,
                                       None if detections is None else detections[n], labels,
                                       columns)
                if writer is None:
                    h, w = canvas.shape[:2]
                    writer = cv2.VideoWriter(os.fspath(tmp), cv2.VideoWriter_fourcc(*"mp4v"),
                                             float(fps or 30.0), (w, h))
                    if not writer.isOpened():
                        raise ImuposeError(f"{path}: OpenCV cannot write an mp4v video here")
                writer.write(canvas)
            if writer is None:
                raise _NoFrames
            writer.release()
    except _NoFrames:
        pass  # no frame to draw: no file, as before
    finally:
        if writer is not None:
            writer.release()
        for r in readers:
            r.close()


class _NoFrames(Exception):
    """No frame could be read: nothing replaces the output."""
