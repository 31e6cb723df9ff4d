r"""Calibration boards: parse a spec, detect the corners in an image, render the board.

Two kinds (spec strings as on the command line)::

    checkerboard:COLSxROWS:SQUARE          inner corners, square side in mm
                                           e.g. checkerboard:4x7:60
    charuco:COLSxROWS:SQUARE:MARKER:DICT   squares, square and marker side in mm,
                                           OpenCV dictionary, e.g. charuco:5x7:40:30:4X4_50

Board frame (mm): corner ``i`` has object point ``(x, y, 0)``, x along the columns, y
along the rows, z = x × y pointing *into* the printed face (away from a camera that sees
the board). A checkerboard's corner ``id = row * COLS + col`` sits at
``(col * SQUARE, row * SQUARE)``; a ChArUco corner has OpenCV's id and object point.

A checkerboard detector alone returns the grid in one of four labellings (turned 180 deg,
mirrored). :func:`detect_board` makes it canonical, so that several cameras seeing one
board agree on its frame: mirrored labellings are undone with the image-space handedness
of the grid (a board is always seen from its printed side), the 180 deg turn with the
colour of the first inner square (dark). The colour test needs a board whose 180 deg turn
swaps the colours, i.e. COLS + ROWS odd (4x7 is); :attr:`Board.symmetric` says when it
cannot work. ChArUco ids are unambiguous.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np

from imupose.errors import ImuposeError

# Detection runs on an image at most this long (pixels) and is refined at full size:
# findChessboardCornersSB costs ~2-5 s on a 1088x1920 photo and ~0.3 s at half size.
_DETECT_MAX_SIDE = 1000


class BoardSpecError(ImuposeError):
    """A ``--board`` string that does not describe a board."""


@dataclass(frozen=True)
class Board:
    """A planar calibration target (see the module doc)."""

    kind: str                 # "checkerboard" | "charuco"
    cols: int                 # checkerboard: inner corners per row; charuco: squares
    rows: int
    square_mm: float
    marker_mm: float = 0.0    # charuco only
    dictionary: str = ""      # charuco only, e.g. "DICT_4X4_50"

    @property
    def n_corners(self) -> int:
        if self.kind == "checkerboard":
            return self.cols * self.rows
        return (self.cols - 1) * (self.rows - 1)

    @property
    def symmetric(self) -> bool:
        """True if the board looks the same turned by 180 deg (labelling then ambiguous)."""
        return self.kind == "checkerboard" and (self.cols + self.rows) % 2 == 0

    @property
    def spec(self) -> str:
        if self.kind == "checkerboard":
            return f"checkerboard:{self.cols}x{self.rows}:{self.square_mm:g}"
        return (f"charuco:{self.cols}x{self.rows}:{self.square_mm:g}:{self.marker_mm:g}:"
                f"{self.dictionary.removeprefix('DICT_')}")

    def object_points(self) -> np.ndarray:
        """``(n_corners, 3)`` corner positions in the board frame, mm, indexed by id."""
        if self.kind == "charuco":
            return np.asarray(self._cv_charuco().getChessboardCorners(), dtype=np.float64)
        r, c = np.divmod(np.arange(self.n_corners), self.cols)
        return np.stack((c * self.square_mm, r * self.square_mm, 0.0 * c), axis=1)

    def _cv_charuco(self):
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_mm, self.marker_mm,
                                      dictionary)

    # ----------------------------------------------------------------- rendering

    def render(self, px_per_square: int = 40, margin_squares: float = 0.5
               ) -> tuple[np.ndarray, np.ndarray]:
        """A printable grey image of the board and the board-mm -> image-pixel homography.

        Returns:
            ``image`` ``(H, W)`` uint8 and ``H_img`` ``(3, 3)`` mapping board-frame
            ``(x, y, 1)`` (mm) to image pixels (pixel centres at integers).
        """
        pps = int(px_per_square)
        margin = int(round(margin_squares * pps))
        if self.kind == "charuco":
            size = (self.cols * pps + 2 * margin, self.rows * pps + 2 * margin)
            image = self._cv_charuco().generateImage(size, marginSize=margin)
            origin = margin  # ChArUco object points start at the board's outer corner
        else:
            w, h = (self.cols + 1) * pps, (self.rows + 1) * pps
            sq_r, sq_c = np.divmod(np.arange(h * w), w)
            dark = ((sq_r // pps) + (sq_c // pps)) % 2 == 0  # outer square (0, 0) dark
            board = np.where(dark, 0, 255).astype(np.uint8).reshape(h, w)
            image = np.full((h + 2 * margin, w + 2 * margin), 255, np.uint8)
            image[margin:margin + h, margin:margin + w] = board
            origin = margin + pps  # corner 0 is one square in from the board's edge
        s = pps / self.square_mm
        # Pixel centres at integers: the board edge at pixel "origin" is at origin - 0.5.
        H_img = np.array([[s, 0, origin - 0.5], [0, s, origin - 0.5], [0, 0, 1.0]])
        return image, H_img


def parse_board(spec: str) -> Board:
    """``checkerboard:4x7:60`` / ``charuco:5x7:40:30:4X4_50`` -> :class:`Board`."""
    parts = spec.strip().split(":")
    kind = parts[0].lower()
    usage = ("checkerboard:COLSxROWS:SQUARE_MM (inner corners) or "
             "charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT (squares, e.g. 4X4_50)")
    if kind not in ("checkerboard", "charuco") or len(parts) != (3 if kind == "checkerboard"
                                                                 else 5):
        raise BoardSpecError(f"--board {spec!r}: expected {usage}")
    m = re.fullmatch(r"(\d+)[xX](\d+)", parts[1])
    try:
        square = float(parts[2])
        marker = float(parts[3]) if kind == "charuco" else 0.0
    except ValueError:
        raise BoardSpecError(f"--board {spec!r}: expected {usage}") from None
    if m is None or not (np.isfinite(square) and square > 0):
        raise BoardSpecError(f"--board {spec!r}: expected {usage}")
    cols, rows = int(m.group(1)), int(m.group(2))
    if kind == "checkerboard":
        if cols < 2 or rows < 2:
            raise BoardSpecError(f"--board {spec!r}: a checkerboard needs >= 2x2 inner corners")
        return Board("checkerboard", cols, rows, square)
    name = "DICT_" + parts[4].upper().removeprefix("DICT_")
    if not hasattr(cv2.aruco, name) or not name.startswith("DICT_"):
        raise BoardSpecError(f"--board {spec!r}: unknown ArUco dictionary {parts[4]!r} "
                             "(e.g. 4X4_50, 5X5_100, 6X6_250, ARUCO_ORIGINAL)")
    if cols < 3 or rows < 3 or not (0 < marker < square):
        raise BoardSpecError(f"--board {spec!r}: a ChArUco board needs >= 3x3 squares and "
                             "0 < MARKER_MM < SQUARE_MM")
    board = Board("charuco", cols, rows, square, marker, name)
    n_markers = (cols * rows) // 2
    if n_markers > cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList.shape[0]:
        raise BoardSpecError(f"--board {spec!r}: {n_markers} markers do not fit in {name}")
    return board


# --------------------------------------------------------------------------- detection


def detect_board(image: np.ndarray, board: Board, min_corners: int = 6
                 ) -> tuple[np.ndarray, np.ndarray] | None:
    """Board corners in one image.

    Args:
        image: ``(H, W)`` grey or ``(H, W, 3)`` BGR uint8.
        min_corners: fewer detected ChArUco corners count as "not found".
    Returns:
        ``ids`` ``(n,)`` int and ``corners`` ``(n, 2)`` float64 image pixels (x, y), or
        ``None`` when the board was not found. A checkerboard is found whole or not at all.
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if board.kind == "charuco":
        return _detect_charuco(grey, board, min_corners)
    corners = _detect_checkerboard(grey, board)
    if corners is None:
        return None
    return np.arange(board.n_corners), _canonical_order(grey, corners, board)


