r"""Multi-view triangulation: DLT, confidence-weighted DLT and RANSAC over views.

Conventions (docs/design.md; the projection is :mod:`imupose.geometry.camera`'s)::

    x_cam = R x_world + t,  (x', y') = undistorted normalised coords of pixel (u, v)
    P_v = [R_v | t_v]                       3x4 normalised projection of view v
    a_v1 = w_v (x' P_v[2] - P_v[0])         two DLT rows per view, w_v = confidence
    a_v2 = w_v (y' P_v[2] - P_v[1])         of view v (1 without)
    X = argmin sum_v |a_v (X, 1)|^2         linear least squares over X (mm), via SVD

Pixels are undistorted through :func:`~imupose.geometry.camera.pixel_to_normalized`
first, so the linear system is exact for noise-free input. The residual ``a_v (X, 1)``
is the camera depth times the normalised reprojection error, the same in any world frame;
the world is still shifted to the mean camera centre and scaled by the rig's radius
before the SVD so that float64 rounding stays at ~1e-9 mm for rigs metres across.

A view takes part in a point's solve when its pixel is finite and its confidence is
finite and > 0; points seen by fewer than two such views come out NaN. Two conditions
then guard every solve (:func:`checked_solve`), because the DLT is blind to both:

* **cheirality**: the point must lie in front of every view used (camera depth > 0).
  Views that see the solution behind them are excluded and the point re-solved (a
  camera turned away from the subject, a mislabelled view); fewer than two left: NaN.
* **ray angle**: the largest angle between the rays of the views used (camera centre ->
  point) must reach ``min_ray_angle_deg`` (default 2 deg). Below it the depth along the
  rays is unconstrained (two cameras a few mm apart put a joint metres off): NaN.

Why a point is NaN comes back as a :data:`imupose.dropped.DROP_REASONS` code with
``return_diagnostics=True``, with the views excluded for cheirality.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch

from imupose._batch import flatten_batch, unflatten_batch
from imupose.dropped import BEHIND_CAMERA, RAY_ANGLE, TOO_FEW_VIEWS, VIEWS_DISAGREE
from imupose.errors import ShapeError, check_shape
from imupose.geometry.camera import numpy_compatible, pixel_to_normalized, project_points

# SVDs run on blocks of this many points to bound memory for long sequences.
_SVD_BLOCK = 1 << 16
# Smallest angle between the rays of two views that fixes a point's depth (see module doc).
MIN_RAY_ANGLE_DEG = 2.0


# --------------------------------------------------------------------------- helpers


def _check_inputs(points_2d, K, dist, R, t, confidence):
    if points_2d.ndim < 3:
        raise ShapeError(f"points_2d: expected shape (..., V, P, 2), got {tuple(points_2d.shape)}")
    check_shape("points_2d", points_2d, (..., "V", "P", 2))
    V = points_2d.shape[-3]
    check_shape("K", K, (..., V, 3, 3))
    check_shape("dist", dist, (..., V, 5))
    check_shape("R", R, (..., V, 3, 3))
    check_shape("t", t, (..., V, 3))
    if confidence is not None and tuple(confidence.shape) != tuple(points_2d.shape[:-1]):
        raise ShapeError(
            f"confidence: expected shape {tuple(points_2d.shape[:-1])} (..., V, P), "
            f"got {tuple(confidence.shape)}"
        )


def _view_weights(points_2d: torch.Tensor, confidence: torch.Tensor | None) -> torch.Tensor:
    """``(..., V, P)`` float64 weights: 0 for missing views, else the confidence (or 1)."""
    finite = torch.isfinite(points_2d).all(dim=-1)  # (..., V, P)
    if confidence is None:
        return finite.to(torch.float64)
    c = confidence.to(torch.float64)
    ok = finite & torch.isfinite(c) & (c > 0)
    return torch.where(ok, c, torch.zeros_like(c))


def _conditioned_projections(
    R: torch.Tensor, t: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Normalised projection matrices in a conditioned world frame.

    With ``X_world = s X' + c`` (``c`` mean camera centre, ``s`` rig radius):
    ``[R | t] (s X' + c, 1) = s [R | (R c + t) / s] (X', 1)``.

    Args:
        R: ``(..., V, 3, 3)``, t: ``(..., V, 3)`` float64.
    Returns:
        ``P`` ``(..., V, 3, 4)``, ``c`` ``(..., 3)``, ``s`` ``(..., 1)``.
    """
    centres = -(R.transpose(-1, -2) @ t.unsqueeze(-1)).squeeze(-1)  # (..., V, 3)
    c = centres.mean(dim=-2)  # (..., 3)
    s = (centres - c.unsqueeze(-2)).norm(dim=-1).mean(dim=-1, keepdim=True)  # (..., 1)
    s = torch.clamp(s, min=1.0)  # single-centre rigs (all cameras at one point) stay finite
    t_c = ((R @ c.unsqueeze(-2).unsqueeze(-1)).squeeze(-1) + t) / s.unsqueeze(-1)  # (..., V, 3)
    return torch.cat((R, t_c.unsqueeze(-1)), dim=-1), c, s


