r"""Per-frame multi-view groups shared by the Total Capture and Human3.6M adapters.

Both datasets come out of their adapters as lists of :class:`MultiViewFrame`: V views of
one instant with their images (:class:`ImageRef`: a file, a member of a zip, or a video
frame), cameras, the toolbox person boxes, ground truth and IMU limb directions. The
training dataset and ``imupose export-bundle`` consume this one interface.

Person boxes follow the toolboxes: ``scale`` is the box size in units of 200 px, so the box
is ``200 * scale`` pixels wide and high around ``center`` (both image pixels)::

    Total Capture (gendb.py):     corners = root_cam + (-1000, -900, 0), (+1000, +1100, 0) mm,
                                  projected WITH distortion; center = projected root
    Human3.6M (generate_labels):  same corners, projected WITHOUT distortion;
                                  center = midpoint of the corners
    scale = (br - tl) / 200

The crop affine (image pixel -> crop pixel) is imupose's :func:`crop_affine` of that box
(pixel centres at integers, box grown to the crop's aspect ratio). ``convention="toolbox"``
reproduces the toolboxes' ``get_affine_transform`` (rotation 0) exactly instead: isotropic
scale ``W / (200 scale_x)`` with ``center -> (W/2, H/2)`` — half a pixel off imupose's.
"""

from __future__ import annotations

import threading
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from imupose.errors import ImuposeError, InputFileError
from imupose.geometry.camera import Camera, crop_affine, project_points
from imupose.skeleton import Skeleton

# --------------------------------------------------------------------------- images


@dataclass(frozen=True)
class ImageRef:
    """Where one view's image lives.

    ``path`` alone: an image file. ``path`` + ``member``: a member of the zip ``path``
    (the toolboxes' ``images.zip@`` form). ``path`` + ``frame``: the 0-based frame of the
    video ``path``.
    """

    path: str
    member: str | None = None
    frame: int | None = None

    def read(self) -> np.ndarray:
        """The image, ``(H, W, 3)`` uint8 BGR."""
        return read_image(self)

    def __str__(self) -> str:
        if self.member is not None:
            return f"{self.path}@{self.member}"
        if self.frame is not None:
            return f"{self.path}#frame{self.frame}"
        return self.path


_ZIPS: dict[str, zipfile.ZipFile] = {}
_ZIP_NAMES: dict[str, set[str]] = {}
_LOCK = threading.Lock()


def _zip(path: str) -> tuple[zipfile.ZipFile, set[str]]:
    with _LOCK:
        if path not in _ZIPS:
            if not Path(path).is_file():
                raise InputFileError(path, "archive", "an existing zip file of images", "none")
            try:
                zf = zipfile.ZipFile(path, "r")
            except zipfile.BadZipFile:
                raise InputFileError(path, "archive", "a zip file", "not a zip") from None
            _ZIPS[path] = zf
            _ZIP_NAMES[path] = set(zf.namelist())
        return _ZIPS[path], _ZIP_NAMES[path]


def zip_has(path: str, member: str) -> bool:
    """True if the zip ``path`` holds ``member``."""
    return member in _zip(path)[1]


def read_image(ref: ImageRef) -> np.ndarray:
    """Decode ``ref`` into ``(H, W, 3)`` uint8 BGR; a clear error names file and member."""
    if ref.member is not None:
        zf, names = _zip(ref.path)
        if ref.member not in names:
            raise InputFileError(ref.path, f"member {ref.member!r}", "an image in the zip",
                                 "no such member")
        with _LOCK:
            data = zf.read(ref.member)
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise InputFileError(ref.path, f"member {ref.member!r}", "a decodable image",
                                 f"{len(data)} undecodable bytes")
        return image
    if ref.frame is not None:
        return read_video_frame(ref.path, ref.frame)
    if not Path(ref.path).is_file():
        raise InputFileError(ref.path, "image", "an existing image file", "no such file")
    image = cv2.imread(ref.path, cv2.IMREAD_COLOR)
    if image is None:
        raise InputFileError(ref.path, "image", "a decodable image", "undecodable")
    return image


def video_frame_count(path: str | Path) -> int:
    """Number of frames of a video (container metadata, as ffprobe's ``nb_frames``)."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputFileError(path, "video", "a readable video", "cannot open")
    n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
    cap.release()
    return n


_CAPTURES: dict[str, tuple[cv2.VideoCapture, int]] = {}  # insertion order = LRU order
_MAX_CAPTURES = 16  # a sequence's views stay open; older videos are closed


def read_video_frame(path: str | Path, index: int) -> np.ndarray:
    """Frame ``index`` (0-based) of a video, ``(H, W, 3)`` uint8 BGR.

    Sequential reads reuse one open capture, so reading frames in order does not seek.
    """
    key = str(path)
    with _LOCK:
        cap, nxt = _CAPTURES.pop(key, (None, -1))
        if cap is None:
            cap = cv2.VideoCapture(key)
            if not cap.isOpened():
                raise InputFileError(path, "video", "a readable video", "cannot open")
            nxt = 0
            while len(_CAPTURES) >= _MAX_CAPTURES:
                old = next(iter(_CAPTURES))
                _CAPTURES.pop(old)[0].release()
        if index != nxt:
            cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, frame = cap.read()
        _CAPTURES[key] = (cap, index + 1)
    if not ok or frame is None:
        raise InputFileError(path, f"frame {index}", "a frame inside the video", "end of video")
    return frame


# --------------------------------------------------------------------------- boxes, crops


def toolbox_box(
    root_world: np.ndarray, camera: Camera, distorted: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The toolboxes' person box around the root.

    Args:
        root_world: ``(3,)`` root joint, world mm.
        camera: the view. distorted: project the corners with the lens distortion (Total
            Capture toolbox) or with the pinhole only (H36M-Toolbox).
    Returns:
        ``center (2,)`` (TC: projected root, H36M: box midpoint), ``scale (2,)`` (box size /
        200 px), ``box (4,)`` ``(x_tl, y_tl, x_br, y_br)``, all image pixels.
    """
    root_cam = camera.R @ np.asarray(root_world, dtype=np.float64) + camera.t
    pts_cam = np.stack([root_cam, root_cam + [-1000.0, -900.0, 0.0],
                        root_cam + [1000.0, 1100.0, 0.0]])  # (3, 3): root, tl, br
    dist = camera.dist if distorted else np.zeros(5)
    uv = project_points(pts_cam, camera.K, dist, np.eye(3), np.zeros(3))  # (3, 2)
    tl, br = uv[1], uv[2]
    center = uv[0] if distorted else (tl + br) / 2
    return center, (br - tl) / 200.0, np.concatenate([tl, br])


