"""Evaluate estimates (``imupose estimate`` output) against a ground-truth bundle.

An estimate file (``.npz``) holds ``poses_3d`` ``(N, J, 3)`` mm, ``skeleton`` (preset
name) and ``method`` (str), optionally ``joints_2d`` ``(N, V, J, 2)`` image pixels (the
2D detections the method used), ``confidence_2d`` ``(N, V, J)``, ``fused_heatmaps`` and
``frame_ids`` ``(N,)`` (unique), ``fps`` (a finite number > 0). Frames are matched to
the ground truth by ``frame_ids`` when both have them, else by position. NaN marks a
missing joint (left out of the means, and counted in a note); an infinite coordinate or
one beyond :data:`MAX_COORDINATE` is not a measurement and the file is refused, as are
repeated frame ids (each would be scored against the same ground-truth frame).

Tables (paper layout, see :mod:`imupose.tables`): MPJPE and PA-MPJPE by joint type; PCKh
@1/2, @1/6, @1/12 of the 2D detections (threshold ``t * 300 mm`` at the root's depth,
original-image pixels) when the estimate has ``joints_2d`` and the ground truth has 3D
joints.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from imupose.errors import InputFileError
from imupose.formats.bundle import Bundle
from imupose.geometry.camera import project_points
from imupose.metrics import (
    PCKH_THRESHOLDS,
    joint_errors,
    missing_predictions,
    pa_joint_errors,
    pckh_correct,
    pckh_threshold_px,
)
from imupose.skeleton import SKELETONS, Skeleton, get_skeleton
from imupose.tables import Table, joint_group_table

# Larger coordinates (mm for poses_3d, pixels for joints_2d) are broken values, not
# estimates: squared in the errors they overflow to inf.
MAX_COORDINATE = 1e8


def _check_finite(path, key: str, values: np.ndarray, unit: str) -> None:
    with np.errstate(invalid="ignore"):
        bad = np.abs(values) > MAX_COORDINATE  # NaN compares False: missing is fine
    if bad.any():
        where = np.argwhere(bad)[0]
        raise InputFileError(path, f"key {key!r}",
                             f"finite coordinates within +-{MAX_COORDINATE:g} {unit} (NaN "
                             "for a missing joint)",
                             f"{values[tuple(where)]} at index {tuple(int(i) for i in where)}"
                             f" ({int(bad.sum())} such values)")


def read_estimate(path: str | os.PathLike) -> dict:
    """Read and validate an estimate ``.npz`` (keys in the module doc)."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "file", "an existing .npz estimate", "no such file")
    try:
        archive = np.load(path, allow_pickle=False)
        if not isinstance(archive, np.lib.npyio.NpzFile):
            raise ValueError("not an npz")
        with archive:
            data = {k: archive[k] for k in archive.files}
    except Exception as e:
        raise InputFileError(path, "file", "a .npz estimate written by imupose estimate",
                             f"unreadable ({type(e).__name__})") from None
    for key in ("poses_3d", "skeleton"):
        if key not in data:
            raise InputFileError(path, f"key {key!r}", "present", f"keys {sorted(data)}")
    name = data["skeleton"]
    if name.ndim != 0 or name.dtype.kind != "U" or str(name) not in SKELETONS:
        raise InputFileError(path, "key 'skeleton'", f"one of {sorted(SKELETONS)}", repr(name))
    skeleton = get_skeleton(str(name))
    poses = data["poses_3d"]
    J = skeleton.num_joints
    if poses.dtype.kind not in "fiu" or poses.ndim != 3 or poses.shape[1:] != (J, 3):
        raise InputFileError(path, "key 'poses_3d'", f"float (N, {J}, 3) mm", poses.shape)
    N = len(poses)
    poses = poses.astype(np.float64)
    _check_finite(path, "poses_3d", poses, "mm")
    out = {"skeleton": skeleton, "poses_3d": poses,
           "method": str(data.get("method", path.stem))}
    if "joints_2d" in data:
        j2 = data["joints_2d"]
        if j2.dtype.kind not in "fiu" or j2.ndim != 4 or j2.shape[0] != N or j2.shape[2:] != (
            J, 2
        ):
            raise InputFileError(path, "key 'joints_2d'", f"float (N={N}, V, {J}, 2)", j2.shape)
        out["joints_2d"] = j2.astype(np.float64)
        _check_finite(path, "joints_2d", out["joints_2d"], "px")
    if "frame_ids" in data:
        ids = data["frame_ids"]
        if ids.dtype.kind not in "iu" or ids.shape != (N,):
            raise InputFileError(path, "key 'frame_ids'", f"int (N={N},)", ids.shape)
        _check_unique(path, "frame_ids", ids)
        out["frame_ids"] = ids.astype(np.int64)
    if "fps" in data:
        fps = data["fps"]
        value = float(fps) if fps.shape == () and fps.dtype.kind in "fiu" else None
        if value is None or not (np.isfinite(value) and value > 0):
            raise InputFileError(path, "key 'fps'", "a finite frame rate > 0 (scalar)",
                                 repr(fps.tolist()) if fps.size < 5 else fps.shape)
        out["fps"] = value
    out["path"] = str(path)
    return out


