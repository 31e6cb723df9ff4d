"""Why an estimate is NaN: one code per (frame, joint), shared by every 3D method.

A result the evidence cannot support is NaN, never a guess; these codes say which
evidence was missing so that ``imupose estimate`` / ``imupose video`` can count the
drops in their summaries (the ``drop_reason`` ``(N, J)`` int8 array of an estimate)::

    0  estimated
    1  no signal        no view has a positive heatmap value for the joint (or frame)
    2  too few views    fewer than two views with a detection (confidence > 0)
    3  behind camera    with the views that see the point behind them excluded
                        (cheirality), fewer than two are left
    4  ray angle        the rays of the views used are within the minimum angle of each
                        other (nearly parallel): the depth is unconstrained
    5  views disagree   RANSAC: two or more views detect the joint, no two agree
    6  no position      PSM: no joint of the frame could be triangulated, so there is
                        nothing to place the grid on
"""

from __future__ import annotations

import numpy as np

ESTIMATED, NO_SIGNAL, TOO_FEW_VIEWS, BEHIND_CAMERA, RAY_ANGLE, VIEWS_DISAGREE, NO_POSITION = (
    range(7))
DROP_REASONS = ("estimated", "no signal", "too few views", "behind camera", "ray angle",
                "views disagree", "no position")


def count_reasons(reasons: np.ndarray) -> dict[str, int]:
    """``{reason name: count}`` of the non-zero codes of an ``(N, J)`` code array."""
    codes, counts = np.unique(np.asarray(reasons).reshape(-1), return_counts=True)
    return {DROP_REASONS[c]: int(n) for c, n in zip(codes, counts) if c != ESTIMATED}


def describe_drops(reasons: np.ndarray, behind_views: int = 0) -> str:
    """One line: joints and whole frames dropped, per reason, and the view detections
    excluded for cheirality; "" when nothing was dropped."""
    reasons = np.asarray(reasons)
    frames = int((reasons != ESTIMATED).all(-1).sum()) if reasons.ndim == 2 else 0
    return describe_drop_counts(reason_counts(reasons), frames, behind_views)


def reason_counts(reasons: np.ndarray) -> np.ndarray:
    """``(len(DROP_REASONS),)`` int64: how many entries of ``reasons`` hold each code
    (summed over frame chunks, then :func:`describe_drop_counts`)."""
    codes = np.asarray(reasons).reshape(-1).astype(np.int64)
    return np.bincount(codes[(codes >= 0) & (codes < len(DROP_REASONS))],
                       minlength=len(DROP_REASONS))


def describe_drop_counts(counts: np.ndarray, frames: int = 0, behind_views: int = 0) -> str:
    """:func:`describe_drops` from per-code ``counts`` (:func:`reason_counts`) and the
    number of whole ``frames`` dropped."""
    parts = []
    named = {DROP_REASONS[c]: int(n) for c, n in enumerate(counts) if c != ESTIMATED and n}
    if named:
        text = ", ".join(f"{k} {v}" for k, v in named.items())
        parts.append(f"{sum(named.values())} joints NaN ({text}; {frames} whole frames)")
    if behind_views:
        parts.append(f"{behind_views} view detections excluded (joint behind the camera)")
    return "; ".join(parts)
