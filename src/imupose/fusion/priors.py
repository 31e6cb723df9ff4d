"""Prior limb lengths for ORN's fusion when a bundle brings none.

:data:`DEFAULT_LIMB_LENGTHS_MM` are the mean lengths of the IMU limbs over the 26 training
clips of the synthetic world (``imupose.synthetic.splits.TRAIN_CLIPS``: CMU motion capture on
the iClone CC_Base rig, mapped to ``totalcapture16`` by ``imupose.formats.bvh.load_motion``),
measured on 2026-12-13; all those clips share one rig, so the spread between clips is
below 1e-9 mm. Keyed by the limb's child joint; both sides are equal on that rig.
"""

from __future__ import annotations

import numpy as np

from imupose.errors import ImuposeError
from imupose.skeleton import Skeleton

DEFAULT_LIMB_LENGTHS_MM: dict[str, float] = {
    "rknee": 476.7, "lknee": 476.7,  # thigh, hip -> knee
    "rankle": 498.2, "lankle": 498.2,  # shin, knee -> ankle
    "relbow": 252.1, "lelbow": 252.1,  # upper arm, shoulder -> elbow
    "rwrist": 257.1, "lwrist": 257.1,  # forearm, elbow -> wrist
}


def imu_limb_lengths(
    skeleton: Skeleton, imu_limbs: np.ndarray, limb_lengths_mm: np.ndarray | None = None
) -> np.ndarray:
    """``(L,)`` lengths (mm) of the IMU limbs ``(L, 2)`` ``(parent, child)`` indices.

    From ``limb_lengths_mm`` ``(J-1,)`` (one per non-root joint, joint order: the bundle
    key) when given, else from :data:`DEFAULT_LIMB_LENGTHS_MM`.
    """
    imu_limbs = np.asarray(imu_limbs, dtype=np.int64).reshape(-1, 2)
    if limb_lengths_mm is not None:
        non_root = [j for j, p in enumerate(skeleton.parents) if p >= 0]
        lengths = np.asarray(limb_lengths_mm, dtype=np.float64).reshape(-1)
        if lengths.shape != (len(non_root),):
            raise ImuposeError(
                f"limb_lengths_mm: expected ({len(non_root)},) one per non-root joint, got "
                f"{lengths.shape}"
            )
        slot = {j: k for k, j in enumerate(non_root)}
        return np.array([lengths[slot[int(c)]] for _, c in imu_limbs])
    out = []
    for _, c in imu_limbs:
        name = skeleton.joint_names[int(c)]
        if name not in DEFAULT_LIMB_LENGTHS_MM:
            raise ImuposeError(
                f"no default length for the IMU limb ending at {name!r}; put "
                "'limb_lengths_mm' in the bundle"
            )
        out.append(DEFAULT_LIMB_LENGTHS_MM[name])
    return np.array(out, dtype=np.float64)
