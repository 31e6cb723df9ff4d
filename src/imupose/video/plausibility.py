r"""Flags for video results the evidence does not support (printed in the summary).

Real footage has no ground truth, so two symptoms of a failed 2D detector are checked:

- a view's **median reprojection error** above ``max_median_px`` (default 25 px; the
  MediaPipe backends give 8-15 px on the Pose2Sim demo, where people are ~900 px tall; a
  model out of its domain gave 208 px);
- an **IMU limb** (thigh, shank, upper arm, forearm: defined alike by every 2D detector)
  whose median length is outside ``ratio`` (default 0.6-1.5) times the training prior of
  :data:`imupose.fusion.priors.DEFAULT_LIMB_LENGTHS_MM` (a shank of 0.9-1.0 m against the
  prior's 0.5 m is flagged). Trunk, hip and head segments are not checked: MediaPipe's
  hips, neck and head are not the mocap joints of the prior (docs/video.md).
"""

from __future__ import annotations

import numpy as np

from imupose.fusion.priors import DEFAULT_LIMB_LENGTHS_MM


def plausibility_flags(reprojection: list[dict], limbs: list[dict],
                       max_median_px: float = 25.0,
                       ratio: tuple[float, float] = (0.6, 1.5)) -> list[str]:
    """One line per implausible figure.

    Args:
        reprojection: rows ``{view, median_px, ...}`` (``video.stats.reprojection_summary``).
        limbs: rows ``{limb: "parent-child", median_mm, ...}`` (``video.stats.limb_summary``).
    """
    out = []
    for row in reprojection:
        m = row.get("median_px")
        if row.get("view") != "all" and m is not None and np.isfinite(m) and m > max_median_px:
            out.append(f"{row['view']}: median reprojection error {m:.1f} px > "
                       f"{max_median_px:g} px: the 2D detections of this view do not agree "
                       "with the others (wrong detector domain, calibration or offsets?)")
    for row in limbs:
        child = str(row["limb"]).split("-")[-1]
        prior = DEFAULT_LIMB_LENGTHS_MM.get(child)
        m = row.get("median_mm")
        if prior is None or m is None or not np.isfinite(m):
            continue
        if not ratio[0] * prior <= m <= ratio[1] * prior:
            out.append(f"limb {row['limb']}: median length {m:.0f} mm is outside "
                       f"{ratio[0]:g}-{ratio[1]:g} x the prior {prior:.0f} mm")
    return out
