r"""Symmetric positive definite pentadiagonal systems, many right-hand sides at once.

The heading smoother (:mod:`imupose.imu.heading_smoother`) solves, per sensor, a
``(2F, 2F)`` system whose off-diagonals are the same for every sensor and whose diagonal
differs (each sensor's evidence). One call of :func:`solve_pentadiagonal` solves all the
columns: a banded Cholesky ``A = L L^T`` (bandwidth 2) and the two triangular sweeps,
compiled with numba, one pass over the rows for all columns together. Without numba each
column goes through :func:`scipy.linalg.solveh_banded` (LAPACK ``pbsv``, the same
factorisation; on a 10-minute recording its per-call overhead made it half of the
calibration's time).
"""

from __future__ import annotations

import numpy as np

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is a core dependency
    njit = None


def _solve_naive(diag: np.ndarray, d1: np.ndarray, d2: np.ndarray,
                 rhs: np.ndarray) -> np.ndarray:
    """Reference: :func:`scipy.linalg.solveh_banded` column by column."""
    from scipy.linalg import solveh_banded

    n, G = diag.shape
    out = np.empty((n, G))
    ab = np.zeros((3, n))
    ab[1, 1:] = d1
    ab[0, 2:] = d2
    for g in range(G):
        ab[2] = diag[:, g]
        out[:, g] = solveh_banded(ab, rhs[:, g])
    return out


def _kernel(diag, d1, d2, b):  # pragma: no cover - compiled
    n, G = diag.shape
    l0 = np.empty((n, G))
    l1 = np.zeros((n, G))
    l2 = np.zeros((n, G))
    y = np.empty((n, G))
    for i in range(n):
        for g in range(G):
            a2 = d2[i - 2] / l0[i - 2, g] if i >= 2 else 0.0
            a1 = (d1[i - 1] - a2 * l1[i - 1, g]) / l0[i - 1, g] if i >= 1 else 0.0
            l2[i, g] = a2
            l1[i, g] = a1
            l0[i, g] = np.sqrt(diag[i, g] - a1 * a1 - a2 * a2)
            v = b[i, g]
            if i >= 1:
                v -= a1 * y[i - 1, g]
            if i >= 2:
                v -= a2 * y[i - 2, g]
            y[i, g] = v / l0[i, g]
    x = np.empty((n, G))
    for i in range(n - 1, -1, -1):
        for g in range(G):
            v = y[i, g]
            if i + 1 < n:
                v -= l1[i + 1, g] * x[i + 1, g]
            if i + 2 < n:
                v -= l2[i + 2, g] * x[i + 2, g]
            x[i, g] = v / l0[i, g]
    return x


_compiled = njit(cache=True, nogil=True)(_kernel) if njit is not None else None


def solve_pentadiagonal(diag: np.ndarray, d1: np.ndarray, d2: np.ndarray,
                        rhs: np.ndarray) -> np.ndarray:
    """Solve ``A x = rhs`` for each column of a symmetric positive definite pentadiagonal
    ``A``: ``diag`` ``(n, G)`` its diagonal per column, ``d1`` ``(n-1,)`` and ``d2``
    ``(n-2,)`` its first and second super-diagonals (shared), ``rhs`` ``(n, G)``.

    Returns:
        ``(n, G)``; NaN where a column's matrix is not positive definite.
    """
    diag = np.ascontiguousarray(diag, dtype=np.float64)
    rhs = np.ascontiguousarray(rhs, dtype=np.float64)
    d1 = np.ascontiguousarray(d1, dtype=np.float64)
    d2 = np.ascontiguousarray(d2, dtype=np.float64)
    n = diag.shape[0]
    if diag.ndim != 2 or rhs.shape != diag.shape or d1.shape != (max(n - 1, 0),) \
            or d2.shape != (max(n - 2, 0),):
        raise ValueError(f"solve_pentadiagonal: shapes diag {diag.shape}, d1 {d1.shape}, "
                         f"d2 {d2.shape}, rhs {rhs.shape}")
    if _compiled is None:
        return _solve_naive(diag, d1, d2, rhs)
    with np.errstate(invalid="ignore"):
        return _compiled(diag, d1, d2, rhs)