def _dlt_solve(
    xy: torch.Tensor, P: torch.Tensor, weights: torch.Tensor, c: torch.Tensor, s: torch.Tensor
) -> torch.Tensor:
    """Weighted linear least-squares DLT for a flat batch, solved through an SVD.

    Minimises ``sum_v w_v^2 |A_v[:, :3] X' + A_v[:, 3]|^2`` over the inhomogeneous
    ``X'``. Unlike the unit-norm homogeneous solution this one does not depend on the
    choice of world frame or units (the residuals are the same function of the point in
    any similar frame), so conditioning only changes rounding.

    Args:
        xy: ``(B, V, P, 2)`` undistorted normalised coordinates (finite where weight > 0).
        P: ``(B or 1, V, 3, 4)`` conditioned projections; c: ``(B or 1, 3)``;
            s: ``(B or 1, 1)``.
        weights: ``(B, V, P)`` float64, 0 = view ignored.
    Returns:
        ``(B, P, 3)`` world points, NaN where fewer than two views have weight > 0 or the
        rays are (numerically) parallel.
    """
    B, V, Np, _ = xy.shape
    xy = torch.where(weights.unsqueeze(-1) > 0, xy, torch.zeros_like(xy))
    P3 = P[:, :, None, 2:3, :]  # (B, V, 1, 1, 4)
    P12 = P[:, :, None, 0:2, :]  # (B, V, 1, 2, 4)
    A = (xy.unsqueeze(-1) * P3 - P12) * weights[..., None, None]  # (B, V, P, 2, 4)
    A = A.permute(0, 2, 1, 3, 4).reshape(B * Np, 2 * V, 4)  # (B*P, 2V, 4)
    if 2 * V < 3:  # the SVD of the (2V, 3) block needs at least 3 rows
        A = torch.cat((A, A.new_zeros(B * Np, 3 - 2 * V, 4)), dim=1)
    X = torch.empty(B * Np, 3, dtype=A.dtype, device=A.device)
    rank_ok = torch.empty(B * Np, dtype=torch.bool, device=A.device)
    for i in range(0, B * Np, _SVD_BLOCK):
        block = A[i : i + _SVD_BLOCK]  # (b, 2V, 4)
        # Each system scaled to unit norm: the solution is unchanged, tiny weights stay finite.
        block = block / block[..., :3].flatten(1).norm(dim=1).clamp(min=1e-300)[:, None, None]
        U, S, Vh = torch.linalg.svd(block[..., :3], full_matrices=False)  # (b,2V,3),(b,3),(b,3,3)
        rank_ok[i : i + _SVD_BLOCK] = S[:, 2] > 1e-12 * S[:, 0]
        S_inv = torch.where(S > 0, 1.0 / S, torch.zeros_like(S))
        rhs = (U.transpose(-1, -2) @ block[..., 3:]).squeeze(-1) * S_inv  # (b, 3)
        X[i : i + _SVD_BLOCK] = -(Vh.transpose(-1, -2) @ rhs.unsqueeze(-1)).squeeze(-1)
    X = X.reshape(B, Np, 3) * s.unsqueeze(-1) + c.unsqueeze(-2)  # (B, P, 3)
    enough = ((weights > 0).sum(dim=1) >= 2) & rank_ok.reshape(B, Np)  # (B, P)
    return torch.where(enough.unsqueeze(-1), X, torch.full_like(X, float("nan")))


