"""Intrinsics from rendered board views with a known camera: recovery, outlier views,
frame selection and the errors for too little evidence."""

import cv2
import numpy as np
import pytest

from imupose.calibrate.board import detect_board, parse_board, render_board_view
from imupose.calibrate.errors import CalibrationError
from imupose.calibrate.intrinsics import (
    calibrate_intrinsics,
    rms_with_fixed_distortion,
    rms_with_fixed_intrinsics,
    select_views,
)

K_TRUE = np.array([[820.0, 0, 331.0], [0, 818.0, 236.0], [0, 0, 1]])
SIZE = (640, 480)
BOARD = parse_board("charuco:7x5:40:30:4X4_50")


def views(n=10, seed=0):
    """n views of the board at 0.7-1.1 m, tilted up to ~35 deg, spread over the image."""
    rng = np.random.default_rng(seed)
    out = []
    centre = BOARD.object_points().mean(axis=0)
    for _ in range(n):
        R = cv2.Rodrigues(rng.uniform(-0.6, 0.6, 3) * [1, 1, 0.5])[0]
        depth = rng.uniform(700, 1100)
        target = np.array([rng.uniform(-0.25, 0.25) * depth, rng.uniform(-0.2, 0.2) * depth,
                           depth])
        t = target - R @ centre
        out.append(detect_board(render_board_view(BOARD, K_TRUE, R, t, SIZE), BOARD))
    return out


@pytest.fixture(scope="module")
def detections():
    return views()


def test_recovers_the_camera(detections):
    assert sum(d is not None for d in detections) >= 8
    res = calibrate_intrinsics(BOARD, detections, SIZE, name="synth")
    np.testing.assert_allclose(np.diag(res.K)[:2], [820, 818], rtol=0.01)
    np.testing.assert_allclose(res.K[:2, 2], [331, 236], atol=5)
    assert np.abs(res.dist[:2]).max() < 0.1 and res.dist[4] == 0  # truth: no distortion
    assert res.rms_px < 0.5 and res.used.sum() == sum(d is not None for d in detections)
    assert np.all(np.isfinite(res.std_px)) and np.all(res.std_px < 10)
    assert "synth" in res.summary()
    doc = res.to_dict()
    assert len(doc["views"]) == len(detections) and doc["rms_px"] == res.rms_px


def test_rejects_a_misdetected_view(detections):
    bad = list(detections)
    i = next(k for k, d in enumerate(bad) if d is not None)
    ids, corners = bad[i]
    rng = np.random.default_rng(3)
    bad[i] = (ids, corners + rng.normal(0, 6.0, corners.shape))  # a view gone wrong
    res = calibrate_intrinsics(BOARD, bad, SIZE)
    assert not res.used[i] and res.status[i].startswith("rejected")
    assert res.view_rms_px[i] > 3 and res.rms_px < 0.5
    np.testing.assert_allclose(np.diag(res.K)[:2], [820, 818], rtol=0.01)


def test_too_few_views_names_the_camera(detections):
    few = [d if k < 2 else None for k, d in enumerate(detections)]
    with pytest.raises(CalibrationError, match=r"camera cam07: the board .* found in 2 of"):
        calibrate_intrinsics(BOARD, few, SIZE, name="cam07")
    with pytest.raises(CalibrationError, match="found in 0 of 3"):
        calibrate_intrinsics(BOARD, [None, None, None], SIZE, name="x")


def test_fixed_intrinsics_measures(detections):
    res = calibrate_intrinsics(BOARD, detections, SIZE)
    rms, per_view = rms_with_fixed_intrinsics(BOARD, detections, K_TRUE, np.zeros(5))
    assert rms < 0.5 and np.isnan(per_view).sum() == sum(d is None for d in detections)
    wrong = np.array([0.3, 0.0, 0.0, 0.0, 0.0])  # a strong distortion the views do not have
    assert rms_with_fixed_intrinsics(BOARD, detections, K_TRUE, wrong)[0] > 3 * rms
    rms_free, K_fit = rms_with_fixed_distortion(BOARD, detections, SIZE, np.zeros(5), K_TRUE)
    assert rms_free < 1.05 * res.rms_px + 0.01
    assert rms_with_fixed_distortion(BOARD, detections, SIZE, wrong, K_TRUE)[0] > 2 * rms_free


def test_select_views_covers_the_image():
    rng = np.random.default_rng(0)
    dets = []
    for k in range(60):  # 50 boards in the top-left corner, 10 tiling the rest of the image
        if k < 50:
            c = rng.uniform([20, 20], [120, 100], (12, 2))
        else:
            i = k - 50
            c = rng.uniform(0, 100, (12, 2)) + [128 * (i % 5) + 10, 240 * (i // 5) + 130]
        dets.append((np.arange(12), c))
    dets[5] = None
    chosen = select_views(dets, SIZE, max_views=12)
    assert len(chosen) == 12 and 5 not in chosen
    assert set(range(50, 60)) <= set(chosen)  # every view adding coverage is kept
    assert select_views(dets[:8], SIZE, max_views=12) == [0, 1, 2, 3, 4, 6, 7]