def box_affine(
    center: np.ndarray, scale: np.ndarray, out_size: tuple[int, int], convention: str = "imupose"
) -> np.ndarray:
    """``(..., 2, 3)`` image -> crop affine of the box ``200 * scale`` px around ``center``.

    Args:
        center: ``(..., 2)`` px. scale: ``(..., 2)`` box size / 200. out_size: crop ``(W, H)``.
        convention: ``"imupose"`` (:func:`crop_affine`) or ``"toolbox"`` (see module doc).
    """
    center = np.asarray(center, dtype=np.float64)
    scale = np.asarray(scale, dtype=np.float64)
    if convention == "imupose":
        return crop_affine(center, 200.0 * scale, out_size)
    if convention == "toolbox":
        W, H = out_size
        s = W / (200.0 * scale[..., 0])
        zero = np.zeros_like(s)
        rows = (np.stack([s, zero, W / 2 - s * center[..., 0]], -1),
                np.stack([zero, s, H / 2 - s * center[..., 1]], -1))
        return np.stack(rows, axis=-2)
    raise ImuposeError(f"unknown crop convention {convention!r}; expected 'imupose' or 'toolbox'")


# --------------------------------------------------------------------------- frames


@dataclass
class MultiViewFrame:
    """One instant seen by V cameras, with ground truth (the adapters' common output).

    Attributes:
        skeleton: joint order of every per-joint array.
        subject, action, subaction: the dataset's ids (action as the dataset's int id).
        frame: frame number within the sequence (the toolbox's ``image_id``).
        images: ``V`` image references. cameras: ``V`` cameras (world -> camera, mm).
        center: ``(V, 2)`` box centres px. scale: ``(V, 2)`` box sizes / 200 px.
        joints_2d: ``(V, J, 2)`` ground-truth image px (x, y).
        visibility: ``(V, J)`` 1 inside the image, else 0.
        joints_3d: ``(J, 3)`` ground truth, world mm.
        limb_dirs: ``(L, 3)`` unit IMU limb directions (world, parent -> child), NaN where a
            sensor has no reading; ``None`` without IMUs.
        camera_ids: the dataset's camera ids of the views (0-based, as the toolboxes).
    """

    skeleton: Skeleton
    subject: int
    action: int
    subaction: int
    frame: int
    images: list[ImageRef]
    cameras: list[Camera]
    center: np.ndarray
    scale: np.ndarray
    joints_2d: np.ndarray
    visibility: np.ndarray
    joints_3d: np.ndarray
    limb_dirs: np.ndarray | None = None
    camera_ids: tuple[int, ...] = ()
    extra: dict = field(default_factory=dict, repr=False)

    @property
    def num_views(self) -> int:
        return len(self.cameras)

    def crop_affines(self, out_size: tuple[int, int], convention: str = "imupose") -> np.ndarray:
        """``(V, 2, 3)`` image -> crop affines of the toolbox boxes."""
        return box_affine(self.center, self.scale, out_size, convention)

    def read_images(self) -> list[np.ndarray]:
        return [ref.read() for ref in self.images]

    def crops(self, out_size: tuple[int, int], convention: str = "imupose") -> np.ndarray:
        """``(V, H, W, 3)`` uint8 BGR crops (``cv2.warpAffine`` with the crop affines)."""
        A = self.crop_affines(out_size, convention)
        return np.stack([
            cv2.warpAffine(img, A[v], (int(out_size[0]), int(out_size[1])),
                           flags=cv2.INTER_LINEAR)
            for v, img in enumerate(self.read_images())
        ])


def project_ground_truth(
    joints_3d: np.ndarray, camera: Camera
) -> tuple[np.ndarray, np.ndarray]:
    """``(J, 2)`` distorted pixel projections and ``(J,)`` in-image visibility (0/1).

    Visibility follows the toolbox: ``0 <= x <= W - 1`` and ``0 <= y <= H - 1`` and in front.
    """
    uv = camera.project(np.asarray(joints_3d, dtype=np.float64))  # (J, 2)
    W, H = camera.image_size
    with np.errstate(invalid="ignore"):
        vis = ((uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1))
    return uv, vis.astype(np.float64)
