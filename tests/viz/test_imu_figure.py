"""The IMU stages figure: PNG out for healthy, missing and unweighted input; shapes refused."""

from __future__ import annotations

import numpy as np
import pytest

from imupose.errors import ShapeError
from imupose.viz.imu_figure import imu_stages_figure


def _inputs(N=120, S=3, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(N) / 60.0
    r = np.abs(rng.normal(3, 1, (N, S)))
    r[40:50, 0] = np.nan  # a gap
    r[:, S - 1] = np.nan  # a sensor without any reading
    w = np.clip(1 - r / 30, 0, 1)
    return t, r, w, [f"s{i}" for i in range(S)], [f"a-b{i}" for i in range(S)], 2.3 + t


@pytest.mark.parametrize("weighted", [True, False])
def test_png_for_gaps_and_a_silent_sensor(weighted):
    t, r, w, names, limbs, tau = _inputs()
    png = imu_stages_figure(t, r, w if weighted else None, names, limbs, tau, "title")
    assert png.startswith(b"\x89PNG") and len(png) > 10_000


def test_one_sensor_and_all_nan():
    t, r, w, names, limbs, tau = _inputs(S=1)
    assert imu_stages_figure(t, np.full_like(r, np.nan), None, names, limbs, tau,
                             "x").startswith(b"\x89PNG")


@pytest.mark.parametrize("change", ["residual", "weights", "names", "tau"])
def test_shapes_are_checked(change):
    t, r, w, names, limbs, tau = _inputs()
    kw = {"residual": r[:-1] if change == "residual" else r,
          "weights": w[:, :2] if change == "weights" else w,
          "names": names[:2] if change == "names" else names,
          "tau": tau[:-1] if change == "tau" else tau}
    with pytest.raises(ShapeError):
        imu_stages_figure(t, kw["residual"], kw["weights"], kw["names"], limbs, kw["tau"], "x")
