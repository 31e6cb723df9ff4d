"""IMU limb directions as one value: what the orientation terms of ORPSM read.

An IMU limb direction is a unit vector parent -> child in the world frame (see
:mod:`imupose.imu`); a sequence of them for ``L`` limbs, the limbs they belong to and,
optionally, a per-frame reliability of each (:mod:`imupose.imu.reliability`) travel
together as a :class:`LimbDirections`::

    directions  float64 (N, L, 3)   unit parent -> child world directions, NaN = no reading
    limbs       int64   (L, 2)      (parent, child) joint indices of the skeleton
    weights     float64 (N, L)      reliability in [0, 1] scaling each reading's term, or
                                    None (every term at full weight: the paper's ORPSM)
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from imupose.errors import ShapeError


@dataclass(frozen=True, eq=False)  # arrays: compare the fields with np.array_equal
class LimbDirections:
    """IMU limb directions of ``N`` frames for ``L`` limbs (module doc for the fields)."""

    directions: np.ndarray
    limbs: np.ndarray
    weights: np.ndarray | None = None

    def __post_init__(self) -> None:
        limbs = np.asarray(self.limbs)
        if limbs.size == 0:
            limbs = limbs.reshape(0, 2)
        if limbs.ndim != 2 or limbs.shape[1] != 2 or limbs.dtype.kind not in "iu":
            raise ShapeError(f"LimbDirections.limbs: expected int (L, 2) (parent, child) joint "
                             f"indices, got {limbs.dtype} {limbs.shape}")
        L = len(limbs)
        d = np.asarray(self.directions, dtype=np.float64)
        if d.ndim != 3 or d.shape[1:] != (L, 3):
            raise ShapeError(f"LimbDirections.directions: expected shape (N, {L}, 3) for "
                             f"{L} limbs, got {d.shape}")
        w = self.weights
        if w is not None:
            w = np.asarray(w, dtype=np.float64)
            if w.shape != d.shape[:2] or not np.all((w >= 0) & (w <= 1)):
                raise ShapeError(f"LimbDirections.weights: expected shape {d.shape[:2]} "
                                 f"(N, L) values in [0, 1], got shape {w.shape}")
        object.__setattr__(self, "limbs", limbs.astype(np.int64))
        object.__setattr__(self, "directions", d)
        object.__setattr__(self, "weights", w)

    @property
    def num_frames(self) -> int:
        return int(self.directions.shape[0])

    def with_weights(self, weights: np.ndarray | None) -> LimbDirections:
        """The same readings with reliability ``weights`` ``(N, L)`` (None: unweighted)."""
        return replace(self, weights=weights)
