r"""Left/right label swaps of a 2D detector, fixed by multi-view consistency.

Real-image detectors (MediaPipe included) sometimes label a person's left leg as the
right one in a view -- most often in views from behind or from the side. A swapped view
is geometrically inconsistent with the others, so per instant and per limb group (legs:
hips, knees, ankles; arms: shoulders, elbows, wrists) every combination of "swap / keep"
over the ``V`` views is tried: the group's joints are triangulated from the relabelled
detections and scored by the truncated reprojection error

    score(c) = sum_{v, j: conf >= min_conf} min(|proj_v(X_j) - x_vj|, tau) + penalty |c|

where ``|c|`` is the number of swapped views, ``tau`` is ``tau_fraction`` (5 %) of the
person's size in the image (median over views of the larger side of the box around the
confident joints; about 40 px for a person 800 px tall) and ``penalty = tau / 4``.
Swapping *every* view gives the mirrored labelling with exactly the same geometric
error, so the penalty makes the majority of the views decide which labelling is the
person's left (and keeps views as detected when the evidence is weak). ``2^V``
combinations, batched over instants: fine for the few views of a lab; above
``max_views`` views the search is skipped.
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import torch

from imupose.geometry.rig import Rig
from imupose.geometry.triangulate import reprojection_error
from imupose.skeleton import Skeleton

GROUPS = {"legs": ("hip", "knee", "ankle"), "arms": ("shoulder", "elbow", "wrist")}


def group_pairs(skeleton: Skeleton, parts: tuple[str, ...]) -> list[tuple[int, int]]:
    """``(left, right)`` joint indices of ``parts`` (e.g. ``("hip", "knee")``)."""
    names = skeleton.joint_names
    return [(names.index("l" + p), names.index("r" + p)) for p in parts
            if "l" + p in names and "r" + p in names]


def find_swaps(joints_2d: np.ndarray, confidence: np.ndarray, rig: Rig,
               skeleton: Skeleton, min_confidence: float = 0.5, tau_fraction: float = 0.05,
               tau_px: float | None = None, penalty: float | None = None,
               max_views: int = 8) -> np.ndarray:
    """Which views to relabel, per instant and group.

    Args:
        joints_2d: ``(N, V, J, 2)`` image px; confidence ``(N, V, J)``.
        rig: the ``V`` cameras.
        tau_fraction: truncation of the reprojection error, relative to the person's size.
        tau_px: a fixed truncation in pixels instead.
        penalty: per swapped view (default ``tau / 4``).
    Returns:
        ``(N, V, G)`` bool, ``G = len(GROUPS)`` in :data:`GROUPS` order.
    """
    N, V = joints_2d.shape[:2]
    if tau_px is None:
        sure = np.where((confidence >= min_confidence)[..., None], joints_2d, np.nan)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN views
            extent = np.nanmax(sure, axis=2) - np.nanmin(sure, axis=2)  # (N, V, 2)
            size = np.nanmedian(extent.max(-1), axis=1)  # (N,)
        tau = tau_fraction * np.nan_to_num(size, nan=np.nanmedian(size) if
                                           np.isfinite(size).any() else 100.0)
    else:
        tau = np.full(N, float(tau_px))
    tau = np.maximum(tau, 1e-3)[:, None, None]  # (N, 1, 1)
    pen = tau[:, 0, 0] / 4 if penalty is None else np.full(N, float(penalty))
    swaps = np.zeros((N, V, len(GROUPS)), dtype=bool)
    if V > max_views or V < 2:
        return swaps
    # Instants are independent once tau is known: blocks keep the transients (2^V
    # triangulations of a block) bounded on long videos.
    for a in range(0, N, SWAP_BLOCK):
        b = slice(a, min(N, a + SWAP_BLOCK))
        swaps[b] = _block_swaps(joints_2d[b], confidence[b], rig, skeleton, min_confidence,
                                tau[b], pen[b])
    return swaps


SWAP_BLOCK = 4096  # instants searched at once


def _block_swaps(joints_2d, confidence, rig, skeleton, min_confidence, tau, pen):
    N, V = joints_2d.shape[:2]
    swaps = np.zeros((N, V, len(GROUPS)), dtype=bool)
    cameras = rig.to_tensors()  # (K, dist, R, t) float64
    combos = np.array(list(itertools.product((False, True), repeat=V)))  # (C, V)
    for g, parts in enumerate(GROUPS.values()):
        pairs = np.array(group_pairs(skeleton, parts)).reshape(-1, 2)
        if not len(pairs):
            continue
        idx = pairs.reshape(-1)  # (P,) left0, right0, left1, ...
        mirrored = pairs[:, ::-1].reshape(-1)
        x = joints_2d[:, :, idx]  # (N, V, P, 2)
        xm = joints_2d[:, :, mirrored]
        c = confidence[:, :, idx]
        cm = confidence[:, :, mirrored]
        scores = np.empty((len(combos), N))
        for k, combo in enumerate(combos):
            s = combo[None, :, None]  # (1, V, 1)
            pts = np.where(s[..., None], xm, x)  # (N, V, P, 2)
            conf = np.where(s, cm, c)  # (N, V, P)
            w = np.where(conf >= min_confidence, conf, 0.0)
            pts_t = torch.from_numpy(pts)
            X = rig.triangulate(pts_t, torch.from_numpy(w))  # (N, P, 3)
            err = reprojection_error(X, pts_t, *cameras).numpy()  # (N, V, P)
            err = np.where(np.isfinite(err), np.minimum(err, tau), tau)
            scores[k] = (err * (w > 0)).sum((1, 2)) + pen * combo.sum()
        best = scores.argmin(0)  # (N,)
        swaps[:, :, g] = combos[best]
    return swaps


def apply_swaps(array: np.ndarray, swaps: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Relabel the joint axis (axis 2) of ``array`` ``(N, V, J, ...)`` where ``swaps``
    ``(N, V, G)`` says so (a copy)."""
    out = array.copy()
    for g, parts in enumerate(GROUPS.values()):
        for left, right in group_pairs(skeleton, parts):
            m = swaps[:, :, g]  # (N, V)
            out[:, :, left][m] = array[:, :, right][m]
            out[:, :, right][m] = array[:, :, left][m]
    return out
