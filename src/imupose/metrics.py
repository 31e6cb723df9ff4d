r"""Pose metrics as the paper reports them: MPJPE, PA-MPJPE and PCKh (docs/design.md, "Metrics").

All functions take numpy (or anything ``np.asarray`` accepts), work in float64 and are
NaN-aware: a joint that is NaN in the ground truth or in the prediction is left out of
MPJPE means (count missing predictions with :func:`missing_predictions`; the evaluation
tables report them), while for PCKh a missing prediction of a known joint is "incorrect".

::

    MPJPE      = mean_j || pred_j - gt_j ||                       world frame, mm
    PA-MPJPE   = MPJPE after pred <- s R pred + T, fitted per frame (Umeyama 1991):
                 (s, R, T) = argmin sum_j ||s R p_j + T - g_j||^2, R proper (det R = +1)
    PCKh@t     = fraction of joints with || pred_2d - gt_2d || <= t * 300 mm * f / Z_root
                 (original-image pixels; f = (fx + fy) / 2, Z_root = camera depth of root)
"""

from __future__ import annotations

import numpy as np

from imupose.errors import ShapeError

HEAD_MM = 300.0  # the released evaluation's head length for PCKh
PCKH_THRESHOLDS = {"1/2": 1 / 2, "1/6": 1 / 6, "1/12": 1 / 12}  # 150, 50, 25 mm


