r"""Dataset frames -> multi-view bundles: what ``imupose export-bundle`` does.

For each sequence ``(subject, action, subaction)`` of a list of
:class:`~imupose.datasets.multiview_frames.MultiViewFrame` (one rig per sequence) this crops
every view with the toolbox box, runs a 2D heatmap source on the crops and writes one
bundle (docs/design.md, "The bundle") with the heatmaps, the rig, ``heatmap_from_image``, the IMU
limb directions and the ground truth. The crop and heatmap geometry::

    crop_from_image    = box_affine(center, scale, crop_size)           (image -> crop px)
    heatmap_from_image = scale_affine(crop_from_image, crop_size, heatmap_size)

Heatmap sources: :class:`ModelHeatmaps` (a trained network, ``imupose.models.load_model``,
or any callable ``predict(images (B, 3, H, W) uint8 RGB) -> (B, J, h, w)``) and
:class:`OracleHeatmaps` (Gaussians at the ground-truth projections, optionally jittered:
an oracle 2D detector for testing the 3D stage; it reads ground truth by design).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from imupose.datasets.multiview_frames import MultiViewFrame
from imupose.errors import ImuposeError
from imupose.formats.bundle import Bundle, save_bundle
from imupose.geometry.camera import apply_affine, scale_affine
from imupose.heatmaps import gaussian_heatmaps
from imupose.io_safety import ensure_output_dir, write_text
from imupose.models.inference import crops_to_heatmaps
from imupose.skeleton import Skeleton


class ModelHeatmaps:
    """Heatmaps of a 2D network on the view crops
    (:func:`imupose.models.inference.crops_to_heatmaps`).

    Args:
        predict: an SN/ORN (its 2D network runs), or any callable ``(B, 3, H, W)`` uint8
            RGB crops -> ``(B, J, h, w)`` heatmaps (torch); :meth:`from_checkpoint` loads one.
        crop_size: ``(W, H)`` network input. batch_size: views per forward pass.
    """

    needs_images = True

    def __init__(self, predict: Callable, crop_size: tuple[int, int], batch_size: int = 16,
                 device: str = "cpu") -> None:
        self.predict = predict
        self.crop_size = (int(crop_size[0]), int(crop_size[1]))
        self.batch_size = int(batch_size)
        self.device = device

    @classmethod
    def from_checkpoint(cls, path, device: str = "cpu", batch_size: int = 16) -> ModelHeatmaps:
        from imupose.models.checkpoint import load_model

        model = load_model(path, device=device, fusion=False)
        out = cls(model, tuple(model.config.image_size), batch_size, device)
        out.skeleton = model.skeleton
        return out

    def __call__(self, frames: list[MultiViewFrame], crop_from_image: np.ndarray) -> np.ndarray:
        """``(N, V, J, h, w)`` float32 heatmaps of the frames' crops."""
        W, H = self.crop_size
        crops = np.empty((len(frames), frames[0].num_views, H, W, 3), np.uint8)  # RGB
        for n, fr in enumerate(frames):
            for v, img in enumerate(fr.read_images()):
                crop = cv2.warpAffine(img, crop_from_image[n, v], (W, H), flags=cv2.INTER_LINEAR)
                crops[n, v] = cv2.cvtColor(crop, cv2.COLOR_BGR2RGB)
        return crops_to_heatmaps(self.predict, crops, self.batch_size, self.device)


@dataclass
class OracleHeatmaps:
    """Gaussians (peak 1) at the ground-truth 2D joints, jittered by ``noise_px`` (heatmap
    px, per joint and view); joints outside the image give empty maps."""

    crop_size: tuple[int, int] = (256, 256)
    heatmap_size: tuple[int, int] = (64, 64)
    sigma: float = 2.0
    noise_px: float = 0.0
    seed: int = 0
    needs_images = False

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def __call__(self, frames: list[MultiViewFrame], crop_from_image: np.ndarray) -> np.ndarray:
        A = scale_affine(crop_from_image, self.crop_size, self.heatmap_size)  # (N, V, 2, 3)
        uv = np.stack([fr.joints_2d for fr in frames])  # (N, V, J, 2)
        vis = np.stack([fr.visibility for fr in frames]) > 0  # (N, V, J)
        pts = apply_affine(uv, A)  # (N, V, J, 2) heatmap px
        if self.noise_px > 0:
            pts = pts + self.rng.normal(0.0, self.noise_px, pts.shape)
        return gaussian_heatmaps(pts, self.heatmap_size, self.sigma, vis).astype(np.float32)


def sequence_groups(frames: list[MultiViewFrame]) -> dict[tuple[int, int, int], list]:
    """Frames grouped by ``(subject, action, subaction)``, each in frame order."""
    groups: dict[tuple[int, int, int], list[MultiViewFrame]] = {}
    for fr in frames:
        groups.setdefault((fr.subject, fr.action, fr.subaction), []).append(fr)
    return {k: sorted(v, key=lambda f: f.frame) for k, v in sorted(groups.items())}


