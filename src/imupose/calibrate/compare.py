r"""Compare a calibrated rig with a reference rig after a similarity alignment.

A calibration from a person or a board fixes its own world frame (and, from a person, its
own scale), so rigs are compared after the similarity ``x_ref = s Q x_est + T`` that best
maps the estimated camera centres onto the reference ones (Umeyama 1991, least squares over
the centres, never a reflection). Per camera::

    centre error       |s Q C_est + T - C_ref|                       mm
    orientation error  angle of (R_est Q^T) R_ref^T                  degrees

(``R_est Q^T`` is the estimated world -> camera rotation expressed in the reference world).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imupose.errors import ShapeError


def similarity_transform(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """``(s, Q (3, 3), T (3,))`` minimising ``sum |s Q src_i + T - dst_i|^2`` (Umeyama).

    Args:
        src, dst: ``(N, 3)`` corresponding points, N >= 3 and not all on a line.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ShapeError(f"similarity_transform: expected two (N >= 3, 3) arrays, got "
                         f"{src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    cov = b.T @ a / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or 1.0])
    Q = U @ S @ Vt
    var = (a**2).sum() / len(src)
    s = float(np.trace(np.diag(D) @ S) / var)
    return s, Q, mu_d - s * Q @ mu_s


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations -> ``(...)`` angles in degrees."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


@dataclass(frozen=True)
class RigErrors:
    """Per-camera errors of an estimated rig against a reference (module doc).

    Attributes:
        center_mm: ``(V,)``. angle_deg: ``(V,)``. scale: ``s`` of the alignment (1 = the
        estimate's metric scale is right). R_aligned, t_aligned: the estimated rig in the
        reference world.
    """

    center_mm: np.ndarray
    angle_deg: np.ndarray
    scale: float
    R_aligned: np.ndarray
    t_aligned: np.ndarray


def compare_rigs(R_est, t_est, R_ref, t_ref) -> RigErrors:
    """Errors of rig ``(R_est (V,3,3), t_est (V,3))`` against ``(R_ref, t_ref)`` (mm, deg)."""
    R_est, t_est = np.asarray(R_est, np.float64), np.asarray(t_est, np.float64)
    R_ref, t_ref = np.asarray(R_ref, np.float64), np.asarray(t_ref, np.float64)
    C_est = -np.einsum("vji,vj->vi", R_est, t_est)
    C_ref = -np.einsum("vji,vj->vi", R_ref, t_ref)
    s, Q, T = similarity_transform(C_est, C_ref)
    C_al = s * C_est @ Q.T + T
    R_al = R_est @ Q.T
    t_al = -np.einsum("vij,vj->vi", R_al, C_al)
    return RigErrors(
        center_mm=np.linalg.norm(C_al - C_ref, axis=-1),
        angle_deg=rotation_angle_deg(R_al @ R_ref.transpose(0, 2, 1)),
        scale=s, R_aligned=R_al, t_aligned=t_al)
