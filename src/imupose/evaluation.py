r"""Scoring estimates against ground truth: the one place that makes the paper's tables.

The demo (:mod:`imupose.pipelines.demo`), ``imupose evaluate``
(:mod:`imupose.pipelines.evaluate`) and training validation
(:mod:`imupose.training.validation`) all score here, so the same estimate and ground truth
give the same numbers whichever of them prints them.

Metrics (:mod:`imupose.metrics`): MPJPE and PA-MPJPE (world mm) per joint, PCKh@t of the
2D detections (original-image pixels, threshold ``t * 300 mm`` at the root's camera depth,
t in 1/2, 1/6, 1/12). Tables: the paper's joint-type layout (:mod:`imupose.tables`).

Mask policy (:class:`MaskPolicy`), stated under every PCKh table:

- which joints count for PCKh (:class:`PCKhJoints`): ``in-image`` (default; the demo's
  Table 1): every joint whose true 2D position lies inside the view's image, occluded or
  not; ``visible``: only those the ground truth marks visible (and inside the image);
  ``known``: every joint with known ground truth, wherever it projects (training
  validation, whose batches carry no image size).
- how a missing (NaN) 2D prediction of a counted joint scores (:class:`MissingPrediction`):
  ``wrong`` (default, the paper's PCKh: not detected is not correct) or ``left-out``.

For MPJPE / PA-MPJPE a NaN prediction has no error in mm: it is left out of the means and
counted in a note under the table ("k joint predictions missing (NaN), left out"); joints
unknown in the ground truth are left out everywhere.

Frames are matched to the ground truth by :func:`match_frames` (``frame_ids`` when both
sides have them, else by position).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from imupose.errors import InputFileError
from imupose.formats.bundle import Bundle
from imupose.formats.estimate_file import MAX_COORDINATE, Estimate, check_unique_ids
from imupose.geometry.camera import project_points
from imupose.metrics import (
    PCKH_THRESHOLDS,
    joint_errors,
    missing_predictions,
    pa_joint_errors,
    pckh_correct,
    pckh_threshold_px,
)
from imupose.skeleton import Skeleton
from imupose.tables import Table, joint_group_table


class PCKhJoints(str, enum.Enum):
    """Which joints count for PCKh (module doc)."""

    IN_IMAGE = "in-image"
    VISIBLE = "visible"
    KNOWN = "known"


class MissingPrediction(str, enum.Enum):
    """How a NaN 2D prediction of a counted joint scores for PCKh."""

    WRONG = "wrong"
    LEFT_OUT = "left-out"


_JOINTS_NOTE = {
    PCKhJoints.IN_IMAGE: "every joint inside the image, occluded or not",
    PCKhJoints.VISIBLE: "only the joints visible in the view (inside the image, not occluded)",
    PCKhJoints.KNOWN: "every joint with known ground truth, inside the image or not",
}


@dataclass(frozen=True)
class MaskPolicy:
    """The explicit rules of which predictions PCKh scores (module doc)."""

    pckh_joints: PCKhJoints = PCKhJoints.IN_IMAGE
    missing_2d: MissingPrediction = MissingPrediction.WRONG

    def __post_init__(self) -> None:
        object.__setattr__(self, "pckh_joints", PCKhJoints(self.pckh_joints))
        object.__setattr__(self, "missing_2d", MissingPrediction(self.missing_2d))

    def note(self) -> str:
        """The line printed under a PCKh table."""
        text = ("2D detections in original-image pixels; threshold t x 300 mm at the root's "
                f"depth; {_JOINTS_NOTE[self.pckh_joints]}.")
        if self.missing_2d is MissingPrediction.LEFT_OUT:
            text += " Missing (NaN) detections left out."
        return text


DEFAULT_POLICY = MaskPolicy()


# --------------------------------------------------------------------------- masks


def in_image(joints_2d: np.ndarray, image_size: np.ndarray | None) -> np.ndarray:
    """``(N, V, J)`` bool: the 2D joint is known and (with ``image_size`` ``(V, 2)``
    (width, height)) inside the view's image, pixel centres at integers.

    Args:
        joints_2d: ``(N, V, J, 2)`` image pixels, NaN where unknown.
    """
    j2 = np.asarray(joints_2d, dtype=np.float64)
    known = np.isfinite(j2).all(-1)
    if image_size is None:
        return known
    size = np.asarray(image_size, dtype=np.float64)[None, :, None, :]  # (1, V, 1, 2)
    with np.errstate(invalid="ignore"):
        return known & np.all((j2 >= -0.5) & (j2 <= size - 0.5), axis=-1)


def gt_joints_2d(gt: Bundle) -> np.ndarray | None:
    """Ground-truth 2D joints ``(N, V, J, 2)``: stored, or projected from ``joints_3d``."""
    if gt.joints_2d is not None:
        return gt.joints_2d
    if gt.joints_3d is None:
        return None
    return project_points(gt.joints_3d[:, None], gt.K[None], gt.dist[None], gt.R[None],
                          gt.t[None])


def pckh_mask(truth_2d: np.ndarray, policy: MaskPolicy, image_size=None,
              visibility=None) -> tuple[np.ndarray, list[str]]:
    """``(N, V, J)`` bool joints that count for PCKh under ``policy``, and notes.

    Args:
        truth_2d: ``(N, V, J, 2)`` ground-truth image pixels.
        image_size: ``(V, 2)`` (width, height) or None (unknown: every known joint).
        visibility: ``(N, V, J)`` bool or None (``visible`` then falls back to in-image).
    """
    notes: list[str] = []
    if policy.pckh_joints is PCKhJoints.KNOWN:
        return in_image(truth_2d, None), notes
    if image_size is None:
        notes.append("no image size in the ground truth: every known joint counted")
    mask = in_image(truth_2d, image_size)
    if policy.pckh_joints is PCKhJoints.VISIBLE:
        if visibility is None:
            notes.append("no visibility in the ground truth: every joint inside the image "
                         "counted")
        else:
            mask &= np.asarray(visibility, dtype=bool)
    return mask, notes


def pckh_outcomes(pred_2d, truth_2d, root_3d, K, R, t, mask, policy: MaskPolicy
                  ) -> dict[str, np.ndarray]:
    """Per-joint PCKh outcomes ``{"1/2": (N, V, J) 1/0/NaN, ...}`` (NaN: not counted).

    Args:
        pred_2d, truth_2d: ``(N, V, J, 2)`` image pixels.
        root_3d: ``(N, 3)`` ground-truth root, world mm; K, R, t: ``(V, ...)`` cameras.
        mask: ``(N, V, J)`` bool joints that count (:func:`pckh_mask`).
    """
    pred_2d = np.asarray(pred_2d, dtype=np.float64)
    if policy.missing_2d is MissingPrediction.LEFT_OUT:
        mask = mask & np.isfinite(pred_2d).all(-1)
    out = {}
    for name, frac in PCKH_THRESHOLDS.items():
        radius = pckh_threshold_px(root_3d, K, R, t, frac)  # (N, V)
        out[name] = pckh_correct(pred_2d, truth_2d, radius[..., None], mask)
    return out


def bundle_pckh_outcomes(pred_2d, gt: Bundle, policy: MaskPolicy = DEFAULT_POLICY,
                         frames: np.ndarray | None = None
                         ) -> tuple[dict[str, np.ndarray], list[str]]:
    """:func:`pckh_outcomes` of ``pred_2d`` ``(n, V, J, 2)`` against frames ``frames``
    (default all) of ``gt`` (needs ``joints_3d``); returns the outcomes and notes."""
    frames = np.arange(gt.num_frames) if frames is None else np.asarray(frames)
    truth = gt_joints_2d(gt)[frames]
    vis = None if gt.visibility is None else gt.visibility[frames]
    mask, notes = pckh_mask(truth, policy, gt.image_size, vis)
    root = gt.joints_3d[frames][:, gt.skeleton.root]
    return pckh_outcomes(pred_2d, truth, root, gt.K, gt.R, gt.t, mask, policy), notes


# --------------------------------------------------------------------------- tables


def pckh_table(title: str, joints_2d: dict[str, np.ndarray], gt: Bundle,
               policy: MaskPolicy = DEFAULT_POLICY, frames: dict | None = None) -> Table:
    """Table 1 layout: rows ``"<label> @1/2"``, ``@1/6``, ``@1/12`` per entry of
    ``joints_2d`` (label -> ``(n, V, J, 2)`` detections, image px) against ``gt``.

    Args:
        frames: label -> indices into ``gt``'s frames of that entry (default: all, in
            order).
    """
    rows, notes = {}, []
    for label, det in joints_2d.items():
        outcomes, extra = bundle_pckh_outcomes(det, gt, policy, (frames or {}).get(label))
        notes += [n for n in extra if n not in notes]
        rows.update({f"{label} @{name}": ok for name, ok in outcomes.items()})
    table = joint_group_table(title, rows, gt.skeleton, unit="%", scale=100.0)
    table.notes.append(policy.note())
    table.notes.extend(notes)
    return table


def missing_notes(poses: dict[str, np.ndarray], truth: dict[str, np.ndarray] | np.ndarray
                  ) -> list[str]:
    """``"<label>: k joint predictions missing (NaN), left out"`` for each label with any."""
    out = []
    for label, pred in poses.items():
        t = truth[label] if isinstance(truth, dict) else truth
        k = missing_predictions(pred, t)
        if k:
            out.append(f"{label}: {k} joint predictions missing (NaN), left out")
    return out


def mpjpe_table(title: str, poses: dict[str, np.ndarray], truth, skeleton: Skeleton) -> Table:
    """MPJPE by joint type; ``truth`` ``(N, J, 3)`` or label -> ``(N, J, 3)`` (matched
    frames); NaN predictions left out and counted in the notes."""
    def gt_of(label):
        return truth[label] if isinstance(truth, dict) else truth

    table = joint_group_table(title, {k: joint_errors(p, gt_of(k)) for k, p in poses.items()},
                              skeleton, unit="mm")
    table.notes.extend(missing_notes(poses, truth))
    return table


def pa_mpjpe_table(title: str, poses: dict[str, np.ndarray], truth, skeleton: Skeleton
                   ) -> Table:
    """PA-MPJPE (per-frame similarity Procrustes) by joint type; arguments as
    :func:`mpjpe_table`."""
    def gt_of(label):
        return truth[label] if isinstance(truth, dict) else truth

    return joint_group_table(title, {k: pa_joint_errors(p, gt_of(k)) for k, p in poses.items()},
                             skeleton, unit="mm")


# --------------------------------------------------------------------------- estimates


def match_frames(est: Estimate, gt: Bundle, gt_path=None) -> np.ndarray:
    """Indices into ``gt``'s frames of the estimate's frames (``frame_ids`` when both have
    them, else by position); :class:`InputFileError` naming the file when they do not fit."""
    if est.frame_ids is not None and gt.frame_ids is not None:
        check_unique_ids(gt_path, "frame_ids", np.asarray(gt.frame_ids))
        lookup = {int(f): i for i, f in enumerate(gt.frame_ids)}
        missing = [int(f) for f in est.frame_ids if int(f) not in lookup]
        if missing:
            raise InputFileError(est.path, "key 'frame_ids'",
                                 "frames present in the ground-truth bundle",
                                 f"{len(missing)} unknown, e.g. {missing[:3]}")
        return np.array([lookup[int(f)] for f in est.frame_ids], dtype=np.int64)
    if est.num_frames != gt.num_frames:
        raise InputFileError(est.path, "key 'poses_3d'",
                             f"N = {gt.num_frames} frames as the ground truth",
                             f"N = {est.num_frames}")
    return np.arange(est.num_frames)


def check_ground_truth(gt: Bundle, gt_path=None) -> None:
    """The ground truth can score 3D estimates: ``joints_3d`` present and finite-or-NaN."""
    if gt.joints_3d is None:
        raise InputFileError(gt_path, "key 'joints_3d'",
                             "present in the --gt bundle (N, J, 3) mm", "missing")
    j3 = np.asarray(gt.joints_3d, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        bad = np.abs(j3) > MAX_COORDINATE
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputFileError(gt_path, "key 'joints_3d'",
                             f"finite coordinates within +-{MAX_COORDINATE:g} mm (NaN for a "
                             "missing joint)", f"{j3[where]} at index {where}")


def unique_label(label: str, taken) -> str:
    """``label``, or ``"label (2)"``, ``"label (3)"``... if ``taken`` has it."""
    out, k = label, 2
    while out in taken:
        out, k = f"{label} ({k})", k + 1
    return out


def evaluate(estimates: list[Estimate], gt: Bundle, gt_path: str | None = None,
             policy: MaskPolicy = DEFAULT_POLICY) -> list[Table]:
    """MPJPE, PA-MPJPE and (for estimates with ``joints_2d``) PCKh tables, one row (PCKh:
    three) per estimate, labelled by its ``method``.

    Args:
        estimates: :class:`Estimate` objects (read with
            :func:`imupose.formats.estimate_file.load_estimate` or from ``estimate()``).
        gt: the ground-truth bundle (needs ``joints_3d``); ``gt_path`` names it in errors.
        policy: the PCKh mask policy (module doc).
    """
    check_ground_truth(gt, gt_path)
    skeleton = gt.skeleton
    poses, truth, det, det_frames = {}, {}, {}, {}
    for est in estimates:
        if est.skeleton.name != skeleton.name:
            raise InputFileError(est.path, "key 'skeleton'",
                                 f"{skeleton.name!r} as the ground truth",
                                 repr(est.skeleton.name))
        label = unique_label(est.method, poses)
        frames = match_frames(est, gt, gt_path)
        poses[label], truth[label] = est.poses_3d, gt.joints_3d[frames]
        if est.joints_2d is not None:
            if est.joints_2d.shape[1] != gt.num_views:
                raise InputFileError(est.path, "key 'joints_2d'", f"V = {gt.num_views} views",
                                     f"V = {est.joints_2d.shape[1]}")
            det[label], det_frames[label] = est.joints_2d, frames
    tables = [mpjpe_table("MPJPE", poses, truth, skeleton),
              pa_mpjpe_table("PA-MPJPE", poses, truth, skeleton)]
    if det:
        tables.append(pckh_table("PCKh of the 2D detections", det, gt, policy, det_frames))
    return tables
