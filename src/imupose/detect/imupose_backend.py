r"""imupose's own trained 2D network (SN / the 2D part of ORN) as a backend.

The person crop follows the person: each image is cropped around the box tracked from the
previous image (grown by ``margin``), resized to the network's ``data.image_size`` with
:func:`cv2.warpAffine` (whose ``dst(p) = src(A^-1 p)`` is the crop affine's convention,
pixel centres at integers). Without a previous box (first frame, or the person was lost)
the whole image is the crop first, and the box of its decoded joints with confidence
above ``min_confidence`` starts the search below. ``initial_box`` seeds the first frame.

The network was trained on crops centred on the root (a 2000 mm square about it, the
Total Capture toolbox crop) and has learnt that the root lies at the crop's centre and
the person has the training size: on a crop moved by 8 % of its side it still puts the
root (and the hips) at the centre, and on a smaller crop it draws the skeleton at the
same crop size, so its own joints can neither re-centre nor size the crop (on 320x240
session renders a crop centred on the joints' box sat 7 % of its side off the root and
gave a median 2D error of 8.7 training-crop px against 1.8 in the toolbox crop, and a
crop sized by the joints' box shrank onto one joint within 50 frames). What the network
does show is its confidence: the mean peak of the joints is highest when the crop frames
the person as in training. So each image's crop is searched (``center_search``, a
fraction of the crop side, and ``SCALE_STEP``): the crops moved by +-that fraction in x
and in y and scaled by +-8 % run with the current one in one batch and a parabola
through the mean peaks on each axis moves and scales the crop (at most one step); the
first image, or one after the person was lost (fewer than half the joints confident),
searches a coarse 7 x 5 grid and 7 scales about the joints' box of a whole-image pass
first. Tracking over the frames of a video carries the crop on. ``center_search=0``
keeps the joints' box of the previous image as the crop.

A network trained only on synthetic renders (its checkpoint's ``trained_on``, see
:func:`imupose.models.checkpoint.training_domain`) is out of its domain on real video:
``domain_warning`` says so, and the video pipeline prints it (on the Pose2Sim demo such a
model gave a 208 px median reprojection error and 0.9-1.0 m shanks), except on videos
that a manifest declares imupose renders (:mod:`imupose.formats.rendered`, written by
``imupose synth --session``): those are its domain.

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

# the scale probes of the crop search: crops 8 % larger and smaller (log scale)
SCALE_STEP = 0.08


class ImuposeBackend(Backend):
    """imupose's SimpleBaseline network from a checkpoint (:func:`imupose.models.load_model`).

    Args:
        checkpoint: a training checkpoint or shipped model file.
        device: where the network runs.
        margin: the next crop is the joints' box grown by this factor.
        min_confidence: joints below this heatmap peak do not shape the box.
        initial_box: ``(x0, y0, x1, y1)`` image px of the person in the first image.
        model: an already loaded network (instead of ``checkpoint``), e.g. in tests.
        center_search: step of the crop search, fraction of the crop side (module doc);
            0 = the joints' box of the previous image.
    """

    name = "imupose"

    def __init__(self, checkpoint: str | os.PathLike | None = None, device: str = "cpu",
                 margin: float = 1.25, min_confidence: float = 0.2,
                 initial_box: np.ndarray | None = None, model=None,
                 center_search: float = 0.05) -> None:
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
        if not 0.0 <= float(center_search) < 0.5:
            raise ValueError(f"ImuposeBackend: center_search must be in [0, 0.5), got "
                             f"{center_search!r}")
        self.center_search = float(center_search)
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

    def _affine(self, box, image_shape) -> np.ndarray:
        H, W = image_shape[:2]
        return box_affine(box if box is not None else np.full(4, np.nan), self.image_size,
                          self.margin, (W, H))  # (2, 3) image -> crop

    def _run_many(self, image: np.ndarray, affines: list[np.ndarray]) -> np.ndarray:
        """``(K, J, h/4, w/4)`` heatmaps of the ``K`` crops of ``image`` (one batch)."""
        import cv2

        crops = np.stack([cv2.warpAffine(image, A, self.image_size, flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
                          for A in affines])  # (K, h, w, 3) BGR
        rgb = np.ascontiguousarray(crops[..., ::-1])[None]  # (1, K, h, w, 3) uint8
        return crops_to_heatmaps(self.model, rgb, len(affines), self.device)[0]

    def _run(self, image: np.ndarray, box) -> tuple[np.ndarray, np.ndarray]:
        A = self._affine(box, image.shape)
        return self._run_many(image, [A])[0], scale_affine(A, self.image_size,
                                                            self.heatmap_size)

    def _box_of(self, hm: np.ndarray, A: np.ndarray, min_joints: int = 1) -> np.ndarray:
        """The box of the joints above ``min_confidence`` (NaN: fewer than ``min_joints``)."""
        coords, conf = decode_heatmaps(torch.from_numpy(hm))  # (J, 2), (J,)
        pixels = heatmap_to_image(coords.double(), torch.from_numpy(A)).numpy()
        conf = conf.double().numpy()
        if int(np.sum(conf > self.min_confidence)) < min_joints:
            return np.full(4, np.nan)
        return points_box(pixels, conf, self.min_confidence)

    def _scores(self, image, box, probes) -> np.ndarray:
        """Mean joint peak of the crops of ``box`` moved by ``probes[:, :2]`` (fractions of
        the crop side) and scaled by ``exp(probes[:, 2])``: ``(K,)``."""
        side = self._side(box, image.shape)
        hm = self._run_many(image, [self._affine(_moved(box, p[:2] * side, p[2]), image.shape)
                                    for p in probes])  # (K, J, h, w)
        return hm.reshape(len(probes), hm.shape[1], -1).max(-1).mean(-1)

    def _side(self, box, image_shape) -> float:
        A = self._affine(box, image_shape)
        return self.image_size[0] / float(np.hypot(A[0, 0], A[1, 0]))  # image px

    def _search(self, image: np.ndarray, box: np.ndarray, coarse: bool) -> np.ndarray:
        """``box`` moved and scaled to where the network is most confident (module doc)."""
        step, zoom = self.center_search, SCALE_STEP
        if coarse:
            grid = np.array([(x, y, 0.0) for y in np.arange(-3, 4) for x in np.arange(-2, 3)],
                            dtype=np.float64) * step  # (35, 3)
            best = grid[np.argmax(self._scores(image, box, grid))]
            box = _moved(box, best[:2] * self._side(box, image.shape))
            scales = np.array([(0.0, 0.0, k * zoom) for k in range(-3, 4)])  # (7, 3)
            box = _moved(box, np.zeros(2), scales[np.argmax(self._scores(image, box, scales)), 2])
        probes = np.array([[0, 0, 0], [-step, 0, 0], [step, 0, 0], [0, -step, 0], [0, step, 0],
                           [0, 0, -zoom], [0, 0, zoom]], np.float64)
        m = self._scores(image, box, probes)
        move = np.zeros(3)
        for axis, size in ((0, step), (1, step), (2, zoom)):
            lo, hi = m[1 + 2 * axis], m[2 + 2 * axis]
            curv = lo - 2 * m[0] + hi
            # the parabola's vertex where it is concave, else a whole step to the better side
            d = 0.5 * (lo - hi) / curv if curv < 0 else np.sign(hi - lo)
            move[axis] = float(np.clip(d, -1.0, 1.0)) * size
        return _moved(box, move[:2] * self._side(box, image.shape), move[2])

    def detect(self, image: np.ndarray) -> Detection:
        image = check_image(image)
        had_box = self._box is not None
        box = self._box
        if not had_box:
            hm, A = self._run(image, None)  # the whole image: where is the person?
            box = self._box_of(hm, A)
        if np.isfinite(box).all():
            if self.center_search > 0:
                box = self._search(image, box, coarse=not had_box)
            hm, A = self._run(image, box)  # the crop at the training framing
            found = self._box_of(hm, A, min_joints=(self.skeleton.num_joints + 1) // 2)
            if self.center_search == 0 or not np.isfinite(found).all():
                box = found  # (NaN when the person is lost: the next image starts afresh)
        self._box = box if np.isfinite(box).all() else None
        return Detection(hm, A, box)

    def reset(self) -> None:
        self._box = self._initial


def _moved(box: np.ndarray, shift: np.ndarray, log_scale: float = 0.0) -> np.ndarray:
    """``box`` ``(4,)`` moved by ``shift`` ``(2,)`` image px and scaled by
    ``exp(log_scale)`` about its centre."""
    box = np.asarray(box, np.float64)
    mid = (box[:2] + box[2:]) / 2 + np.asarray(shift, np.float64)
    half = (box[2:] - box[:2]) / 2 * np.exp(log_scale)
    return np.concatenate((mid - half, mid + half))
