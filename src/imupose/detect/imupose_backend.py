r"""imupose's own trained 2D network (SN / the 2D part of ORN) as a backend.

The person crop follows the person: each image is cropped around the box found in the
previous image (the decoded joints with confidence above ``min_confidence``, grown by
``margin``), resized to the network's ``data.image_size`` with :func:`cv2.warpAffine`
(whose ``dst(p) = src(A^-1 p)`` is the crop affine's convention, pixel centres at
integers). Without a previous box (first frame, or the person was lost) the whole image
is the crop, and the network runs a second time in the box that first pass found, so
every frame is seen at the training scale. ``initial_box`` seeds the first frame.

A network trained only on synthetic renders (its checkpoint's ``trained_on``, see
:func:`imupose.models.checkpoint.training_domain`) is out of its domain on real video:
``domain_warning`` says so, and the video pipeline prints it (on the Pose2Sim demo such a
model gave a 208 px median reprojection error and 0.9-1.0 m shanks).

The heatmaps are the network's ``(J, H/4, W/4)`` output clamped at 0 (a bundle's
heatmaps are non-negative), with ``heatmap_from_image = scale_affine(crop affine,
image_size, heatmap_size)``.
"""

from __future__ import annotations

import os

import numpy as np
import torch

from imupose.detect.base import (
    Backend,
    BackendUnavailable,
    Detection,
    box_affine,
    check_image,
    points_box,
)
from imupose.geometry.camera import scale_affine
from imupose.heatmaps import decode_heatmaps, heatmap_to_image
from imupose.models.inference import crops_to_heatmaps


class ImuposeBackend(Backend):
    """imupose's SimpleBaseline network from a checkpoint (:func:`imupose.models.load_model`).

    Args:
        checkpoint: a training checkpoint or shipped model file.
        device: where the network runs.
        margin: the next crop is the joints' box grown by this factor.
        min_confidence: joints below this heatmap peak do not shape the box.
        initial_box: ``(x0, y0, x1, y1)`` image px of the person in the first image.
        model: an already loaded network (instead of ``checkpoint``), e.g. in tests.
    """

    name = "imupose"

    def __init__(self, checkpoint: str | os.PathLike | None = None, device: str = "cpu",
                 margin: float = 1.25, min_confidence: float = 0.2,
                 initial_box: np.ndarray | None = None, model=None) -> None:
        if model is None:
            if checkpoint is None:
                raise BackendUnavailable(
                    "the 'imupose' 2D backend needs a trained model: pass --checkpoint "
                    "PATH (a checkpoint written by `imupose train`)")
            from imupose.models.checkpoint import load_model

            model = load_model(checkpoint, device=device, fusion=False)
        self.model = model.eval()
        self.device = torch.device(device)
        self.model.to(self.device)
        cfg = model.config  # its ModelConfig (imupose.models.config)
        self.skeleton = model.skeleton
        self.image_size = (int(cfg.image_size[0]), int(cfg.image_size[1]))
        self.heatmap_size = (int(cfg.heatmap_size[0]), int(cfg.heatmap_size[1]))
        self.margin, self.min_confidence = float(margin), float(min_confidence)
        self._initial = None if initial_box is None else np.asarray(initial_box, np.float64)
        self._box = self._initial
        self.trained_on = getattr(model, "trained_on", {"source": "unknown",
                                                        "domain": "unknown"})
        self.domain_warning = None
        if self.trained_on["domain"] == "synthetic":
            self.domain_warning = (
                f"the imupose network was trained only on synthetic renders (data.source "
                f"{self.trained_on['source']!r}); on real video it is out of its domain and "
                "its 2D joints are unreliable: use --backend mediapipe-heatmaps or "
                "mediapipe, or a model trained on real images")

    def _run(self, image: np.ndarray, box) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        H, W = image.shape[:2]
        A = box_affine(box if box is not None else np.full(4, np.nan), self.image_size,
                       self.margin, (W, H))  # (2, 3) image -> crop
        crop = cv2.warpAffine(image, A, self.image_size, flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        rgb = np.ascontiguousarray(crop[..., ::-1])[None, None]  # (1, 1, h, w, 3) uint8
        hm = crops_to_heatmaps(self.model, rgb, 1, self.device)[0, 0]  # (J, h/4, w/4)
        return hm, scale_affine(A, self.image_size, self.heatmap_size)

    def _box_of(self, hm: np.ndarray, A: np.ndarray) -> np.ndarray:
        coords, conf = decode_heatmaps(torch.from_numpy(hm))  # (J, 2), (J,)
        pixels = heatmap_to_image(coords.double(), torch.from_numpy(A)).numpy()
        return points_box(pixels, conf.double().numpy(), self.min_confidence)

    def detect(self, image: np.ndarray) -> Detection:
        image = check_image(image)
        had_box = self._box is not None
        hm, A = self._run(image, self._box)
        box = self._box_of(hm, A)
        if not had_box and np.isfinite(box).all():
            hm, A = self._run(image, box)  # second pass at the training scale
            box = self._box_of(hm, A)
        self._box = box if np.isfinite(box).all() else None
        return Detection(hm, A, box)

    def reset(self) -> None:
        self._box = self._initial
