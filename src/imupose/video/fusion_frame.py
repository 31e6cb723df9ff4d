r"""The Fig. 4-style figure of one real frame of ``imupose video --fuse``.

:func:`pick_instant` chooses the (instant, view, IMU joint) where fusion moved the heatmap
peak the most (the most instructive case; ties: the earliest); :func:`write_fusion_frame`
redraws the per-view responses of ORN's cross-view fusion there
(:func:`imupose.viz.fusion_figure.per_view_responses`) and plots them over the real video
frame, warped into the heatmap's crop at 4x its resolution.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import torch

from imupose.fusion import FusionConfig, OrientationFusion, imu_limb_lengths
from imupose.video.io import read_frames

SCALE = 4  # display pixels per heatmap pixel


def peak_moves(before: np.ndarray, after: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """``(N, V, Ji)`` heatmap-pixel distance between the argmax of ``before`` and
    ``after`` ``(N, V, J, h, w)`` on ``joints``."""
    w = before.shape[-1]

    def peaks(hm):
        flat = hm[:, :, joints].reshape(*hm.shape[:2], len(joints), -1).argmax(-1)
        return np.stack((flat % w, flat // w), -1).astype(np.float64)

    return np.linalg.norm(peaks(before) - peaks(after), axis=-1)


def pick_instant(before: np.ndarray, after: np.ndarray, joints: np.ndarray
                 ) -> tuple[int, int, int]:
    """``(n, v, j)`` where the argmax of ``before`` vs ``after`` ``(N, V, J, h, w)`` moved
    the most among ``joints``."""
    moved = peak_moves(before, after, joints)  # (N, V, Ji)
    n, v, k = np.unravel_index(int(np.argmax(moved)), moved.shape)
    return int(n), int(v), int(joints[k])


@dataclasses.dataclass
class FusionInstant:
    """The instant the figure shows, kept while the chunks go by (:meth:`update`).

    Attributes:
        n, v, j: instant (of the whole sequence), view and joint; moved: the peak's move
            (heatmap px). bundle: the one-instant bundle (detector heatmaps);
            fused: ``(1, V, J, h, w)`` its fused heatmaps.
    """

    n: int
    v: int
    j: int
    moved: float
    bundle: object
    fused: np.ndarray

    @staticmethod
    def update(best: FusionInstant | None, bundle, fused: np.ndarray,
               start: int) -> FusionInstant | None:
        """The best of ``best`` and the chunk ``bundle`` (instants ``start..``) with its
        ``fused`` heatmaps; ties keep the earlier instant, as :func:`pick_instant`."""
        joints = np.unique(bundle.imu_limb_indices)
        moved = peak_moves(bundle.heatmaps, fused, joints)
        i = int(np.argmax(moved))
        if best is not None and not moved.reshape(-1)[i] > best.moved:
            return best
        n, v, k = np.unravel_index(i, moved.shape)
        return FusionInstant(start + int(n), int(v), int(joints[k]), float(moved[n, v, k]),
                             bundle.subset(np.array([n])), np.array(fused[n:n + 1]))


def heatmap_crop(image_bgr: np.ndarray, heatmap_from_image: np.ndarray,
                 heatmap_size: tuple[int, int], scale: int = SCALE) -> np.ndarray:
    """RGB ``(scale h, scale w, 3)``: the image region a heatmap covers (pixel centres at
    integers: heatmap ``p`` <-> display ``scale p + (scale - 1) / 2``)."""
    import cv2

    S = np.array([[scale, 0.0, (scale - 1) / 2], [0.0, scale, (scale - 1) / 2]])
    M = np.concatenate((S[:, :2] @ heatmap_from_image[:, :2],
                        S[:, :2] @ heatmap_from_image[:, 2:] + S[:, 2:]), axis=1)
    w, h = heatmap_size
    crop = cv2.warpAffine(image_bgr, M, (scale * w, scale * h), flags=cv2.INTER_LINEAR)
    return crop[..., ::-1].copy()


def write_fusion_frame(result, path: str | os.PathLike) -> str:
    """Draw the figure for ``result`` (a fused :class:`~imupose.video.pipeline.VideoResult`,
    whose ``fusion_instant`` the chunks chose) into ``path`` (PNG); returns the path."""
    from imupose.io_safety import write_bytes
    from imupose.viz.common import figure_png
    from imupose.viz.fusion_figure import per_view_responses, plot_fusion_on_frame

    best = result.fusion_instant
    b, n_all, v, j = best.bundle, best.n, best.v, best.j
    limbs = b.imu_limb_indices
    fields = {f.name for f in dataclasses.fields(FusionConfig)}
    opts = {k: val for k, val in result.config.fuse_options.items() if k in fields}
    layer = OrientationFusion(FusionConfig(**{**opts, "mode": "cross"}), limbs)
    lengths = imu_limb_lengths(b.skeleton, limbs, b.limb_lengths_mm)
    n = 0  # the one instant of ``b``
    hm = torch.from_numpy(np.ascontiguousarray(b.heatmaps[n:n + 1], dtype=np.float32))
    responses = per_view_responses(layer, hm, *result.rig.to_tensors(),
                                   b.heatmap_from_image[n:n + 1], b.limb_dirs[n:n + 1],
                                   lengths, view=v, joint=j)
    frame = next(read_frames(result.videos[v], int(result.frames[n_all, v]), 1))
    h, w = b.heatmaps.shape[-2:]
    crop = heatmap_crop(frame, b.heatmap_from_image[n, v], (w, h))
    names = list(result.rig.names)
    name = b.skeleton.joint_names[j]
    fig = plot_fusion_on_frame(
        crop, b.heatmaps[n, v, j], best.fused[n, v, j], responses, name, names, v,
        f"ORN fusion on a real frame: {names[v]} frame {int(result.frames[n_all, v])}, joint "
        f"{name} (blue o: argmax)")
    return os.fspath(write_bytes(path, figure_png(fig)))