def _pair(pred, gt, dim: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim < 2 or pred.shape[-1] != dim:
        raise ShapeError(
            f"{name}: expected pred and gt of the same shape (..., J, {dim}), "
            f"got {pred.shape} and {gt.shape}"
        )
    return pred, gt


def joint_errors(pred, gt) -> np.ndarray:
    """Per-joint Euclidean errors ``(..., J)`` of ``(..., J, D)`` poses (NaN where either is)."""
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape:
        raise ShapeError(f"joint_errors: pred {pred.shape} and gt {gt.shape} differ")
    return np.linalg.norm(pred - gt, axis=-1)


def _nanmean(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=np.float64)
    return float(np.nanmean(x)) if np.isfinite(x).any() else float("nan")


def _select(errors: np.ndarray, joints) -> np.ndarray:
    return errors if joints is None else errors[..., np.asarray(joints)]


def missing_predictions(pred, gt) -> int:
    """Number of joints known in ``gt`` but NaN in ``pred`` (both ``(..., J, D)``)."""
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    return int((np.isfinite(gt).all(-1) & ~np.isfinite(pred).all(-1)).sum())


def mpjpe(pred, gt, joints=None) -> float:
    """Mean per-joint position error, mm, over all frames and ``joints`` (default all).

    Args:
        pred, gt: ``(..., J, 3)`` world joints, mm.
        joints: optional joint indices (e.g. ``skeleton.group("six")``).
    Returns:
        The mean over joints finite in both (NaN if there are none).
    """
    pred, gt = _pair(pred, gt, 3, "mpjpe")
    return _nanmean(_select(joint_errors(pred, gt), joints))


def procrustes_align(pred, gt, scale: bool = True) -> np.ndarray:
    """Align each frame of ``pred`` to ``gt`` by a similarity (or rigid) transform.

    Args:
        pred, gt: ``(..., J, 3)``. Joints NaN in either are left out of the fit; frames
            with fewer than 3 such joints come out all NaN.
        scale: fit the scale ``s`` (similarity, PA-MPJPE) or fix ``s = 1`` (rigid).
    Returns:
        ``(..., J, 3)`` aligned ``s R pred + T`` with ``det R = +1`` (never a reflection).
    """
    pred, gt = _pair(pred, gt, 3, "procrustes_align")
    batch, J = pred.shape[:-2], pred.shape[-2]
    p = pred.reshape(-1, J, 3)  # (B, J, 3)
    g = gt.reshape(-1, J, 3)
    w = (np.isfinite(p).all(-1) & np.isfinite(g).all(-1)).astype(np.float64)  # (B, J)
    n = w.sum(-1)  # (B,)
    p0, g0 = np.where(w[..., None] > 0, p, 0.0), np.where(w[..., None] > 0, g, 0.0)
    safe_n = np.maximum(n, 1.0)[:, None]
    mu_p = (w[..., None] * p0).sum(1) / safe_n  # (B, 3)
    mu_g = (w[..., None] * g0).sum(1) / safe_n
    pc = (p0 - mu_p[:, None]) * w[..., None]  # (B, J, 3)
    gc = (g0 - mu_g[:, None]) * w[..., None]
    cov = np.einsum("bji,bjk->bik", gc, pc) / safe_n[..., None]  # (B, 3, 3) sum g p^T / n
    U, D, Vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    sign = np.where(sign == 0, 1.0, sign)
    S = np.ones((len(p), 3))
    S[:, 2] = sign  # flip the weakest axis instead of reflecting
    rot = np.einsum("bij,bj,bjk->bik", U, S, Vt)  # (B, 3, 3)
    if scale:
        var_p = (pc**2).sum((1, 2)) / safe_n[:, 0]
        s = (D * S).sum(-1) / np.where(var_p > 0, var_p, 1.0)
    else:
        s = np.ones(len(p))
    T = mu_g - s[:, None] * np.einsum("bij,bj->bi", rot, mu_p)
    aligned = s[:, None, None] * np.einsum("bij,bkj->bki", rot, p) + T[:, None]  # (B, J, 3)
    aligned[n < 3] = np.nan
    return aligned.reshape(batch + (J, 3))


def pa_joint_errors(pred, gt) -> np.ndarray:
    """Per-joint errors ``(..., J)`` after per-frame similarity Procrustes alignment."""
    pred, gt = _pair(pred, gt, 3, "pa_joint_errors")
    return joint_errors(procrustes_align(pred, gt), gt)


def pa_mpjpe(pred, gt, joints=None) -> float:
    """MPJPE after per-frame similarity alignment (alignment fitted on all known joints)."""
    pred, gt = _pair(pred, gt, 3, "pa_mpjpe")
    return _nanmean(_select(pa_joint_errors(pred, gt), joints))


def pckh_threshold_px(root_3d, K, R, t, threshold: float, head_mm: float = HEAD_MM):
    """PCKh radius in original-image pixels: ``threshold * head_mm * f / Z_root``.

    Args:
        root_3d: ``(N, 3)`` ground-truth root, world mm.
        K: ``(V, 3, 3)``; R: ``(V, 3, 3)``; t: ``(V, 3)``.
        threshold: ``t`` of PCKh@t (1/2, 1/6, 1/12 -> 150, 50, 25 mm).
    Returns:
        ``(N, V)`` radii in pixels (NaN where the root is unknown or behind the camera).
    """
    root_3d = np.asarray(root_3d, dtype=np.float64)
    K, R, t = (np.asarray(a, dtype=np.float64) for a in (K, R, t))
    if root_3d.ndim != 2 or root_3d.shape[-1] != 3 or K.shape[-2:] != (3, 3):
        raise ShapeError(f"pckh_threshold_px: root_3d (N, 3), K (V, 3, 3); got "
                         f"{root_3d.shape}, {K.shape}")
    z = np.einsum("vk,nk->nv", R[:, 2], root_3d) + t[None, :, 2]  # (N, V) camera depth
    f = 0.5 * (K[:, 0, 0] + K[:, 1, 1])  # (V,)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(z > 0, threshold * head_mm * f[None] / z, np.nan)


def pckh_correct(pred_2d, gt_2d, threshold_px, visible=None) -> np.ndarray:
    """Per-joint PCKh outcome ``(..., J)``: 1.0 correct, 0.0 wrong (or not predicted),
    NaN where the ground truth is unknown or (with ``visible``) not visible.

    Args:
        pred_2d, gt_2d: ``(..., J, 2)`` original-image pixels.
        threshold_px: radius broadcastable to ``(..., J)``, e.g. ``(N, V, 1)``.
        visible: optional bool ``(..., J)``.
    """
    pred_2d, gt_2d = _pair(pred_2d, gt_2d, 2, "pckh")
    err = joint_errors(pred_2d, gt_2d)
    with np.errstate(invalid="ignore"):
        ok = (err <= np.asarray(threshold_px, dtype=np.float64)).astype(np.float64)
    known = np.isfinite(gt_2d).all(-1) & np.isfinite(np.broadcast_to(threshold_px, err.shape))
    if visible is not None:
        known &= np.asarray(visible, dtype=bool)
    return np.where(known, ok, np.nan)


def pckh(pred_2d, gt_2d, threshold_px, visible=None, joints=None) -> float:
    """PCKh as a fraction in ``[0, 1]`` over all frames, views and ``joints``."""
    return _nanmean(_select(pckh_correct(pred_2d, gt_2d, threshold_px, visible), joints))
