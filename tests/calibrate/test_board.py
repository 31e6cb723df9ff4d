"""Board specs, detection and the canonical corner order (synthetic renders with known
poses, one real downscaled photo of the Pose2Sim demo)."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from imupose.calibrate.board import (
    BoardSpecError,
    detect_board,
    parse_board,
    render_board_view,
)

DATA = Path(__file__).parent / "data"
K = np.array([[900.0, 0, 399.5], [0, 900.0, 299.5], [0, 0, 1]])


def pose(rvec, centre_mm, board):
    """Board -> camera pose with the board's corner centre at ``centre_mm`` (camera)."""
    R = cv2.Rodrigues(np.asarray(rvec, float))[0]
    return R, np.asarray(centre_mm, float) - R @ board.object_points().mean(axis=0)


@pytest.mark.parametrize("spec, expected", [
    ("checkerboard:4x7:60", ("checkerboard", 4, 7, 60.0, 28)),
    ("CHECKERBOARD:9X6:25.5", ("checkerboard", 9, 6, 25.5, 54)),
    ("charuco:5x7:40:30:4X4_50", ("charuco", 5, 7, 40.0, 24)),
    ("charuco:6x4:50:37.5:dict_5x5_100", ("charuco", 6, 4, 50.0, 15)),
])
def test_parse_board(spec, expected):
    b = parse_board(spec)
    assert (b.kind, b.cols, b.rows, b.square_mm, b.n_corners) == expected
    assert parse_board(b.spec) == b
    assert b.object_points().shape == (b.n_corners, 3)


@pytest.mark.parametrize("spec", [
    "checkerboard:4x7", "checkerboard:4x7:0", "checkerboard:1x7:60", "checkerboard:4by7:60",
    "checkerboard:4x7:nan", "charuco:5x7:40:50:4X4_50", "charuco:5x7:40:30:NOPE",
    "charuco:20x20:40:30:4X4_50", "circles:4x7:60", "",
])
def test_parse_board_rejects(spec):
    with pytest.raises(BoardSpecError, match="--board"):
        parse_board(spec)


def test_symmetric_boards():
    assert not parse_board("checkerboard:4x7:60").symmetric
    assert parse_board("checkerboard:5x7:60").symmetric
    assert not parse_board("charuco:5x5:40:30:4X4_50").symmetric


@pytest.mark.parametrize("spec", ["checkerboard:4x7:60", "charuco:5x7:60:45:4X4_50"])
@pytest.mark.parametrize("rvec", [(0.3, -0.4, 0.2), (0.2, 0.5, 2.9), (-0.4, 0.1, -1.6)])
def test_detection_follows_the_board(spec, rvec):
    """Whatever the in-plane turn, ids name the same physical corner: the detected pixel of
    corner id i is the projection of object point i."""
    board = parse_board(spec)
    R, t = pose(rvec, (0, 0, 1400), board)
    image = render_board_view(board, K, R, t, (800, 600))
    ids, corners = detect_board(image, board)
    truth = cv2.projectPoints(board.object_points()[ids], cv2.Rodrigues(R)[0], t, K, None)[0]
    err = np.linalg.norm(corners - truth.reshape(-1, 2), axis=1)
    assert len(ids) >= 0.8 * board.n_corners
    assert err.max() < 1.0, err.max()


def test_board_seen_from_behind_is_not_found():
    board = parse_board("checkerboard:4x7:60")
    R, t = pose((0.0, np.pi, 0.0), (0, 0, 1400), board)  # turned to face away
    assert detect_board(render_board_view(board, K, R, t, (800, 600)), board) is None


def test_no_board_in_a_plain_image():
    board = parse_board("checkerboard:4x7:60")
    assert detect_board(np.full((600, 800), 128, np.uint8), board) is None
    charuco = parse_board("charuco:5x7:40:30:4X4_50")
    assert detect_board(np.full((600, 800, 3), 128, np.uint8), charuco) is None


def test_real_photo_canonical_order():
    """The real demo photo: all 28 corners, fitted by a board pose to well under a pixel,
    in the canonical order (grid right-handed in the image, first inner square dark)."""
    image = cv2.imread(str(DATA / "pose2sim_cam01_03_int_half.jpg"), cv2.IMREAD_GRAYSCALE)
    board = parse_board("checkerboard:4x7:60")
    ids, corners = detect_board(image, board)
    assert ids.tolist() == list(range(28))
    grid = corners.reshape(7, 4, 2)
    a, b = grid[0, 1] - grid[0, 0], grid[1, 0] - grid[0, 0]
    assert a[0] * b[1] - a[1] * b[0] > 0
    centre = grid[:2, :2].reshape(-1, 2).mean(axis=0).round().astype(int)
    neighbour = grid[:2, 1:3].reshape(-1, 2).mean(axis=0).round().astype(int)
    assert image[centre[1], centre[0]] + 40 < image[neighbour[1], neighbour[0]]
    f = 1675 / 2  # about the camera's focal length at half size
    Kh = np.array([[f, 0, 272], [0, f, 480], [0, 0, 1]])
    ok, rvec, tvec = cv2.solvePnP(board.object_points(), corners, Kh, None)
    proj = cv2.projectPoints(board.object_points(), rvec, tvec, Kh, None)[0].reshape(-1, 2)
    assert np.sqrt(np.mean(np.sum((proj - corners) ** 2, 1))) < 0.6
