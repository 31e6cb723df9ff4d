r"""Figures of a video run without ground truth: reprojection errors and limb lengths.

Reprojection error of view ``v``, joint ``j``, instant ``n``: the image-pixel distance
between the 3D joint projected into ``v`` and the 2D detection there, counted only where
the detection's confidence (heatmap peak) is at least ``min_confidence``. Limb lengths
are ``|X_child - X_parent|`` per instant; a rigid person keeps them constant, so their
spread over the sequence measures the 3D noise.
"""

from __future__ import annotations

import numpy as np
import torch

from imupose.geometry.rig import Rig
from imupose.geometry.triangulate import reprojection_error
from imupose.skeleton import Skeleton


def reprojection_errors(poses_3d: np.ndarray, joints_2d: np.ndarray, confidence: np.ndarray,
                        rig: Rig, min_confidence: float = 0.5) -> np.ndarray:
    """``(N, V, J)`` pixels, NaN where the detection is unsure or the 3D joint missing.

    Args:
        poses_3d: ``(N, J, 3)`` mm; joints_2d: ``(N, V, J, 2)`` px; confidence ``(N, V, J)``;
            rig: the ``V`` cameras.
    """
    err = reprojection_error(torch.from_numpy(np.asarray(poses_3d, np.float64)),
                             torch.from_numpy(np.asarray(joints_2d, np.float64)),
                             *rig.to_tensors()).numpy()  # (N, V, J)
    return np.where(np.asarray(confidence) >= min_confidence, err, np.nan)


def reprojection_summary(errors: np.ndarray, names: list[str]) -> list[dict]:
    """Per view: ``median``, ``p90`` (px) and ``count`` of the finite ``(N, V, J)`` errors;
    a last row ``all``."""
    rows = []
    for v, name in enumerate([*names, "all"]):
        e = errors[:, v] if v < len(names) else errors
        e = e[np.isfinite(e)]
        rows.append({"view": name, "median_px": float(np.median(e)) if e.size else np.nan,
                     "p90_px": float(np.percentile(e, 90)) if e.size else np.nan,
                     "count": int(e.size)})
    return rows


def limb_lengths(poses_3d: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """``(N, J-1)`` mm, one column per limb of ``skeleton.limbs`` (NaN if a joint is)."""
    limbs = np.array(skeleton.limbs).reshape(-1, 2)
    return np.linalg.norm(poses_3d[:, limbs[:, 1]] - poses_3d[:, limbs[:, 0]], axis=-1)


def limb_summary(poses_3d: np.ndarray, skeleton: Skeleton) -> list[dict]:
    """Per limb: median, std, p10, p90 and p90 - p10 (mm) over the instants."""
    L = limb_lengths(poses_3d, skeleton)
    rows = []
    for i, (p, c) in enumerate(skeleton.limbs):
        x = L[:, i][np.isfinite(L[:, i])]
        q = np.percentile(x, [10, 50, 90]) if x.size else np.full(3, np.nan)
        rows.append({"limb": f"{skeleton.joint_names[p]}-{skeleton.joint_names[c]}",
                     "median_mm": float(q[1]), "std_mm": float(x.std()) if x.size else np.nan,
                     "p10_mm": float(q[0]), "p90_mm": float(q[2]),
                     "spread_mm": float(q[2] - q[0]), "count": int(x.size)})
    return rows


def format_table(rows: list[dict], columns: list[str], floats: str = "{:.1f}") -> str:
    """A plain fixed-width text table of ``rows`` (dicts) in ``columns`` order."""
    cells = [[floats.format(r[c]) if isinstance(r[c], float) else str(r[c]) for c in columns]
             for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    line = "  ".join(c.rjust(w) for c, w in zip(columns, widths))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(x.rjust(w) for x, w in zip(row, widths)) for row in cells]
    return "\n".join(out)
