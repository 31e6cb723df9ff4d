r"""Virtual IMUs rigidly mounted on the bones of the IMU limbs, with a documented noise model.

Sensor ``i`` rides on the bone of IMU limb ``i`` with a random mounting rotation
``R_bone_sensor`` and reports its orientation in its own global frame, which is the world
turned by a random heading about the up axis (see :mod:`imupose.imu.calibration`). The
measurement at time ``t`` (seconds) is::

    q_meas(t) = H(t) ⊗ W(t) ⊗ B(t) ⊗ q_true(t)          (errors act in the global frame)
    W(t) = exp(w),  w ~ N(0, s² I3), s = white_noise_deg / √3   white noise: the RMS of
                                                        its rotation angle is white_noise_deg
    B(t) = exp(b(t)), b(t + dt) = b(t) + N(0, (bias_walk_deg_per_sqrt_s / √3)² dt I3),
                      b(0) = 0                          slowly drifting bias (random walk)
    H(t) = rotation about up by r t, r = ± heading_drift_deg_per_min / 60 per second
                                                        (sign random per sensor)

then a reading is dropped (all NaN) with probability ``dropout_prob``. Whole-sensor
failures (for robustness experiments) hit each sensor with probability ``failure_prob``
from a random frame on: ``"stuck"`` repeats the reading of that frame, ``"flipped"``
reports the sensor turned upside down on the limb (``q ⊗ Rx(180°)``). The calibrated limb
directions are computed from the (noisy) readings with the *true* calibration, as a
calibrated system would.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from imupose.errors import ImuposeError, check_shape
from imupose.imu.calibration import (
    ImuCalibration,
    limb_dirs_from_sensor_quats,
    sensor_quats_from_bones,
)
from imupose.imu.quaternion import (
    axis_angle_to_quat_wxyz,
    matrix_to_quat_wxyz,
    quat_multiply,
    quat_normalize,
    rotvec_to_quat_wxyz,
)

FAILURE_MODES = ("stuck", "flipped")


@dataclass
class ImuNoiseConfig:
    """The IMU noise model (module docstring). All zeros = perfect sensors.

    Attributes:
        white_noise_deg: RMS rotation angle of the white orientation noise per reading.
        bias_walk_deg_per_sqrt_s: RMS bias angle after one second of random walk.
        heading_drift_deg_per_min: magnitude of the linear heading drift.
        dropout_prob: probability that a reading is missing (NaN).
        failure_prob: probability that a sensor fails during a sequence.
        failure_modes: modes a failure draws from (``"stuck"``, ``"flipped"``).
    """

    white_noise_deg: float = 0.0
    bias_walk_deg_per_sqrt_s: float = 0.0
    heading_drift_deg_per_min: float = 0.0
    dropout_prob: float = 0.0
    failure_prob: float = 0.0
    failure_modes: tuple[str, ...] = FAILURE_MODES

    def __post_init__(self) -> None:
        for name in ("white_noise_deg", "bias_walk_deg_per_sqrt_s", "heading_drift_deg_per_min"):
            if not getattr(self, name) >= 0:
                raise ImuposeError(f"ImuNoiseConfig.{name} must be >= 0")
        for name in ("dropout_prob", "failure_prob"):
            if not 0 <= getattr(self, name) <= 1:
                raise ImuposeError(f"ImuNoiseConfig.{name} must be in [0, 1]")
        bad = set(self.failure_modes) - set(FAILURE_MODES)
        if bad or not self.failure_modes:
            raise ImuposeError(f"ImuNoiseConfig.failure_modes: expected some of {FAILURE_MODES}")


# Realistic default for benchmarks: Xsens-class orientation accuracy (~1-2 deg), slow bias,
# a few degrees of heading drift per minute, rare dropouts.
REALISTIC_NOISE = ImuNoiseConfig(
    white_noise_deg=1.5, bias_walk_deg_per_sqrt_s=0.3, heading_drift_deg_per_min=3.0,
    dropout_prob=0.01,
)


@dataclass
class ImuReadings:
    """Simulated IMU output for ``N`` frames of ``L`` sensors.

    Attributes:
        quats: ``(N, L, 4)`` raw readings (w, x, y, z) in each sensor's global frame, NaN
            where dropped.
        limb_dirs: ``(N, L, 3)`` calibrated unit limb directions (world, parent -> child).
        calibration: the true :class:`ImuCalibration` used to calibrate.
        dropped: ``(N, L)`` bool, reading missing. failed: ``(N, L)`` bool, sensor failed.
        failure_mode: ``(L,)`` str, ``""`` for healthy sensors.
        drift_quats: ``(N, L, 4)`` the slow errors ``H(t) ⊗ B(t)`` (heading drift and bias
            walk, global frame; white noise left out): the readings' IMU-global-to-world
            rotation at ``t`` is the calibration's times its inverse.
    """

    quats: np.ndarray
    limb_dirs: np.ndarray
    calibration: ImuCalibration
    dropped: np.ndarray
    failed: np.ndarray
    failure_mode: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype="<U8"))
    drift_quats: np.ndarray | None = None


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, 4)`` uniformly distributed unit quaternions (normalised 4D Gaussians)."""
    q = quat_normalize(rng.normal(size=(n, 4)))
    return np.where(q[:, :1] < 0, -q, q)