def limb_lengths_from_frames(frames: list[MultiViewFrame], skeleton: Skeleton) -> np.ndarray:
    """``(J-1,)`` median ground-truth length of each non-root joint's limb (training prior)."""
    X = np.stack([fr.joints_3d for fr in frames])  # (N, J, 3)
    pairs = np.array(skeleton.limbs)  # (J-1, 2)
    return np.nanmedian(np.linalg.norm(X[:, pairs[:, 1]] - X[:, pairs[:, 0]], axis=-1), axis=0)


def frames_to_bundle(
    frames: list[MultiViewFrame],
    heatmaps: Callable,
    crop_size: tuple[int, int],
    heatmap_size: tuple[int, int] | None = None,
    subject: str | None = None,
    action: str | None = None,
    limb_lengths_mm: np.ndarray | None = None,
    crop_convention: str = "imupose",
) -> Bundle:
    """One bundle of frames that share a rig (see the module doc for the geometry)."""
    if not frames:
        raise ImuposeError("frames_to_bundle: no frames")
    skeleton = frames[0].skeleton
    cams = frames[0].cameras
    for fr in frames[1:]:
        for a, b in zip(fr.cameras, cams):
            if not (np.allclose(a.R, b.R) and np.allclose(a.t, b.t) and np.allclose(a.K, b.K)):
                raise ImuposeError(f"frames_to_bundle: frame {fr.frame} of subject "
                                   f"{fr.subject} has another rig; one bundle needs one rig")
    crop = np.stack([fr.crop_affines(crop_size, crop_convention) for fr in frames])
    hm = heatmaps(frames, crop)  # (N, V, J, h, w)
    h, w = hm.shape[-2:]
    if heatmap_size is not None and (w, h) != tuple(heatmap_size):
        raise ImuposeError(f"heatmaps are {w}x{h}, expected {tuple(heatmap_size)}")
    hfi = scale_affine(crop, crop_size, (w, h))  # (N, V, 2, 3)
    limb_dirs = None
    if frames[0].limb_dirs is not None:
        limb_dirs = np.stack([fr.limb_dirs for fr in frames])
    return Bundle.from_cameras(
        skeleton, hm.astype(np.float32), cams, hfi,
        imu_limbs=None if limb_dirs is None else np.array(skeleton.imu_limbs, dtype=str),
        limb_dirs=limb_dirs,
        limb_lengths_mm=limb_lengths_mm,
        joints_3d=np.stack([fr.joints_3d for fr in frames]),
        joints_2d=np.stack([fr.joints_2d for fr in frames]),
        visibility=np.stack([fr.visibility for fr in frames]) > 0,
        frame_ids=np.array([fr.frame for fr in frames], dtype=np.int64),
        subject=subject, action=action,
    )


def export_bundles(
    frames: list[MultiViewFrame],
    out_dir: str | Path,
    heatmaps: Callable,
    crop_size: tuple[int, int],
    name: Callable[[tuple[int, int, int]], tuple[str, str, str]],
    limb_lengths_mm: np.ndarray | None = None,
    compress: bool = False,
    progress: bool = True,
    chunk: int = 64,
) -> list[dict]:
    """Write one bundle per sequence into ``out_dir`` and an ``index.json`` listing them.

    Args:
        name: ``(subject, action, subaction)`` -> ``(file stem, subject str, action str)``.
        chunk: frames per heatmap pass (bounds the memory of the crops).
    Returns:
        the index entries ``{file, subject, action, subaction, subject_name, action_name,
        frames}``.
    """
    out = ensure_output_dir(out_dir)
    index = []
    groups = sequence_groups(frames)
    for key, seq in tqdm(groups.items(), desc="export-bundle", disable=not progress):
        stem, subject, action = name(key)
        parts = [frames_to_bundle(seq[i:i + chunk], heatmaps, crop_size, None, subject, action,
                                  limb_lengths_mm) for i in range(0, len(seq), chunk)]
        bundle = parts[0] if len(parts) == 1 else _concat(parts)
        path = out / f"{stem}.npz"
        save_bundle(path, bundle, compress=compress)
        index.append({"file": path.name, "subject": key[0], "action": key[1],
                      "subaction": key[2], "subject_name": subject, "action_name": action,
                      "frames": bundle.num_frames})
    write_text(out / "index.json", json.dumps({"bundles": index}, indent=1) + "\n")
    return index


def _concat(parts: list[Bundle]) -> Bundle:
    from dataclasses import replace

    from imupose.formats.bundle import FRAME_KEYS

    first = parts[0]
    arrays = {k: np.concatenate([getattr(p, k) for p in parts])
              for k in FRAME_KEYS if getattr(first, k) is not None}
    return replace(first, **arrays)
