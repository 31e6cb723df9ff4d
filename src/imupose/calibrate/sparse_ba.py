r"""Sparse bundle adjustment of cameras and 3D points from normalised observations.

Cameras are ``x_cam = R x + t`` (any length unit); observations are undistorted normalised
coordinates ``(x', y')`` (the intrinsics fixed and taken out beforehand), so a residual is
``sqrt(w) * f * (project(R X + t) - (x', y'))``: pixels of the undistorted image. Rotations
are Rodrigues vectors; one camera stays fixed (the gauge's rotation and translation; the
scale is free and fixed afterwards by the caller). ``scipy.optimize.least_squares`` (``trf``,
``lsmr``) with the Jacobian's sparsity pattern: each residual pair depends on its camera's 6
and its point's 3 parameters, so finite differences need ~10 residual evaluations per
Jacobian.
"""

from __future__ import annotations

import numpy as np
from tqdm.auto import tqdm


def rodrigues(rvecs: np.ndarray) -> np.ndarray:
    """``(N, 3)`` rotation vectors -> ``(N, 3, 3)`` matrices (angle = norm, axis = direction)."""
    rvecs = np.asarray(rvecs, dtype=np.float64)
    theta = np.linalg.norm(rvecs, axis=-1)[:, None, None]  # (N, 1, 1)
    k = rvecs / np.maximum(theta[:, :, 0], 1e-300)
    Kx = np.zeros((len(rvecs), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx = Kx - Kx.transpose(0, 2, 1)
    # Small angles: sin(x)/x and (1-cos x)/x^2 series keep the map smooth for the
    # finite-difference Jacobian near the identity.
    small = theta < 1e-8
    s = np.where(small, theta, np.sin(theta))
    c = np.where(small, theta**2 / 2, 1 - np.cos(theta))
    return np.eye(3) + s * Kx + c * (Kx @ Kx)


def rotation_to_rvec(R: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotations -> ``(N, 3)`` rotation vectors (OpenCV's Rodrigues)."""
    import cv2

    return np.stack([cv2.Rodrigues(np.asarray(r, dtype=np.float64))[0][:, 0] for r in R])


def triangulate_normalized(xy: np.ndarray, w: np.ndarray, R: np.ndarray,
                           t: np.ndarray) -> np.ndarray:
    """Weighted DLT of normalised observations.

    Args:
        xy: ``(V, P, 2)`` undistorted normalised coordinates. w: ``(V, P)`` weights
            (0 = not seen). R: ``(V, 3, 3)``, t: ``(V, 3)`` (any units).
    Returns:
        ``(P, 3)``; NaN where fewer than two views have weight, or where the point falls
        behind a camera that sees it.
    """
    V, P = w.shape
    Pm = np.concatenate((R, t[:, :, None]), axis=2)  # (V, 3, 4)
    x = np.nan_to_num(xy)
    rows = np.stack((x[..., 0:1] * Pm[:, None, 2] - Pm[:, None, 0],
                     x[..., 1:2] * Pm[:, None, 2] - Pm[:, None, 1]), axis=2)  # (V, P, 2, 4)
    rows = rows * w[:, :, None, None]
    A = rows.transpose(1, 0, 2, 3).reshape(P, 2 * V, 4)
    X = np.full((P, 3), np.nan)
    ok = (w > 0).sum(0) >= 2
    if ok.any():
        _, _, Vt = np.linalg.svd(A[ok])
        h = Vt[:, -1]  # (P_ok, 4)
        with np.errstate(divide="ignore", invalid="ignore"):
            X[ok] = h[:, :3] / h[:, 3:4]
    depth = np.einsum("vij,pj->vpi", R, np.nan_to_num(X))[..., 2] + t[:, None, 2]  # (V, P)
    behind = ((depth <= 0) & (w > 0)).any(0)
    X[behind] = np.nan
    return X


def _sparsity(obs_v, obs_p, V, n_points, fixed):
    from scipy.sparse import lil_matrix

    cam_col = np.full(V, -1)
    free = [v for v in range(V) if v != fixed]
    cam_col[free] = 6 * np.arange(len(free))
    n_cam = 6 * len(free)
    N = len(obs_v)
    A = lil_matrix((2 * N, n_cam + 3 * n_points), dtype=np.int8)
    rows = np.arange(N)
    for k in range(2):
        for i in range(3):
            A[2 * rows + k, n_cam + 3 * obs_p + i] = 1
        has = cam_col[obs_v] >= 0
        for i in range(6):
            A[2 * rows[has] + k, cam_col[obs_v[has]] + i] = 1
    return A.tocsr(), cam_col, n_cam


def bundle_adjust(R, t, X, obs_v, obs_p, obs_xy, obs_w, f, fixed, loss, loss_scale_px,
                   max_nfev, progress, desc, ftol=1e-6):
    """Refine cameras ``R, t`` ``(V, ...)`` and points ``X`` ``(n_points, 3)`` (step 4)."""
    from scipy.optimize import least_squares

    V = len(R)
    A, cam_col, n_cam = _sparsity(obs_v, obs_p, V, len(X), fixed)
    rvec = rotation_to_rvec(R)
    free = [v for v in range(V) if v != fixed]
    x0 = np.concatenate((np.concatenate((rvec[free], t[free]), 1).ravel(), X.ravel()))
    sqrt_w = np.sqrt(obs_w)[:, None] * f[obs_v]  # (N, 2): pixels per normalised unit

    def unpack(x):
        rv, tt = rvec.copy(), t.copy()
        cams = x[:n_cam].reshape(-1, 6)
        rv[free], tt[free] = cams[:, :3], cams[:, 3:]
        return rodrigues(rv), tt, x[n_cam:].reshape(-1, 3)

    def residuals(x):
        Rs, ts, Xs = unpack(x)
        Xc = np.einsum("nij,nj->ni", Rs[obs_v], Xs[obs_p]) + ts[obs_v]
        proj = Xc[:, :2] / Xc[:, 2:3]
        return ((proj - obs_xy) * sqrt_w).ravel()

    bar = tqdm(desc=desc, unit="iter", disable=not progress, leave=False)

    def callback(intermediate_result):
        bar.update(1)
        bar.set_postfix(cost=f"{intermediate_result.fun @ intermediate_result.fun / 2:.4g}")

    try:
        res = least_squares(residuals, x0, jac_sparsity=A, method="trf", loss=loss,
                            f_scale=loss_scale_px, x_scale="jac", tr_solver="lsmr",
                            ftol=ftol, max_nfev=max_nfev, callback=callback)
    finally:
        bar.close()
    return (*unpack(res.x), res.nfev)


def observation_errors_px(R, t, X, obs_v, obs_p, obs_xy, f):
    """``(N,)`` undistorted reprojection error, pixels (normalised error x focal length)."""
    Xc = np.einsum("nij,nj->ni", R[obs_v], X[obs_p]) + t[obs_v]
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.linalg.norm((Xc[:, :2] / Xc[:, 2:3] - obs_xy) * f[obs_v], axis=-1)
    return np.where(Xc[:, 2] > 0, err, np.inf)