def limb_in_bone_frame(bone_rotations: np.ndarray, limb_dirs: np.ndarray) -> np.ndarray:
    """The constant limb direction in bone coordinates (mean over frames, unit).

    Args:
        bone_rotations: ``(N, L, 3, 3)`` bone -> world. limb_dirs: ``(N, L, 3)`` unit.
    Returns:
        ``(L, 3)``.
    """
    d = np.einsum("nlji,nlj->nli", bone_rotations, limb_dirs).mean(axis=0)  # R^T dir
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def simulate_imus(
    bone_rotations: np.ndarray,
    limb_dirs: np.ndarray,
    frame_time: float,
    noise: ImuNoiseConfig,
    rng: np.random.Generator,
    up: np.ndarray = (0.0, 0.0, 1.0),
) -> ImuReadings:
    """Simulate the sensors on ``L`` bones over ``N`` consecutive frames.

    Args:
        bone_rotations: ``(N, L, 3, 3)`` ground-truth bone -> world rotations.
        limb_dirs: ``(N, L, 3)`` ground-truth unit limb directions (world); they define
            the limb direction in bone coordinates of the calibration.
        frame_time: seconds between frames (drift and bias scale with it).
        noise: the noise model. rng: the random generator (mounting, headings, noise).
        up: ``(3,)`` world up axis (heading offsets and drift turn about it).
    """
    check_shape("bone_rotations", bone_rotations, ("N", "L", 3, 3))
    N, L = bone_rotations.shape[:2]
    check_shape("limb_dirs", limb_dirs, (N, L, 3))
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    calib = ImuCalibration(
        sensor_to_bone=random_rotations(L, rng),
        heading=rng.uniform(-np.pi, np.pi, size=L),
        limb_in_bone=limb_in_bone_frame(bone_rotations, limb_dirs),
        up=up,
    )
    q = sensor_quats_from_bones(matrix_to_quat_wxyz(bone_rotations), calib)  # (N, L, 4)
    t = np.arange(N) * float(frame_time)  # (N,) seconds

    slow = np.zeros((N, L, 4))
    slow[..., 0] = 1.0  # H(t) B(t), identity when neither is simulated
    if noise.bias_walk_deg_per_sqrt_s > 0:
        step = np.deg2rad(noise.bias_walk_deg_per_sqrt_s) / np.sqrt(3) * np.sqrt(frame_time)
        b = np.cumsum(rng.normal(0.0, step, size=(N, L, 3)), axis=0)
        b -= b[:1]  # b(0) = 0: the calibration is exact at the start
        q = quat_multiply(rotvec_to_quat_wxyz(b), q)
        slow = rotvec_to_quat_wxyz(b)
    if noise.white_noise_deg > 0:
        s = np.deg2rad(noise.white_noise_deg) / np.sqrt(3)
        q = quat_multiply(rotvec_to_quat_wxyz(rng.normal(0.0, s, size=(N, L, 3))), q)
    if noise.heading_drift_deg_per_min > 0:
        rate = np.deg2rad(noise.heading_drift_deg_per_min) / 60 * rng.choice([-1.0, 1.0], L)
        angle = t[:, None] * rate[None, :]  # (N, L)
        h = axis_angle_to_quat_wxyz(np.broadcast_to(up, (N, L, 3)), angle)
        q = quat_multiply(h, q)
        slow = quat_multiply(h, slow)

    failed = np.zeros((N, L), dtype=bool)
    modes = np.full(L, "", dtype="<U8")
    for i in np.flatnonzero(rng.random(L) < noise.failure_prob):
        start = int(rng.integers(0, N))
        mode = str(rng.choice(list(noise.failure_modes)))
        modes[i], failed[start:, i] = mode, True
        if mode == "stuck":
            q[start:, i] = q[start, i]
        else:
            flip = np.array([0.0, 1.0, 0.0, 0.0])  # 180 deg about the sensor's x axis
            q[start:, i] = quat_multiply(q[start:, i], flip)

    dropped = rng.random((N, L)) < noise.dropout_prob
    q = quat_normalize(q)
    q[dropped] = np.nan
    dirs = limb_dirs_from_sensor_quats(q, calib)
    return ImuReadings(quats=q, limb_dirs=dirs, calibration=calib, dropped=dropped,
                       failed=failed, failure_mode=modes, drift_quats=slow)