def _check_unique(path, key: str, ids: np.ndarray) -> None:
    values, counts = np.unique(ids, return_counts=True)
    if (counts > 1).any():
        rep = values[counts > 1]
        raise InputFileError(path, f"key {key!r}", "unique frame ids (one estimate per frame)",
                             f"{len(rep)} repeated, e.g. {rep[:3].tolist()} "
                             f"({int(counts.max())} times)")


def _match_frames(est: dict, gt: Bundle, gt_path=None) -> np.ndarray:
    """Indices into ``gt``'s frames of the estimate's frames."""
    N = len(est["poses_3d"])
    if "frame_ids" in est and gt.frame_ids is not None:
        _check_unique(est.get("path"), "frame_ids", est["frame_ids"])
        _check_unique(gt_path, "frame_ids", np.asarray(gt.frame_ids))
        lookup = {int(f): i for i, f in enumerate(gt.frame_ids)}
        missing = [int(f) for f in est["frame_ids"] if int(f) not in lookup]
        if missing:
            raise InputFileError(est.get("path"), "key 'frame_ids'",
                                 "frames present in the ground-truth bundle",
                                 f"{len(missing)} unknown, e.g. {missing[:3]}")
        return np.array([lookup[int(f)] for f in est["frame_ids"]], dtype=np.int64)
    if N != gt.num_frames:
        raise InputFileError(est.get("path"), "key 'poses_3d'",
                             f"N = {gt.num_frames} frames as the ground truth", f"N = {N}")
    return np.arange(N)


def gt_joints_2d(gt: Bundle) -> np.ndarray | None:
    """Ground-truth 2D joints ``(N, V, J, 2)``: stored, or projected from ``joints_3d``."""
    if gt.joints_2d is not None:
        return gt.joints_2d
    if gt.joints_3d is None:
        return None
    return project_points(gt.joints_3d[:, None], gt.K[None], gt.dist[None], gt.R[None],
                          gt.t[None])


def evaluate(estimates: list[dict], gt: Bundle, gt_path: str | None = None) -> list[Table]:
    """MPJPE / PA-MPJPE (and PCKh) tables; one row per estimate (method).

    Args:
        estimates: dicts as :func:`read_estimate` returns (or :func:`imupose.pipelines.estimate.
            estimate` with ``skeleton`` resolved).
        gt: the ground-truth bundle (needs ``joints_3d``); ``gt_path`` names it in errors.
    """
    if gt.joints_3d is None:
        raise InputFileError(gt_path, "key 'joints_3d'",
                             "present in the --gt bundle (N, J, 3) mm", "missing")
    _check_finite(gt_path, "joints_3d", np.asarray(gt.joints_3d, dtype=np.float64), "mm")
    skeleton: Skeleton = gt.skeleton
    errors, pa_errors, pck_rows, notes = {}, {}, {}, []
    gt_2d = gt_joints_2d(gt)
    for est in estimates:
        if est["skeleton"].name != skeleton.name:
            raise InputFileError(est.get("path"), "key 'skeleton'",
                                 f"{skeleton.name!r} as the ground truth",
                                 repr(est["skeleton"].name))
        label = _unique(est["method"], errors)
        frames = _match_frames(est, gt, gt_path)
        truth = gt.joints_3d[frames]
        pred = est["poses_3d"]
        errors[label] = joint_errors(pred, truth)  # (N, J)
        pa_errors[label] = pa_joint_errors(pred, truth)
        missing = missing_predictions(pred, truth)
        if missing:
            notes.append(f"{label}: {missing} joint predictions missing (NaN), left out")
        if "joints_2d" in est and gt_2d is not None:
            det = est["joints_2d"]
            if det.shape[1] != gt.num_views:
                raise InputFileError(est.get("path"), "key 'joints_2d'",
                                     f"V = {gt.num_views} views", f"V = {det.shape[1]}")
            vis = None if gt.visibility is None else gt.visibility[frames]
            root = truth[:, skeleton.root]
            for name, frac in PCKH_THRESHOLDS.items():
                radius = pckh_threshold_px(root, gt.K, gt.R, gt.t, frac)  # (N, V)
                pck_rows[f"{label} @{name}"] = pckh_correct(
                    det, gt_2d[frames], radius[..., None], vis
                )
    tables = [
        joint_group_table("MPJPE", errors, skeleton, unit="mm"),
        joint_group_table("PA-MPJPE", pa_errors, skeleton, unit="mm"),
    ]
    tables[0].notes.extend(notes)
    if pck_rows:
        tables.append(joint_group_table("PCKh of the 2D detections", pck_rows, skeleton,
                                        unit="%", scale=100.0))
    return tables


def _unique(label: str, taken: dict) -> str:
    out, k = label, 2
    while out in taken:
        out, k = f"{label} ({k})", k + 1
    return out
