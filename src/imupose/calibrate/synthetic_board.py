"""Synthetic board sessions with known truth, for tests and benchmarks of the board
calibrations: a rig of cameras, a board moved through the volume, and the images each
camera would record (OpenCV drawing, :func:`~imupose.calibrate.board.render_board_view`)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from imupose.calibrate.board import Board, render_board_view
from imupose.geometry.camera import Camera


@dataclass
class BoardSession:
    """``images[v][f]`` ``(H, W)`` uint8 of camera ``v`` at frame ``f``; the board's true
    pose at frame ``f`` is ``board_R[f]`` ``(3, 3)``, ``board_t[f]`` ``(3,)`` (board ->
    world, mm)."""

    cameras: list[Camera]
    board: Board
    board_R: np.ndarray
    board_t: np.ndarray
    images: list[list[np.ndarray]]


def random_board_poses(n: int, rng: np.random.Generator, centre=(0.0, 0.0, 1100.0),
                       half_extent=(600.0, 600.0, 400.0), max_elevation_deg: float = 35.0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """``n`` board poses (board -> world) in a box around ``centre`` (world z up), the
    printed face turned towards a random horizontal direction (tilted up or down by at
    most ``max_elevation_deg``), rotated randomly in its plane."""
    Rs, ts = [], []
    for _ in range(n):
        az = rng.uniform(0, 2 * np.pi)
        el = np.radians(rng.uniform(-max_elevation_deg, max_elevation_deg))
        normal = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        z = -normal  # board z points into the printed face
        a = np.cross(z, [0.0, 0.0, 1.0])
        a /= np.linalg.norm(a)
        b = np.cross(z, a)
        roll = rng.uniform(0, 2 * np.pi)
        x = np.cos(roll) * a + np.sin(roll) * b
        Rs.append(np.column_stack((x, np.cross(z, x), z)))
        ts.append(np.asarray(centre) + rng.uniform(-1, 1, 3) * np.asarray(half_extent))
    return np.stack(Rs), np.stack(ts)


def board_centre_offset(board: Board) -> np.ndarray:
    """``(3,)`` board-frame point at the middle of the corners (to centre a pose on it)."""
    return board.object_points().mean(axis=0)


def render_session(cameras: list[Camera], board: Board, board_R: np.ndarray,
                   board_t: np.ndarray, noise_grey: float = 0.0, blur_px: float = 0.0,
                   seed: int = 0, px_per_square: int = 60) -> BoardSession:
    """Render every camera at every board pose; then blur (Gaussian sigma ``blur_px``)
    and add Gaussian pixel noise of ``noise_grey`` grey levels (of 255)."""
    rng = np.random.default_rng(seed)
    images = []
    for cam in cameras:
        per_cam = []
        for Rb, tb in zip(board_R, board_t):
            R_cb = cam.R @ Rb
            t_cb = cam.R @ tb + cam.t
            im = render_board_view(board, cam.K, R_cb, t_cb, cam.image_size, px_per_square)
            if blur_px > 0:
                im = cv2.GaussianBlur(im, (0, 0), blur_px)
            if noise_grey > 0:
                im = np.clip(im + rng.normal(0, noise_grey, im.shape), 0, 255).astype(np.uint8)
            per_cam.append(im)
        images.append(per_cam)
    return BoardSession(list(cameras), board, np.asarray(board_R), np.asarray(board_t), images)


def true_corners(session: BoardSession, v: int, f: int) -> np.ndarray:
    """``(n_corners, 2)`` true pixel positions of the board corners in camera v, frame f."""
    X = session.board.object_points() @ session.board_R[f].T + session.board_t[f]
    return session.cameras[v].project(X)
