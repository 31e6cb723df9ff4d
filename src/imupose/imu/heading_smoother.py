r"""Heading drift as a state-space model: the MAP (Kalman/RTS) smoother of noisy headings.

An IMU's heading about ``up`` wanders: a random walk of the heading itself (gyro bias
noise, magnetic disturbances) plus a slowly varying drift *rate*. Per frame ``t`` (period
``dt``) with heading ``delta_t`` and rate ``r_t``::

    delta_{t+1} = delta_t + dt r_t + e_t,     e_t ~ N(0, sigma_h^2 dt)     heading walk
    r_{t+1}     = r_t + n_t,                  n_t ~ N(0, sigma_a^2 dt)     rate walk
    r_0 ~ N(0, sigma_r^2)                                                  rate prior
    phi_t = delta_t + noise,                  weight W_t = 1 / var(phi_t)  evidence

The evidence ``phi_t`` is a frame's heading residual between a calibrated IMU direction
and the vision one; its variance grows as the limb turns vertical (a vertical limb says
nothing about the heading): ``var = sigma_d^2 / h_t`` with ``h_t = |u_h| |d_h|`` the
product of the horizontal parts and ``sigma_d`` the direction noise. The MAP estimate of
all ``(delta_t, r_t)`` is a banded (bandwidth 2, interleaved states) positive definite
linear system, solved in O(F) (:func:`scipy.linalg.solveh_banded`): a well observed
sensor follows its drift, a poorly observed one keeps to a near-constant heading instead
of chasing its noise (a fixed window cannot do both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imupose.errors import ImuposeError, check_shape


@dataclass(frozen=True)
class HeadingSmoothing:
    """The priors of :func:`smooth_headings` (degrees and seconds).

    Attributes:
        heading_walk_deg_per_sqrt_s: ``sigma_h``, RMS heading change over one second from
            the random walk (an Xsens-class sensor: a few tenths).
        rate_walk_deg_per_min_per_sqrt_s: ``sigma_a``, RMS change of the drift rate over
            one second (deg/min).
        rate_prior_deg_per_min: ``sigma_r``, RMS drift rate expected at the start.
    """

    heading_walk_deg_per_sqrt_s: float = 0.1
    rate_walk_deg_per_min_per_sqrt_s: float = 0.1
    rate_prior_deg_per_min: float = 10.0

    def __post_init__(self) -> None:
        if not (self.heading_walk_deg_per_sqrt_s > 0 and self.rate_walk_deg_per_min_per_sqrt_s > 0
                and self.rate_prior_deg_per_min > 0):
            raise ImuposeError("HeadingSmoothing: every prior must be > 0")


def smooth_headings(phi: np.ndarray, weight: np.ndarray, frame_time_s: float,
                    config: HeadingSmoothing | None = None) -> np.ndarray:
    """MAP headings ``delta`` (module doc) of each column.

    Args:
        phi: ``(F, G)`` measured headings (radians; anything where ``weight`` is 0).
        weight: ``(F, G)`` inverse variances (1 / rad^2) of ``phi``, >= 0 (0: no evidence).
        frame_time_s: ``dt`` between frames (seconds, > 0).
    Returns:
        ``(F, G)`` smoothed headings (radians); a column without any evidence is 0, a
        stretch without evidence follows the rate of its ends.
    """
    from imupose.imu._banded import solve_pentadiagonal

    config = config or HeadingSmoothing()
    phi = np.asarray(phi, dtype=np.float64)
    check_shape("phi", phi, ("F", "G"))
    weight = np.asarray(weight, dtype=np.float64)
    check_shape("weight", weight, phi.shape)
    if not frame_time_s > 0:
        raise ImuposeError("smooth_headings: frame_time_s must be > 0")
    F, G = phi.shape
    dt = float(frame_time_s)
    sh2 = np.radians(config.heading_walk_deg_per_sqrt_s) ** 2
    sa2 = (np.radians(config.rate_walk_deg_per_min_per_sqrt_s) / 60.0) ** 2
    sr2 = (np.radians(config.rate_prior_deg_per_min) / 60.0) ** 2
    a = 1.0 / (sh2 * dt)  # heading-walk weight of a step
    c = 1.0 / (sa2 * dt)  # rate-walk weight of a step
    # Interleaved states x = (delta_0, r_0, delta_1, r_1, ...): diagonals of the normal
    # matrix, offsets 0, 1, 2 (upper form of solveh_banded).
    n = 2 * F
    d0 = np.zeros(n)
    d1 = np.zeros(n - 1)
    d2 = np.zeros(n - 2)
    steps = np.arange(F - 1)
    i, j, k = 2 * steps, 2 * steps + 1, 2 * steps + 2  # delta_t, r_t, delta_{t+1}
    np.add.at(d0, i, a)
    np.add.at(d0, j, a * dt * dt)
    np.add.at(d0, k, a)
    np.add.at(d1, i, a * dt)  # (delta_t, r_t)
    np.add.at(d1, j, -a * dt)  # (r_t, delta_{t+1})
    np.add.at(d2, i, -a)  # (delta_t, delta_{t+1})
    np.add.at(d0, j, c)
    np.add.at(d0, j + 2, c)  # r_{t+1}
    np.add.at(d2, j, -c)  # (r_t, r_{t+1})
    d0[1] += 1.0 / sr2
    # A tiny pull to 0 keeps a column without evidence well posed (its heading is 0).
    ridge = 1e-9 * a
    out = np.zeros((F, G))
    w = np.where(np.isfinite(phi), np.clip(weight, 0.0, None), 0.0)  # (F, G)
    cols = np.flatnonzero((w > 0).any(0))  # a column without evidence stays 0
    if len(cols) == 0:
        return out
    w = w[:, cols]
    diag = np.repeat(d0[:, None], len(cols), 1)
    diag[0::2] += w + ridge
    rhs = np.zeros((n, len(cols)))
    rhs[0::2] = w * np.where(w > 0, phi[:, cols], 0.0)
    # All columns in one banded Cholesky pass (the off-diagonals are shared).
    out[:, cols] = solve_pentadiagonal(diag, d1, d2, rhs)[0::2]
    return out