def _dlt_hypotheses(
    xy: torch.Tensor, P: torch.Tensor, weights: torch.Tensor, c: torch.Tensor, s: torch.Tensor
) -> torch.Tensor:
    """The same least-squares DLT through its 3x3 normal equations (Cholesky).

    ~8x faster than the SVD on CPU and accurate to ~cond(A)^2 eps, plenty to score RANSAC
    hypotheses; final answers always come from :func:`_dlt_solve`. Shapes as there.
    """
    B, V, Np, _ = xy.shape
    xy = torch.where(weights.unsqueeze(-1) > 0, xy, torch.zeros_like(xy))
    A = (xy.unsqueeze(-1) * P[:, :, None, 2:3, :] - P[:, :, None, 0:2, :])  # (B, V, P, 2, 4)
    A = A * weights[..., None, None]
    A = A.permute(0, 2, 1, 3, 4).reshape(B, Np, 2 * V, 4)  # (B, P, 2V, 4)
    A3, a4 = A[..., :3], A[..., 3:]
    M = A3.transpose(-1, -2) @ A3  # (B, P, 3, 3)
    scale = M.diagonal(dim1=-2, dim2=-1).sum(-1).clamp(min=1e-300)[..., None, None]
    L, info = torch.linalg.cholesky_ex(M / scale)
    X = -torch.cholesky_solve(A3.transpose(-1, -2) @ a4 / scale, L).squeeze(-1)  # (B, P, 3)
    X = X * s.unsqueeze(-1) + c.unsqueeze(-2)
    ok = (info == 0) & ((weights > 0).sum(dim=1) >= 2)
    return torch.where(ok.unsqueeze(-1), X, torch.full_like(X, float("nan")))


class _Problem:
    """Inputs of one triangulation, flattened to ``B`` leading items and float64."""

    def __init__(self, points_2d, K, dist, R, t, confidence):
        _check_inputs(points_2d, K, dist, R, t, confidence)
        self.out_dtype = points_2d.dtype if points_2d.is_floating_point() else torch.float64
        f64 = dict(dtype=torch.float64, device=points_2d.device)
        pts, self.batch_shape = flatten_batch(points_2d.to(**f64), 3)  # (B, V, P, 2)
        self.pixels = pts
        weights = _view_weights(points_2d, confidence)
        self.weights = flatten_batch(weights, 2)[0]  # (B, V, P)
        self.B = pts.shape[0]
        cams = [x.to(**f64) for x in (K, dist, R, t)]
        trailing = (2, 1, 2, 1)
        if all(x.ndim == n + 1 for x, n in zip(cams, trailing)):
            # One rig for the whole batch: keep a batch dim of 1 and let it broadcast.
            cams = [x.unsqueeze(0) for x in cams]
        else:
            cams = [
                x.expand(self.batch_shape + tuple(x.shape[x.ndim - n - 1:]))
                .reshape((self.B,) + tuple(x.shape[x.ndim - n - 1:]))
                for x, n in zip(cams, trailing)
            ]  # each (B, V, ...)
        self.K, self.dist, self.R, self.t = cams
        self.xy = pixel_to_normalized(pts, self.K, self.dist)  # (B, V, P, 2)
        self.P, self.c, self.s = _conditioned_projections(self.R, self.t)

    def solve(self, weights: torch.Tensor) -> torch.Tensor:
        return _dlt_solve(self.xy, self.P, weights, self.c, self.s)  # (B, P, 3)

    def hypothesis(self, views: list[int]) -> torch.Tensor:
        """``(B, P, 3)`` fast DLT from ``views`` only (the other views' rows are not built)."""
        idx = torch.tensor(views, device=self.xy.device)
        return _dlt_hypotheses(self.xy[:, idx], self.P[:, idx], self.weights[:, idx],
                               self.c, self.s)

    def errors(self, X: torch.Tensor) -> torch.Tensor:
        """``(B, V, P)`` pixel reprojection errors of ``X`` ``(B, P, 3)``, NaN if unseen."""
        uv = project_points(X.unsqueeze(1), self.K, self.dist, self.R, self.t)  # (B, V, P, 2)
        return (uv - self.pixels).norm(dim=-1)

    def depths(self, X: torch.Tensor) -> torch.Tensor:
        """``(B, V, P)`` camera-frame depth (mm) of ``X`` ``(B, P, 3)`` in every view."""
        cam = X.unsqueeze(1) @ self.R.transpose(-1, -2) + self.t.unsqueeze(-2)  # (B, V, P, 3)
        return cam[..., 2]

    def max_ray_angle_deg(self, used: torch.Tensor) -> torch.Tensor:
        """``(B, P)`` largest angle (deg) between the viewing rays of the ``used``
        ``(B, V, P)`` views (0 with fewer than two). The rays are the pixels' own
        (``R^T (x', y', 1)``), so the condition needs no solution."""
        xy1 = torch.cat((self.xy, torch.ones_like(self.xy[..., :1])), dim=-1)  # (B, V, P, 3)
        rays = xy1 @ self.R  # row-vector form of R^T (x', y', 1): (B, V, P, 3)
        rays = rays / rays.norm(dim=-1, keepdim=True).clamp(min=1e-300)
        rays = torch.where(used.unsqueeze(-1), rays, torch.zeros_like(rays))  # NaN-free
        min_cos = torch.ones(used.shape[0], used.shape[2], dtype=rays.dtype,
                             device=rays.device)
        for i in range(rays.shape[1]):  # one view against all: (B, V, P), never V x V
            cos = (rays[:, i : i + 1] * rays).sum(-1).clamp(-1.0, 1.0)
            pair = used[:, i : i + 1] & used
            pair[:, i] = False
            cos = torch.where(pair, cos, torch.ones_like(cos))
            min_cos = torch.minimum(min_cos, cos.amin(dim=1))
        return torch.rad2deg(torch.arccos(min_cos))

    def output(self, X: torch.Tensor) -> torch.Tensor:
        return unflatten_batch(X, self.batch_shape).to(self.out_dtype)


