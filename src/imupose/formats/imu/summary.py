"""What ``imupose imu inspect`` reports about a recording: rate, clock, gaps, NaN per sensor."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .recording import ImuRecording

GAP_FACTOR = 1.5  # a time step over 1.5 nominal periods is a gap (samples lost)


@dataclass(frozen=True)
class SensorSummary:
    """One sensor: readings, NaN fraction, runs of no reading (count, longest)."""

    name: str
    valid: int
    nan_fraction: float
    nan_runs: int
    longest_nan_run: int       # samples
    longest_nan_run_s: float   # seconds, first to last missing instant + one step


@dataclass(frozen=True)
class RecordingSummary:
    """The whole recording (all times on the IMU clock, seconds)."""

    source: str
    format: str
    frame: str
    samples: int
    declared_rate_hz: float
    measured_rate_hz: float    # 1 / median time step (NaN for one sample)
    duration_s: float
    start_s: float
    end_s: float
    min_step_s: float
    max_step_s: float
    gaps: int                  # time steps over GAP_FACTOR nominal periods
    longest_gap_s: float
    longest_gap_samples: int   # samples missing in the longest gap
    sensors: tuple[SensorSummary, ...]
    metadata: dict[str, str]


def _runs(mask: np.ndarray) -> tuple[int, int, int]:
    """(number of runs of True, longest run length, its start index)."""
    if not mask.any():
        return 0, 0, 0
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    k = int(np.argmax(ends - starts))
    return len(starts), int(ends[k] - starts[k]), int(starts[k])


def summarize_recording(rec: ImuRecording) -> RecordingSummary:
    """The figures of ``imupose imu inspect`` (module doc)."""
    t = rec.times_s
    steps = np.diff(t)
    period = 1.0 / rec.rate_hz
    gap = steps > GAP_FACTOR * period
    longest = float(steps.max()) if gap.any() else 0.0
    sensors = []
    valid = rec.valid()
    median_step = float(np.median(steps)) if len(steps) else period
    for s, name in enumerate(rec.sensors):
        n_runs, longest_run, start = _runs(~valid[:, s])
        if longest_run:
            last = min(start + longest_run, len(t) - 1)
            span = float(t[last] - t[start]) if last > start else median_step
        else:
            span = 0.0
        sensors.append(SensorSummary(name=name, valid=int(valid[:, s].sum()),
                                     nan_fraction=float(1.0 - valid[:, s].mean()),
                                     nan_runs=n_runs, longest_nan_run=longest_run,
                                     longest_nan_run_s=span))
    return RecordingSummary(
        source=rec.source, format=rec.format, frame=rec.frame, samples=rec.num_samples,
        declared_rate_hz=rec.rate_hz,
        measured_rate_hz=float(1.0 / np.median(steps)) if len(steps) else float("nan"),
        duration_s=rec.duration_s, start_s=float(t[0]), end_s=float(t[-1]),
        min_step_s=float(steps.min()) if len(steps) else float("nan"),
        max_step_s=float(steps.max()) if len(steps) else float("nan"),
        gaps=int(gap.sum()), longest_gap_s=longest,
        longest_gap_samples=int(round(longest * rec.rate_hz)) - 1 if gap.any() else 0,
        sensors=tuple(sensors), metadata=dict(rec.metadata))
