r"""Multi-view training samples: the V crops of one frame, their geometry and targets.

A *frame source* yields :class:`Frame`\ s (the crops of all views of one time step, the
rig, the crop affines, the 2D/3D ground truth and the IMU limb directions);
:class:`MultiViewDataset` augments each view and renders the Gaussian targets.

Augmentation keeps the geometry exact. A view's crop comes with ``crop_from_image``
(2x3, original image pixel -> crop pixel). A random similarity ``S`` about the crop
centre ``c`` (zoom ``s``, rotation ``r``, optional mirror ``m``)::

    S = T(c) . Rot(r) . diag(m s, s) . T(-c)             (crop px -> augmented crop px)
    crop_from_image'    = S . crop_from_image             (3x3 composition)
    heatmap_from_image' = scale_affine(crop_from_image', crop size, heatmap size)

warps the crop image with ``S`` and composes it into the affine, so projecting a world
point with ``heatmap_from_image'`` lands on the same body part in the augmented heatmap:
the fusion layer's geometry stays consistent. A mirror keeps the joint labels (no
left/right swap, which would contradict the 3D geometry); its affine has det < 0.
Colour jitter (brightness, contrast, saturation) touches no geometry.

Targets: ``T_vj = gaussian_heatmaps(heatmap_from_image'_v(joints_2d_vj), sigma)``; the
joint weight is 0 where the joint projects outside the heatmap (or has no label).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from imupose.errors import ShapeError
from imupose.geometry.camera import apply_affine, scale_affine
from imupose.heatmaps import gaussian_heatmaps
from imupose.training.config import AugmentConfig


@dataclass
class Frame:
    """One time step seen by V cameras (J joints, L IMU limbs).

    Attributes:
        images: ``(V, h, w, 3)`` uint8 RGB crops.
        crop_from_image: ``(V, 2, 3)`` original image pixel -> crop pixel.
        K ``(V, 3, 3)``, dist ``(V, 5)``, R ``(V, 3, 3)``, t ``(V, 3)`` mm: the rig.
        joints_2d: ``(V, J, 2)`` original image pixels (NaN: no label).
        joints_3d: ``(J, 3)`` world mm.
        limb_dirs: ``(L, 3)`` unit IMU limb directions, world (NaN: no reading).
        visibility: ``(V, J)`` bool, joint not occluded (None: unknown).
    """

    images: np.ndarray
    crop_from_image: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    joints_2d: np.ndarray
    joints_3d: np.ndarray
    limb_dirs: np.ndarray
    visibility: np.ndarray | None = None


def _to3x3(A: np.ndarray) -> np.ndarray:
    out = np.zeros(A.shape[:-2] + (3, 3))
    out[..., :2, :] = A
    out[..., 2, 2] = 1.0
    return out


def random_similarity(size: tuple[int, int], aug: AugmentConfig,
                      rng: np.random.Generator) -> np.ndarray:
    """A random ``(2, 3)`` crop-pixel similarity about the centre of a ``(w, h)`` crop."""
    w, h = size
    s = 1.0
    if aug.scale:
        s = float(np.clip(rng.normal(1.0, aug.scale), 1 - aug.scale, 1 + aug.scale))
    r = 0.0
    if aug.rotation_deg and rng.random() < aug.rotation_prob:
        r = math.radians(float(np.clip(rng.normal(0, aug.rotation_deg),
                                       -2 * aug.rotation_deg, 2 * aug.rotation_deg)))
    m = -1.0 if rng.random() < aug.flip_prob else 1.0
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    rot = np.array([[math.cos(r), -math.sin(r)], [math.sin(r), math.cos(r)]])
    M = rot @ np.diag([m * s, s])  # (2, 2)
    return np.concatenate([M, (c - M @ c)[:, None]], axis=1)  # (2, 3)


def color_jitter(image: np.ndarray, amount: float, rng: np.random.Generator) -> np.ndarray:
    """Brightness, contrast and saturation jitter of a ``(h, w, 3)`` uint8 image."""
    if amount <= 0:
        return image
    b, c, s = rng.uniform(1 - amount, 1 + amount, size=3)
    x = image.astype(np.float32) * b
    x = (x - x.mean()) * c + x.mean()
    gray = x.mean(axis=-1, keepdims=True)
    x = (x - gray) * s + gray
    return np.clip(x, 0, 255).astype(np.uint8)


class MultiViewDataset(Dataset):
    """Samples of all V views of a frame, augmented consistently, with Gaussian targets.

    Args:
        source: a sequence of :class:`Frame` (``len`` and ``[i]``); e.g.
            :class:`imupose.training.data.RenderSource`.
        heatmap_size: ``(W, H)``; the crop size is read from the frames.
        sigma: target std, heatmap pixels.
        limb_lengths: ``(L,)`` prior IMU limb lengths, mm (from training statistics).
        augment: None for validation (no augmentation).
        views: subset of camera indices, or None for all.
        seed: base of the per-sample random stream.

    Keys: ``dataset[e * len(dataset) + i]`` is sample ``i`` augmented for epoch ``e``; its
    random stream is ``(seed, e, i)``, so augmentations are reproducible whatever the
    number of worker processes and a resumed run redraws exactly the same ones.
    """

    def __init__(self, source, heatmap_size: tuple[int, int], sigma: float,
                 limb_lengths: np.ndarray, augment: AugmentConfig | None = None,
                 views: list[int] | None = None, seed: int = 0) -> None:
        self.source = source
        self.heatmap_size = (int(heatmap_size[0]), int(heatmap_size[1]))
        self.sigma = float(sigma)
        self.limb_lengths = np.asarray(limb_lengths, dtype=np.float32)
        self.augment = augment
        self.views = None if views is None else list(views)
        self.seed = seed

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, key: int) -> dict[str, torch.Tensor]:
        epoch, index = divmod(int(key), len(self.source))
        frame: Frame = self.source[index]
        rng = np.random.default_rng((self.seed, epoch, index))
        v_sel = slice(None) if self.views is None else self.views
        images = frame.images[v_sel]
        V, h, w = images.shape[:3]
        crop_from_image = np.asarray(frame.crop_from_image[v_sel], dtype=np.float64)
        if self.augment is not None:
            out_imgs = np.empty_like(images)
            for v in range(V):
                S = random_similarity((w, h), self.augment, rng)
                out_imgs[v] = cv2.warpAffine(images[v], S, (w, h), flags=cv2.INTER_LINEAR,
                                             borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                out_imgs[v] = color_jitter(out_imgs[v], self.augment.color_jitter, rng)
                crop_from_image[v] = (_to3x3(S) @ _to3x3(crop_from_image[v]))[:2]
            images = out_imgs
        hm_from_image = scale_affine(crop_from_image, (w, h), self.heatmap_size)  # (V, 2, 3)
        joints_2d = np.asarray(frame.joints_2d[v_sel], dtype=np.float64)  # (V, J, 2)
        hm_pts = apply_affine(joints_2d, hm_from_image)  # (V, J, 2)
        Wh, Hh = self.heatmap_size
        inside = (np.isfinite(hm_pts).all(-1) & (hm_pts[..., 0] >= -0.5)
                  & (hm_pts[..., 0] <= Wh - 0.5) & (hm_pts[..., 1] >= -0.5)
                  & (hm_pts[..., 1] <= Hh - 0.5))  # (V, J)
        target = gaussian_heatmaps(torch.from_numpy(hm_pts), self.heatmap_size, self.sigma,
                                   visible=torch.from_numpy(inside))  # (V, J, Hh, Wh)
        vis = (np.ones(inside.shape, bool) if frame.visibility is None
               else np.asarray(frame.visibility[v_sel], bool))

        def f32(a):
            return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))

        return {
            "images": torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2))),
            "target": target.float(),  # (V, J, Hh, Wh)
            "weight": f32(inside),  # (V, J)
            "K": f32(frame.K[v_sel]), "dist": f32(frame.dist[v_sel]),
            "R": f32(frame.R[v_sel]), "t": f32(frame.t[v_sel]),
            "heatmap_from_image": f32(hm_from_image),
            "limb_dirs": f32(frame.limb_dirs),
            "limb_lengths": f32(self.limb_lengths),
            "joints_2d": f32(joints_2d), "joints_3d": f32(frame.joints_3d),
            "visibility": torch.from_numpy(vis),
        }


def check_frame(frame: Frame, num_joints: int) -> None:
    """Shape checks of a :class:`Frame` (sources call this on their first frame)."""
    V = frame.images.shape[0]
    expect = {"images": (V, None, None, 3), "crop_from_image": (V, 2, 3), "K": (V, 3, 3),
              "dist": (V, 5), "R": (V, 3, 3), "t": (V, 3), "joints_2d": (V, num_joints, 2),
              "joints_3d": (num_joints, 3)}
    for name, want in expect.items():
        got = getattr(frame, name).shape
        if len(got) != len(want) or any(w is not None and g != w for g, w in zip(got, want)):
            raise ShapeError(f"frame {name}: expected {want}, got {tuple(got)}")
    if frame.images.dtype != np.uint8:
        raise ShapeError(f"frame images: expected uint8, got {frame.images.dtype}")
