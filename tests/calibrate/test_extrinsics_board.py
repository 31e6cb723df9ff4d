"""Board extrinsics on a rendered 3-camera rig with known truth, and the errors for a
camera that never sees the board or never shares a frame with the others."""

import numpy as np
import pytest

from imupose.calibrate.board import detect_board, parse_board
from imupose.calibrate.errors import CalibrationError
from imupose.calibrate.extrinsics_board import extrinsics_from_board
from imupose.calibrate.synthetic_board import (
    board_centre_offset,
    random_board_poses,
    render_session,
)
from imupose.geometry.camera import Camera, cameras_to_arrays
from imupose.synthetic.camera_rigs import look_at

BOARD = parse_board("charuco:5x7:100:75:4X4_50")
FLIP_X = np.diag([1.0, -1.0, -1.0])


def rig():
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    cams = []
    for v, phi in enumerate(np.radians([0, 50, 100])):
        eye = np.array([2500 * np.cos(phi), 2500 * np.sin(phi), 1300 + 50 * v])
        R, t = look_at(eye, (0, 0, 1100))
        cams.append(Camera(K, np.zeros(5), R, t, (640, 480), f"c{v}"))
    return cams


@pytest.fixture(scope="module")
def session():
    cams = rig()
    rng = np.random.default_rng(1)
    R, t = random_board_poses(10, rng, half_extent=(300, 300, 200), max_elevation_deg=20)
    # face the board towards the middle camera (+-40 deg) so most frames are shared
    for f in range(len(R)):
        az = np.radians(50 + rng.uniform(-40, 40))
        z = -np.array([np.cos(az), np.sin(az), 0.0])
        x = np.cross(z, [0, 0, 1.0])
        R[f] = np.column_stack((x, np.cross(z, x), z))
    t = t - np.einsum("fij,j->fi", R, board_centre_offset(BOARD))
    s = render_session(cams, BOARD, R, t, noise_grey=2.0, blur_px=0.6, seed=5)
    dets = [[detect_board(im, BOARD) for im in per] for per in s.images]
    return s, dets


def test_recovers_the_rig(session):
    s, dets = session
    rig_arrays = cameras_to_arrays(s.cameras)
    res = extrinsics_from_board(BOARD, dets, rig_arrays["K"], rig_arrays["dist"],
                                [c.name for c in s.cameras])
    f0 = res.info["world_frame"]
    for v, c in enumerate(s.cameras):  # truth in the result's world: the board at f0, flipped
        R_true = c.R @ s.board_R[f0] @ FLIP_X
        t_true = c.R @ s.board_t[f0] + c.t
        centre_err = np.linalg.norm(R_true.T @ t_true - res.R[v].T @ res.t[v])
        cos = (np.trace(R_true.T @ res.R[v]) - 1) / 2
        assert centre_err < 15.0, (v, centre_err)
        assert np.degrees(np.arccos(min(1.0, cos))) < 0.3
    assert np.all(res.rms_px < 0.6) and res.frames_used.min() >= 3
    # the world's z axis is out of the board's printed face at f0
    np.testing.assert_allclose(res.board_R[f0], np.eye(3) @ FLIP_X, atol=1e-9)
    assert "c0" in res.summary()
    cam = extrinsics_from_board(BOARD, dets, rig_arrays["K"], rig_arrays["dist"],
                                world="camera")
    np.testing.assert_allclose(cam.R[cam.reference], np.eye(3), atol=1e-12)
    # the same relative poses whatever the world
    rel = res.R[1] @ res.R[0].T
    np.testing.assert_allclose(cam.R[1] @ cam.R[0].T, rel, atol=1e-6)


def test_camera_without_the_board(session):
    s, dets = session
    a = cameras_to_arrays(s.cameras)
    blind = [dets[0], dets[1], [None] * len(dets[2])]
    with pytest.raises(CalibrationError, match=r"camera c2: the board .* not found"):
        extrinsics_from_board(BOARD, blind, a["K"], a["dist"], ["c0", "c1", "c2"])


def test_camera_that_never_shares_a_frame(session):
    s, dets = session
    a = cameras_to_arrays(s.cameras)
    F = len(dets[0])
    alone = [[d if f < F // 2 else None for f, d in enumerate(dets[0])],
             [d if f < F // 2 else None for f, d in enumerate(dets[1])],
             [d if f >= F // 2 else None for f, d in enumerate(dets[2])]]
    with pytest.raises(CalibrationError, match=r"camera\(s\) c2 never see the board in the "
                       r"same frame as the others \(c0, c1\)"):
        extrinsics_from_board(BOARD, alone, a["K"], a["dist"], ["c0", "c1", "c2"])


def test_symmetric_checkerboard_is_refused(session):
    s, dets = session
    a = cameras_to_arrays(s.cameras)
    with pytest.raises(CalibrationError, match="180 deg"):
        extrinsics_from_board(parse_board("checkerboard:5x7:60"), dets, a["K"], a["dist"])