def _detect_checkerboard(grey: np.ndarray, board: Board) -> np.ndarray | None:
    size = (board.cols, board.rows)
    scale = min(1.0, _DETECT_MAX_SIDE / max(grey.shape))
    small = grey if scale == 1.0 else cv2.resize(grey, None, fx=scale, fy=scale,
                                                 interpolation=cv2.INTER_AREA)
    if not cv2.checkChessboard(small, size):  # ~10 ms: skips most frames without a board
        return None
    # The exhaustive search finds tilted boards the default misses; the sub-pixel accuracy
    # comes from cornerSubPix on the full-size image (CALIB_CB_ACCURACY would triple the cost).
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE
    ok, corners = cv2.findChessboardCornersSB(small, size, flags=flags)
    if not ok:
        return None
    # Back to full-size pixel coordinates (centres at integers), then refine there.
    corners = (corners.reshape(-1, 2) + 0.5) / scale - 0.5
    spacing = np.min(np.linalg.norm(np.diff(corners.reshape(board.rows, board.cols, 2),
                                            axis=1), axis=-1))
    win = int(np.clip(spacing / 4, 2, 15))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    corners = cv2.cornerSubPix(grey, corners.astype(np.float32).reshape(-1, 1, 2),
                               (win, win), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(np.float64)


def _canonical_order(grey: np.ndarray, corners: np.ndarray, board: Board) -> np.ndarray:
    grid = corners.reshape(board.rows, board.cols, 2)
    a, b = grid[0, 1] - grid[0, 0], grid[1, 0] - grid[0, 0]
    if a[0] * b[1] - a[1] * b[0] < 0:  # mirrored labelling: columns run right-to-left
        grid = grid[:, ::-1]
    if not board.symmetric and _first_square_is_light(grey, grid):
        grid = grid[::-1, ::-1]  # turned by 180 deg
    return grid.reshape(-1, 2).copy()


def _square_mean(grey: np.ndarray, quad: np.ndarray) -> float:
    """Mean intensity inside the middle half of the quadrilateral ``quad`` ``(4, 2)``."""
    centre = quad.mean(axis=0)
    inner = centre + 0.5 * (quad - centre)
    mask = np.zeros(grey.shape, np.uint8)
    cv2.fillConvexPoly(mask, np.round(inner).astype(np.int32), 1)
    if not mask.any():
        return float(grey[int(round(centre[1])), int(round(centre[0]))])
    return float(grey[mask.astype(bool)].mean())


def _first_square_is_light(grey: np.ndarray, grid: np.ndarray) -> bool:
    """Is inner square (0, 0) lighter than its neighbour (0, 1) (or (1, 0))?"""
    def quad(r, c):
        return np.array([grid[r, c], grid[r, c + 1], grid[r + 1, c + 1], grid[r + 1, c]])

    first = _square_mean(grey, quad(0, 0))
    other = _square_mean(grey, quad(0, 1) if grid.shape[1] > 2 else quad(1, 0))
    return first > other


def _detect_charuco(grey: np.ndarray, board: Board, min_corners: int):
    detector = cv2.aruco.CharucoDetector(board._cv_charuco())
    corners, ids, _, _ = detector.detectBoard(grey)
    if ids is None or len(ids) < min_corners:
        return None
    return ids.reshape(-1).astype(np.int64), corners.reshape(-1, 2).astype(np.float64)


# --------------------------------------------------------------------------- synthetic views


def render_board_view(board: Board, K: np.ndarray, R_board: np.ndarray, t_board: np.ndarray,
                      image_size: tuple[int, int], px_per_square: int = 60,
                      background: int = 128) -> np.ndarray:
    """Image ``(H, W)`` uint8 of the board seen by a pinhole camera (no distortion).

    A board seen from behind (its z axis, into the printed face, pointing at the camera)
    shows the blank back of the sheet, as a real, opaque board would.

    Args:
        K: ``(3, 3)``. R_board, t_board: board frame -> camera (``x_cam = R x_board + t``).
        image_size: ``(W, H)``.
    """
    image, H_img = board.render(px_per_square)
    if float(R_board[:, 2] @ t_board) <= 0:  # printed face turned away from the camera
        image = np.full_like(image, 255)
    H_cam = K @ np.column_stack((R_board[:, 0], R_board[:, 1], t_board))  # board mm -> px
    # Render at twice the size and average 2x2 blocks: anti-aliased edges, as a lens gives.
    up = np.array([[2.0, 0, 0.5], [0, 2.0, 0.5], [0, 0, 1]])  # px -> 2x px (centres)
    H = up @ H_cam @ np.linalg.inv(H_img)
    big = (2 * image_size[0], 2 * image_size[1])
    out = cv2.warpPerspective(image, H, big, flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=background)
    # Outside the board's (white-margined) sheet: a flat grey background.
    return cv2.resize(out, tuple(image_size), interpolation=cv2.INTER_AREA)