def checked_solve(
    problem: _Problem, weights: torch.Tensor, min_ray_angle_deg: float = MIN_RAY_ANGLE_DEG
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Weighted DLT with the cheirality and ray-angle conditions of the module doc.

    Points whose viewing rays are all within ``min_ray_angle_deg`` of each other are not
    solved. Otherwise views that see the solution at depth <= 0 are dropped and the point
    re-solved until none is left behind (at most ``V`` rounds: each drops a view or
    stops), and the rays of the views left are checked again.

    Args:
        weights: ``(B, V, P)`` view weights, 0 = not used.
    Returns:
        ``X`` ``(B, P, 3)`` (NaN where the conditions fail), ``reason`` ``(B, P)`` int8
        (:mod:`imupose.dropped` codes, 0 = estimated) and ``behind`` ``(B, V, P)`` bool
        (views excluded by cheirality).
    """
    check_angle = min_ray_angle_deg > 0
    seen = (weights > 0).sum(dim=1) >= 2  # (B, P)
    narrow = torch.zeros_like(seen)
    if check_angle:
        narrow = seen & (problem.max_ray_angle_deg(weights > 0) < min_ray_angle_deg)
    w = torch.where(narrow.unsqueeze(1), torch.zeros_like(weights), weights)
    behind = torch.zeros_like(w, dtype=torch.bool)
    X = _dlt_solve(problem.xy, problem.P, w, problem.c, problem.s)
    for _ in range(w.shape[1]):
        solved = torch.isfinite(X).all(-1).unsqueeze(1)  # (B, 1, P)
        new = (w > 0) & solved & ~(problem.depths(X) > 0)  # (B, V, P)
        if not bool(new.any()):
            break
        behind = behind | new
        w = torch.where(new, torch.zeros_like(w), w)
        X = _dlt_solve(problem.xy, problem.P, w, problem.c, problem.s)
    if check_angle and bool(behind.any()):  # fewer views: their rays may be too close
        left = torch.isfinite(X).all(-1) & behind.any(dim=1)
        narrow = narrow | (left & (problem.max_ray_angle_deg(w > 0) < min_ray_angle_deg))
    X = torch.where(narrow.unsqueeze(-1), torch.full_like(X, float("nan")), X)
    unsolved = ~torch.isfinite(X).all(-1)
    code = torch.full_like(unsolved, 0, dtype=torch.int8)
    code = torch.where(unsolved, torch.tensor(TOO_FEW_VIEWS, dtype=torch.int8), code)
    code = torch.where(unsolved & seen & behind.any(dim=1),
                       torch.tensor(BEHIND_CAMERA, dtype=torch.int8), code)
    code = torch.where(narrow, torch.tensor(RAY_ANGLE, dtype=torch.int8), code)
    return X, code, behind


# --------------------------------------------------------------------------- public


@numpy_compatible
def triangulate(
    points_2d: torch.Tensor,
    K: torch.Tensor,
    dist: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    confidence: torch.Tensor | None = None,
    min_ray_angle_deg: float = MIN_RAY_ANGLE_DEG,
    return_diagnostics: bool = False,
):
    """Linear (DLT) triangulation, confidence-weighted when ``confidence`` is given, with
    the cheirality and ray-angle conditions of the module doc.

    Args:
        points_2d: ``(..., V, P, 2)`` distorted image pixels ``(x, y)``; NaN = missing.
        K: ``(..., V, 3, 3)``; dist: ``(..., V, 5)`` ``(k1, k2, p1, p2, k3)``;
            R: ``(..., V, 3, 3)`` world -> camera; t: ``(..., V, 3)`` mm. Leading dims,
            if any, broadcast against those of ``points_2d``.
        confidence: optional ``(..., V, P)`` non-negative weights; 0 or NaN drops a view.
        min_ray_angle_deg: ray-angle condition (0 disables it).
        return_diagnostics: return ``(X, reason, behind)``: ``reason`` ``(..., P)`` int8
            (:data:`imupose.dropped.DROP_REASONS` codes) and ``behind`` ``(..., V, P)``
            bool (views excluded because the point is behind them).
    Returns:
        ``(..., P, 3)`` world points in mm, dtype of ``points_2d``; NaN where fewer than
        two views remain or the rays are too close to parallel.
    """
    problem = _Problem(points_2d, K, dist, R, t, confidence)
    X, reason, behind = checked_solve(problem, problem.weights, min_ray_angle_deg)
    if return_diagnostics:
        return (problem.output(X), *_diagnostics(problem, reason, behind))
    return problem.output(X)


def _diagnostics(problem: _Problem, reason: torch.Tensor, behind: torch.Tensor):
    return (unflatten_batch(reason, problem.batch_shape),
            unflatten_batch(behind, problem.batch_shape))


@numpy_compatible
def reprojection_error(
    points_3d: torch.Tensor,
    points_2d: torch.Tensor,
    K: torch.Tensor,
    dist: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
) -> torch.Tensor:
    """Pixel distance between ``points_3d`` projected into every view and ``points_2d``.

    Args:
        points_3d: ``(..., P, 3)`` world mm. points_2d: ``(..., V, P, 2)`` image pixels.
        K, dist, R, t: the rig as in :func:`triangulate`.
    Returns:
        ``(..., V, P)`` errors in pixels; NaN where the 2D point is missing, the 3D point
        is NaN or behind the camera.
    """
    check_shape("points_3d", points_3d, (..., "P", 3))
    uv = project_points(points_3d.unsqueeze(-3), K, dist, R, t)  # (..., V, P, 2)
    return (uv - points_2d).norm(dim=-1)


def _view_subsets(V: int, subset_size: int, max_subsets: int, seed: int) -> list[tuple]:
    subsets = list(itertools.combinations(range(V), subset_size))
    if len(subsets) > max_subsets:
        rng = np.random.default_rng(seed)
        keep = rng.choice(len(subsets), size=max_subsets, replace=False)
        subsets = [subsets[i] for i in sorted(keep)]
    return subsets


@numpy_compatible
def triangulate_ransac(
    points_2d: torch.Tensor,
    K: torch.Tensor,
    dist: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    confidence: torch.Tensor | None = None,
    threshold_px: float = 10.0,
    subset_size: int = 2,
    max_subsets: int = 100,
    refine_iterations: int = 2,
    seed: int = 0,
    return_inliers: bool = False,
    min_ray_angle_deg: float = MIN_RAY_ANGLE_DEG,
    return_diagnostics: bool = False,
):
    """RANSAC over views: hypothesise from view subsets, keep the best, refit on inliers.

    Every subset of ``subset_size`` views (a seeded random sample of ``max_subsets`` of
    them when there are more) is triangulated for all points at once (from that subset's
    rows only, through the normal equations); a view is an inlier
    of a hypothesis when it reprojects within ``threshold_px`` image pixels (and in front
    of the camera). Per point the hypothesis with the most inliers wins (ties: the smaller
    summed inlier error); the point is then re-solved by the weighted SVD DLT of
    :func:`triangulate` on its inliers and the inlier set re-estimated
    ``refine_iterations`` times. With four views, two nearly opposite cameras leave a
    point near their common line almost unconstrained along it, and a noisy inlier view
    can then trade places with an outlier that fits as well: no inlier count resolves it.

    Args:
        points_2d, K, dist, R, t, confidence: as in :func:`triangulate`.
        threshold_px: inlier threshold in original-image pixels.
        subset_size: views per hypothesis (2 = pairs, 3 = triples).
        max_subsets: cap on the number of hypotheses per point (the default keeps every
            pair up to 14 views).
        seed: seed of the subset sample (only used when subsets are capped).
        return_inliers: also return the ``(..., V, P)`` bool inlier mask.
        min_ray_angle_deg, return_diagnostics: as in :func:`triangulate` (the final solve
            on the inliers is checked; ``reason`` is ``VIEWS_DISAGREE`` where two views
            have detections but no two agree).
    Returns:
        ``(..., P, 3)`` world points (NaN where fewer than two inlier views), then with
        ``return_inliers`` the inlier mask, with ``return_diagnostics`` ``reason`` and
        ``behind``.
    """
    if subset_size < 2:
        raise ShapeError(f"subset_size: expected >= 2, got {subset_size}")
    if max_subsets < 1:
        raise ShapeError(f"max_subsets: expected >= 1, got {max_subsets}")
    if not threshold_px > 0:
        raise ShapeError(f"threshold_px: expected > 0, got {threshold_px}")
    problem = _Problem(points_2d, K, dist, R, t, confidence)
    w = problem.weights  # (B, V, P)
    V = w.shape[1]
    valid = w > 0
    subsets = _view_subsets(V, min(subset_size, V), max_subsets, seed)

    best_count = torch.full(w.shape[::2], -1, dtype=torch.long, device=w.device)  # (B, P)
    best_cost = torch.full(w.shape[::2], float("inf"), dtype=w.dtype, device=w.device)
    best_inliers = torch.zeros_like(valid)  # (B, V, P)
    for subset in subsets:
        X = problem.hypothesis(list(subset))  # (B, P, 3)
        err = problem.errors(X)  # (B, V, P)
        inliers = valid & (err < threshold_px)
        count = inliers.sum(dim=1)  # (B, P)
        cost = torch.where(inliers, err, torch.zeros_like(err)).sum(dim=1)
        better = (count > best_count) | ((count == best_count) & (cost < best_cost))
        best_count = torch.where(better, count, best_count)
        best_cost = torch.where(better, cost, best_cost)
        best_inliers = torch.where(better.unsqueeze(1), inliers, best_inliers)

    inliers = best_inliers
    X = problem.solve(w * inliers)
    for _ in range(refine_iterations):
        refit = valid & (problem.errors(X) < threshold_px)
        # Keep the hypothesis' inliers where the refit would lose its support.
        keep = refit.sum(dim=1, keepdim=True) >= 2
        inliers = torch.where(keep, refit, inliers)
        X = problem.solve(w * inliers)
    X, reason, behind = checked_solve(problem, w * inliers, min_ray_angle_deg)
    inliers = inliers & ~behind
    disagree = (best_count < 2) & (valid.sum(dim=1) >= 2)  # (B, P)
    reason = torch.where(disagree, torch.tensor(VIEWS_DISAGREE, dtype=torch.int8), reason)
    out = (problem.output(X),)
    if return_inliers:
        out += (unflatten_batch(inliers, problem.batch_shape),)
    if return_diagnostics:
        out += _diagnostics(problem, reason, behind)
    return out[0] if len(out) == 1 else out


# --------------------------------------------------------------------------- oracle


def _triangulate_naive(points_2d, K, dist, R, t, confidence=None) -> np.ndarray:
    """Per-point loop reference of :func:`triangulate` (cv2 undistortion, numpy SVD).

    ``points_2d`` ``(V, P, 2)``, cameras ``(V, ...)``; returns ``(P, 3)``. For tests only.
    """
    import cv2

    points_2d = np.asarray(points_2d, dtype=np.float64)
    V, Np, _ = points_2d.shape
    conf = np.ones((V, Np)) if confidence is None else np.asarray(confidence, dtype=np.float64)
    out = np.full((Np, 3), np.nan)
    for p in range(Np):
        rows = []
        for v in range(V):
            uv = points_2d[v, p]
            if not (np.all(np.isfinite(uv)) and np.isfinite(conf[v, p]) and conf[v, p] > 0):
                continue
            xy = cv2.undistortPoints(
                uv.reshape(1, 1, 2), K[v], dist[v], None, None, None,
                (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-14),
            ).reshape(2)
            Pm = np.hstack((R[v], np.asarray(t[v]).reshape(3, 1)))
            rows.append(conf[v, p] * (xy[0] * Pm[2] - Pm[0]))
            rows.append(conf[v, p] * (xy[1] * Pm[2] - Pm[1]))
        if len(rows) < 4:
            continue
        A = np.asarray(rows)
        out[p] = np.linalg.lstsq(A[:, :3], -A[:, 3], rcond=None)[0]
    return out
