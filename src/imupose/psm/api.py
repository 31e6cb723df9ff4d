r"""ORPSM / PSM pose estimation from multi-view heatmaps (and IMU limb directions).

Pipeline per frame (batched over frames; any device):

1. Root: heatmaps decoded (:func:`imupose.heatmaps.decode_heatmaps`) and triangulated by
   RANSAC over views (:func:`imupose.geometry.triangulate.triangulate_ransac`). Ground
   truth never enters. A frame whose root cannot be triangulated uses the mean of its
   other triangulated joints; a frame with no triangulable joint at all has nothing to
   place the body in space: it is NaN (``no position``, or ``no signal`` when all its
   heatmaps are zero), never a copy of another frame.
2. A ``grid_size_mm`` cube of ``num_bins^3`` bins around it; unary, hard limb-length
   stencils and per-offset orientation terms; exact max-sum (``solver.max_sum_grid``).
3. Recursive refinement on local grids until the spacing is below ``min_bin_mm``.

Honest outputs: a joint whose heatmaps are zero in every view is NaN (``no signal``)
unless an IMU limb with a reading ends at it (ORPSM: its position then follows from the
IMU direction and the limb length); :func:`psm_poses` with ``return_reasons=True`` says
why (:mod:`imupose.dropped` codes). A frame whose heatmaps peak above
:data:`NORMALISE_ABOVE` (2^20; detectors peak near 1, the shipped network at ~1.2) is
divided by its maximum (in float64) before the unary, so no scale can overflow the
float32 sums over views; every other frame is used exactly as given.

Limits, checked before anything is allocated (an error names the option to raise):
``max_grid_cells`` bounds the grid cells held at once (frames per batch x ``num_bins^3``,
and the refinement's frames x joints x ``local_bins^3``); ``max_stencil_offsets`` the
offsets of one limb-length shell; and a limb whose shortest admissible length
(``length - epsilon_mm``) exceeds the diagonal of the first-level cube cannot be placed
(a prior in the wrong unit) and is refused.

Limb lengths (``(J-1,)``, one per non-root joint in joint order, its limb to its parent)
come from the caller (a bundle's ``limb_lengths_mm`` or :func:`load_limb_lengths`) or,
when absent, :func:`estimate_limb_lengths` on a vision-only triangulation pass
(:func:`imupose.pipelines.psm.estimate_psm` does that for a bundle).

Arrays in, arrays out: the cameras come as a :class:`~imupose.geometry.rig.Rig`, the IMU
readings (directions, their limbs and optional reliability weights) as one
:class:`~imupose.imu.directions.LimbDirections`.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from imupose.dropped import NO_POSITION, NO_SIGNAL
from imupose.errors import ImuposeError, InputFileError, ShapeError
from imupose.geometry.rig import Rig
from imupose.heatmaps import decode_heatmaps, heatmap_to_image
from imupose.imu.directions import LimbDirections
from imupose.psm.evidence import (
    agreement_factor,
    chain_root_weights,
    evidence_weights,
    view_disagreement_mm,
)
from imupose.psm.grid import cube_grid, limb_stencil, nearest_offset_gap
from imupose.psm.potentials import (
    ORIENTATION_MODES,
    grid_orientation_weight,
    orientation_log_potential,
    unary_log_potentials,
)
from imupose.psm.recursive import refine_poses, refinement_spacings
from imupose.psm.solver import max_sum_grid
from imupose.skeleton import Skeleton

# Frames whose heatmaps peak above this are normalised to peak 1 (module doc): far above
# any detector's peak, far below float32's overflow of a sum over views.
NORMALISE_ABOVE = float(2 ** 20)
FUSED_UNARIES = ("detector", "fused")


@dataclass(frozen=True)
class PSMConfig:
    """Settings of (OR)PSM. Defaults follow the paper (2 m cube, 16^3 bins, 150 mm).

    Attributes:
        grid_size_mm: side of the first-level cube around the root.
        num_bins: bins per axis of the first level.
        epsilon_mm: limb-length tolerance.
        use_orientation: ORPSM (True) or PSM (False).
        orientation_weight: ``kappa`` of the orientation log-potential; 40 was the best of
            a sweep on the synthetic *training* clips (``benchmarks/psm_tune.py``).
        orientation_mode: ``"cosine"`` (``kappa cos``) or ``"paper"`` (``kappa log cos``).
        unary_eps: ``eps`` in ``log(mean heatmap + eps)``.
        recursive: run the recursive refinement.
        local_bins: bins per axis of each joint's local grid in the refinement.
        min_bin_mm: refinement stops after the first level with spacing below this.
        max_levels: cap on refinement levels.
        refine_length_weight: slope of the soft limb-length penalty in the refinement.
        interpolation: heatmap interpolation of the first level (paper: ``"bilinear"``).
        refine_interpolation: of the refinement levels (``"bicubic"`` resolves sub-pixel
            peaks; ``"bilinear"`` cannot, see ``potentials.sample_heatmaps``).
        ransac_threshold_px: inlier threshold of the root triangulation (image px).
        batch_size: frames solved at once.
        max_grid_cells: limit on the grid cells held at once (see the module doc); the
            default (2^24) is 64x the paper's setting at batch 64.
        max_stencil_offsets: limit on the offsets of one limb-length shell.
        fused_unary: what ORPSM's unary reads when it is given ORN-fused heatmaps together
            with the detector maps they were fused from (``fused_from`` of the ``orpsm``
            method): ``"fused"`` (default, the paper's) the fused maps as given;
            ``"detector"`` the detector's map on the joints whose limbs the orientation
            term already carries (:func:`~imupose.psm.potentials.tree_unary_heatmaps`:
            the fused term counts the IMU a second time). Measured in ``docs/orpsm.md``:
            on the simulated detectors the fused maps' second count *helps* (ORN + ORPSM
            below SN + ORPSM), so it is not the default.
        orientation_grid: ``kappa`` of each limb at each level adds the grid's
            quantisation to the IMU's angular variance
            (:func:`~imupose.psm.potentials.grid_orientation_weight`): coarse levels let
            clear image evidence hold a joint, fine levels enforce the IMU. False: one
            ``kappa`` at every level (the paper's).
        evidence_weight: exponent ``gamma`` of the per-joint, per-frame weight of the
            unary from how well the views agree on the joint
            (:func:`~imupose.psm.evidence.evidence_weights`), the same at every level: a
            joint all views see at one place holds against its neighbours' pull through
            the IMU direction, one the views disagree on follows it. 0 (default): every
            unary at full weight (the paper's).
        evidence_floor_mm: ``tau`` of those weights, the part of a joint's error that the
            views' disagreement cannot show (> 0).
        evidence_max: the largest of those weights (>= 1).
        chain_root_weight: ORPSM only: the weight of the unary of each joint where a chain
            of IMU limbs starts on the torso (the parent of an IMU limb whose own limb has
            no IMU: the hips and shoulders of ``totalcapture16``), where the root's own
            views agree (``chain_root_agree_mm``), so the IMU direction does not pull a
            well-seen torso joint toward its limb's worse-seen far end (``docs/orpsm.md``
            sections 7-9). 5 (default): the best on the training clips (the shipped
            network's, with the simulated detectors' 10 % rule as a constraint,
            section 9); 1: the paper's ORPSM (no boost, ``chain_root_agree_mm`` unused).
        chain_root_agree_mm: the boost only as far as the root's own views agree, per
            frame (:func:`~imupose.psm.evidence.agreement_factor`): the weight is
            ``1 + (chain_root_weight - 1) * s^2 / (s^2 + r^2)`` with ``s`` this scale
            (20 mm, default) and ``r`` the root's
            :func:`~imupose.psm.evidence.view_disagreement_mm` on the detector's maps (the
            full boost where ``r`` is unknown: below three views), so a root whose peak is
            mirrored in some views (a left/right swap) is not held at it (section 8). 0:
            the boost on every chain root.
    """

    grid_size_mm: float = 2000.0
    num_bins: int = 16
    epsilon_mm: float = 150.0
    use_orientation: bool = True
    orientation_weight: float = 40.0
    orientation_mode: str = "cosine"
    unary_eps: float = 1e-3
    recursive: bool = True
    local_bins: int = 3
    min_bin_mm: float = 1.0
    max_levels: int = 16
    refine_length_weight: float = 100.0
    interpolation: str = "bilinear"
    refine_interpolation: str = "bicubic"
    ransac_threshold_px: float = 10.0
    batch_size: int = 64
    max_grid_cells: int = 1 << 24
    max_stencil_offsets: int = 100_000
    fused_unary: str = "fused"
    orientation_grid: bool = True
    evidence_weight: float = 0.0
    evidence_floor_mm: float = 5.0
    evidence_max: float = 10.0
    chain_root_weight: float = 5.0
    chain_root_agree_mm: float = 20.0

    def __post_init__(self) -> None:
        checks = {
            "grid_size_mm": self.grid_size_mm > 0, "num_bins": self.num_bins >= 2,
            "epsilon_mm": self.epsilon_mm > 0, "orientation_weight": self.orientation_weight >= 0,
            "unary_eps": self.unary_eps > 0, "local_bins": self.local_bins >= 2,
            "min_bin_mm": self.min_bin_mm > 0, "max_levels": self.max_levels >= 0,
            "refine_length_weight": self.refine_length_weight > 0,
            "ransac_threshold_px": self.ransac_threshold_px > 0, "batch_size": self.batch_size >= 1,
            "max_grid_cells": self.max_grid_cells >= 1,
            "max_stencil_offsets": self.max_stencil_offsets >= 1,
            "evidence_weight": self.evidence_weight >= 0,
            "evidence_floor_mm": self.evidence_floor_mm > 0,
            "evidence_max": self.evidence_max >= 1,
            # finite numbers: an infinite weight or scale makes the unary inf / NaN
            "chain_root_weight": _finite(self.chain_root_weight)
            and self.chain_root_weight > 0,
            "chain_root_agree_mm": _finite(self.chain_root_agree_mm)
            and self.chain_root_agree_mm >= 0,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ImuposeError(f"PSMConfig: invalid {bad[0]} = {getattr(self, bad[0])!r}")
        for key in ("interpolation", "refine_interpolation"):
            if getattr(self, key) not in ("bilinear", "bicubic"):
                raise ImuposeError(f"PSMConfig: {key} must be 'bilinear' or 'bicubic', "
                                   f"got {getattr(self, key)!r}")
        if self.fused_unary not in FUSED_UNARIES:
            raise ImuposeError(f"PSMConfig: fused_unary must be one of {FUSED_UNARIES}, "
                               f"got {self.fused_unary!r}")
        if self.orientation_mode not in ORIENTATION_MODES:
            raise ImuposeError(
                f"PSMConfig: orientation_mode must be one of {ORIENTATION_MODES}, "
                f"got {self.orientation_mode!r}"
            )

    @property
    def first_spacing(self) -> float:
        return self.grid_size_mm / self.num_bins


# --------------------------------------------------------------------------- limb lengths


def _non_root(skeleton: Skeleton) -> list[int]:
    return [c for _, c in skeleton.limbs]


def load_limb_lengths(path: str | os.PathLike, skeleton: Skeleton) -> np.ndarray:
    """Read training-set limb lengths from JSON.

    The file holds ``{"skeleton": NAME, "limb_lengths_mm": {CHILD_JOINT: mm, ...}}`` with
    one positive length per non-root joint (its limb to its parent).

    Returns:
        ``(J-1,)`` float64 lengths in non-root joint order.
    """
    from imupose.jsonio import load_json

    data = load_json(path, "JSON file of limb lengths")  # size and nesting bounded
    if not isinstance(data, dict) or not isinstance(data.get("limb_lengths_mm"), dict):
        raise InputFileError(path, "key 'limb_lengths_mm'", "an object {joint: length_mm}")
    name = data.get("skeleton", skeleton.name)
    if name != skeleton.name:
        raise InputFileError(path, "key 'skeleton'", repr(skeleton.name), repr(name))
    table = data["limb_lengths_mm"]
    out = []
    for c in _non_root(skeleton):
        joint = skeleton.joint_names[c]
        if joint not in table:
            raise InputFileError(path, f"key 'limb_lengths_mm.{joint}'", "a length in mm",
                                 "nothing")
        v = table[joint]
        if isinstance(v, bool) or not isinstance(v, int | float) or not (
            math.isfinite(v) and v > 0
        ):
            raise InputFileError(path, f"key 'limb_lengths_mm.{joint}'",
                                 "a finite positive number", repr(v))
        out.append(float(v))
    extra = sorted(set(table) - {skeleton.joint_names[c] for c in _non_root(skeleton)})
    if extra:
        raise InputFileError(path, "key 'limb_lengths_mm'",
                             f"only non-root joints of {skeleton.name}", f"extra {extra}")
    return np.asarray(out, dtype=np.float64)


def save_limb_lengths(path: str | os.PathLike, skeleton: Skeleton, lengths: np.ndarray) -> None:
    """Write ``(J-1,)`` lengths in the format :func:`load_limb_lengths` reads."""
    lengths = np.asarray(lengths, dtype=np.float64).reshape(-1)
    names = [skeleton.joint_names[c] for c in _non_root(skeleton)]
    if len(lengths) != len(names):
        raise ShapeError(f"limb lengths: expected ({len(names)},), got {lengths.shape}")
    from imupose.io_safety import write_text

    write_text(path, json.dumps({"skeleton": skeleton.name,
                                 "limb_lengths_mm": dict(zip(names, lengths.tolist()))},
                                indent=1))


def estimate_limb_lengths(poses: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Robust per-limb length: the median over frames of ``||X_c - X_parent||``.

    Args:
        poses: ``(N, J, 3)`` mm (e.g. triangulated), NaN where missing.
    Returns:
        ``(J-1,)`` float64 lengths in non-root joint order.
    """
    poses = np.asarray(poses, dtype=np.float64)
    limbs = np.array(skeleton.limbs).reshape(-1, 2)
    d = np.linalg.norm(poses[:, limbs[:, 1]] - poses[:, limbs[:, 0]], axis=-1)  # (N, J-1)
    if not np.isfinite(d).any(axis=0).all():
        missing = [skeleton.joint_names[c] for c, ok in zip(limbs[:, 1],
                                                           np.isfinite(d).any(axis=0)) if not ok]
        raise ImuposeError(f"cannot estimate limb lengths: no frame measures {missing}")
    return np.nanmedian(d, axis=0)


def per_joint_lengths(skeleton: Skeleton, limb_lengths: np.ndarray) -> np.ndarray:
    """``(J-1,)`` non-root-order lengths -> ``(J,)`` indexed by child joint (root: 0)."""
    limb_lengths = np.asarray(limb_lengths, dtype=np.float64).reshape(-1)
    nr = _non_root(skeleton)
    if len(limb_lengths) != len(nr) or not np.all(np.isfinite(limb_lengths) & (limb_lengths > 0)):
        raise ShapeError(
            f"limb_lengths: expected ({len(nr)},) finite positive mm, got {limb_lengths}"
        )
    out = np.zeros(skeleton.num_joints)
    out[nr] = limb_lengths
    return out


# --------------------------------------------------------------------------- triangulation


def triangulate_heatmaps(
    heatmaps: np.ndarray, rig: Rig, heatmap_from_image: np.ndarray,
    threshold_px: float = 10.0, return_reasons: bool = False,
):
    """Decode every heatmap and triangulate each joint by RANSAC over views.

    Args:
        heatmaps: ``(N, V, J, H, W)``; rig: the ``V`` cameras; heatmap_from_image
            ``(N, V, 2, 3)`` image -> heatmap affines.
        threshold_px: RANSAC inlier threshold, image pixels.
        return_reasons: also return ``(N, J)`` int8 :mod:`imupose.dropped` codes.
        agreement_heatmaps: ``(N, V, J, H, W)`` the maps ``config.chain_root_agree_mm``
            reads the views' agreement from (default: ``heatmaps``): the detector's maps
            when ``heatmaps`` are ORN-fused, whose line mass puts a peak in a view that
            saw nothing and so would hide an agreement the views' own evidence shows.
    Returns:
        ``(N, J, 3)`` float64 world mm (NaN where fewer than two views agree, or the
        cheirality / ray-angle conditions of triangulation fail).
    """
    hm = torch.as_tensor(np.asarray(heatmaps))
    coords, conf = decode_heatmaps(hm)  # (N, V, J, 2), (N, V, J)
    A = torch.as_tensor(np.asarray(heatmap_from_image, dtype=np.float64))
    px = heatmap_to_image(coords.double(), A)  # (N, V, J, 2) image px
    X, reason, _ = rig.triangulate(px, confidence=conf.double(), ransac=True,
                                   threshold_px=threshold_px, return_diagnostics=True)
    if not return_reasons:
        return X.numpy()
    reason = reason.numpy().copy()
    reason[(conf <= 0).all(dim=1).numpy()] = NO_SIGNAL
    return X.numpy(), reason


def fill_roots(tri: np.ndarray, root: int) -> np.ndarray:
    """``(N, 3)`` grid centres from triangulated joints ``(N, J, 3)`` (see module doc);
    NaN for frames without any triangulated joint."""
    centre = tri[:, root].copy()
    bad = ~np.isfinite(centre).all(-1)
    if bad.any():
        with warnings.catch_warnings():  # all-NaN frames stay NaN: nothing places them
            warnings.simplefilter("ignore", RuntimeWarning)
            centre[bad] = np.nanmean(tri[bad], axis=1)
    return centre


def _normalised(heatmaps: np.ndarray) -> np.ndarray:
    """``(B, V, J, H, W)`` float32 heatmaps; frames peaking above :data:`NORMALISE_ABOVE`
    divided by their maximum in float64 (module doc), the others bit for bit."""
    peak = heatmaps.reshape(len(heatmaps), -1).max(axis=1).astype(np.float64)  # (B,)
    if not (peak > NORMALISE_ABOVE).any():
        return np.asarray(heatmaps, dtype=np.float32)
    scale = np.where(peak > NORMALISE_ABOVE, peak, 1.0)[:, None, None, None, None]
    return (heatmaps / scale).astype(np.float32)


def check_limits(config: PSMConfig, skeleton: Skeleton, lengths: np.ndarray,
                 frames: int) -> None:
    """Refuse settings whose cost the limits of :class:`PSMConfig` do not allow (module
    doc), before anything is allocated. ``lengths`` ``(J,)`` by child joint."""
    n, batch = config.num_bins, min(config.batch_size, frames)
    if batch * float(n) ** 3 > config.max_grid_cells:
        raise ImuposeError(
            f"PSM: num_bins = {n} needs {batch} x {n}^3 = {batch * float(n) ** 3:.3g} grid "
            f"cells at once ({batch} frames per batch), above max_grid_cells = "
            f"{config.max_grid_cells}; lower num_bins or batch_size, or raise the limit "
            f"(-O max_grid_cells=...)")
    m = float(config.local_bins) ** 3
    if config.recursive and max(batch * skeleton.num_joints * m, m * m) > config.max_grid_cells:
        raise ImuposeError(
            f"PSM: local_bins = {config.local_bins} needs {m:.3g} candidates per joint "
            f"({m * m:.3g} pairs), above max_grid_cells = {config.max_grid_cells}; lower "
            f"local_bins or batch_size, or raise the limit (-O max_grid_cells=...)")
    h = config.first_spacing
    diagonal = math.sqrt(3.0) * config.grid_size_mm
    for _, c in skeleton.limbs:
        name = skeleton.joint_names[c]
        shortest = lengths[c] - config.epsilon_mm
        if shortest > diagonal:
            raise ImuposeError(
                f"PSM: limb_lengths_mm[{name!r}] = {lengths[c]:.6g} mm (minus epsilon_mm = "
                f"{config.epsilon_mm:g}) does not fit the grid_size_mm = "
                f"{config.grid_size_mm:g} cube (diagonal {diagonal:.0f} mm): the prior is "
                f"wrong (a length in another unit?) or raise -O grid_size_mm=...")
        gap = nearest_offset_gap(lengths[c], h)
        if gap > config.epsilon_mm:
            raise ImuposeError(
                f"PSM: no offset of the first-level grid ({h:.4g} mm bins: grid_size_mm = "
                f"{config.grid_size_mm:g} / num_bins = {n}) fits the limb-length shell of "
                f"{name!r} ({lengths[c]:.6g} +- {config.epsilon_mm:g} mm; the nearest bin "
                f"offset's length is {gap:.4g} mm from it): use num_bins >= "
                f"{_bins_for_shells(config, skeleton, lengths)} or epsilon_mm >= "
                f"{math.ceil(10 * _epsilon_for_shells(h, skeleton, lengths)) / 10:g} "
                f"(-O num_bins=... / "
                f"-O epsilon_mm=...)")
        # Lattice points in the shell ~ its volume in bins (+ a surface term for thin ones).
        outer, inner = (lengths[c] + config.epsilon_mm) / h, max(shortest, 0.0) / h
        offsets = 4.0 / 3.0 * math.pi * (outer ** 3 - inner ** 3) + 4 * math.pi * outer ** 2
        if offsets > config.max_stencil_offsets:
            raise ImuposeError(
                f"PSM: the limb-length shell of {name!r} ({lengths[c]:.6g} +- "
                f"{config.epsilon_mm:g} mm at {h:.4g} mm bins) has ~{offsets:.3g} offsets, "
                f"above max_stencil_offsets = {config.max_stencil_offsets}; lower "
                f"epsilon_mm or num_bins, or raise the limit (-O max_stencil_offsets=...)")


def _epsilon_for_shells(spacing: float, skeleton: Skeleton, lengths: np.ndarray) -> float:
    """The smallest ``epsilon_mm`` whose shells all hold a bin offset at ``spacing``."""
    return max(nearest_offset_gap(lengths[c], spacing) for _, c in skeleton.limbs)


def _bins_for_shells(config: PSMConfig, skeleton: Skeleton, lengths: np.ndarray) -> int:
    """The smallest ``num_bins`` (above the configured one) whose first-level shells all
    hold a bin offset; bins of ``epsilon_mm`` or finer always do (a shell is then at
    least two bins thick)."""
    top = max(config.num_bins + 1, int(math.ceil(config.grid_size_mm / config.epsilon_mm)))
    for n in range(config.num_bins + 1, top + 1):
        if _epsilon_for_shells(config.grid_size_mm / n, skeleton, lengths) <= config.epsilon_mm:
            return n
    return top


# --------------------------------------------------------------------------- PSM


def psm_poses(
    heatmaps: np.ndarray,
    rig: Rig,
    heatmap_from_image: np.ndarray,
    skeleton: Skeleton,
    limb_lengths: np.ndarray,
    imu: LimbDirections | None = None,
    config: PSMConfig | None = None,
    *,
    roots: np.ndarray | None = None,
    device: str | torch.device | None = None,
    progress: bool = False,
    return_reasons: bool = False,
    agreement_heatmaps: np.ndarray | None = None,
):
    """3D poses by (OR)PSM.

    Args:
        heatmaps: ``(N, V, J, H, W)`` non-negative.
        rig: the ``V`` cameras.
        heatmap_from_image: ``(N, V, 2, 3)`` image -> heatmap affines.
        limb_lengths: ``(J-1,)`` prior lengths, non-root joint order.
        imu: the IMU limb directions (``N`` frames), used only when
            ``config.use_orientation``; their ``weights`` (reliability in ``[0, 1]``,
            :mod:`imupose.imu.reliability`) scale each limb's orientation term, so 0 drops
            it (PSM on that limb) and 1 (or None) is plain ORPSM.
        roots: ``(N, 3)`` grid centres; default: triangulated from the heatmaps.
        device: where to solve (default: CPU).
        return_reasons: also return ``(N, J)`` int8 :mod:`imupose.dropped` codes.
    Returns:
        ``(N, J, 3)`` float64 world mm, NaN where the evidence cannot place a joint
        (module doc).
    """
    config = config or PSMConfig()
    heatmaps = np.asarray(heatmaps)
    if heatmaps.ndim != 5 or heatmaps.shape[2] != skeleton.num_joints:
        raise ShapeError(f"heatmaps: expected (N, V, {skeleton.num_joints}, H, W), "
                         f"got {heatmaps.shape}")
    N, V, J = heatmaps.shape[:3]
    if V != rig.num_views:
        raise ShapeError(f"heatmaps: expected {rig.num_views} views (the rig's), got {V}")
    dev = torch.device(device) if device is not None else torch.device("cpu")
    lengths = per_joint_lengths(skeleton, limb_lengths)
    check_limits(config, skeleton, lengths, N)
    imu = imu if config.use_orientation else None
    directions = joint_weights = None
    if imu is not None:
        if imu.num_frames != N:
            raise ShapeError(f"imu directions: expected ({N}, {len(imu.limbs)}, 3) for {N} "
                             f"frames, got {imu.directions.shape}")
        directions = np.full((N, J, 3), np.nan)
        for li, (p, c) in enumerate(imu.limbs):
            if not 0 <= c < J or skeleton.parents[c] != p:
                raise ShapeError(f"imu limbs: ({p}, {c}) is not a limb of {skeleton.name}")
            directions[:, c] = imu.directions[:, li]
        if imu.weights is not None:
            joint_weights = np.ones((N, J))
            joint_weights[:, imu.limbs[:, 1]] = imu.weights
    roots_of_chains = None  # (N, J) unary factor of the IMU chains' torso ends
    if directions is not None and config.chain_root_weight != 1.0:
        reading = np.isfinite(imu.directions).all(-1)  # (N, L)
        if imu.weights is not None:
            reading &= np.asarray(imu.weights) > 0
        roots_of_chains = chain_roots(imu.limbs, reading, J)  # (N, J) bool
    agree_maps = heatmaps if agreement_heatmaps is None else np.asarray(agreement_heatmaps)
    if agree_maps.shape != heatmaps.shape:
        raise ShapeError(f"agreement_heatmaps: expected {heatmaps.shape}, "
                         f"got {agree_maps.shape}")
    if roots is None:
        tri = triangulate_heatmaps(heatmaps, rig, heatmap_from_image, config.ransac_threshold_px)
        roots = fill_roots(tri, skeleton.root)
    roots = np.asarray(roots, dtype=np.float64)
    reasons = _unsupported(heatmaps, roots, skeleton, directions, imu)
    placed = np.isfinite(roots).all(-1)  # (N,) frames the grid can be centred on

    h0 = config.first_spacing
    stencils = {c: torch.from_numpy(limb_stencil(lengths[c], config.epsilon_mm, h0)).to(dev)
                for _, c in skeleton.limbs}
    spacings = refinement_spacings(h0, config.local_bins, config.min_bin_mm,
                                   config.max_levels) if config.recursive else []
    cameras = rig.to_tensors(torch.float64, dev)
    lengths_t = torch.as_tensor(lengths, device=dev)
    out = np.full((N, J, 3), np.nan)
    frames = np.flatnonzero(placed)
    chunks = range(0, len(frames), config.batch_size)
    for s in tqdm(chunks, desc="orpsm" if directions is not None else "psm",
                  disable=not progress, unit="batch"):
        sel = frames[s:s + config.batch_size]
        hm = torch.as_tensor(_normalised(heatmaps[sel]), device=dev)  # (B, V, J, H, W)
        A = torch.as_tensor(np.asarray(heatmap_from_image[sel], dtype=np.float64), device=dev)
        dirs = None if directions is None else torch.as_tensor(directions[sel], device=dev)
        dw = None
        if dirs is not None and joint_weights is not None:
            dw = torch.as_tensor(joint_weights[sel], device=dev)  # (B, J)
        centre = torch.as_tensor(roots[sel], device=dev)  # (B, 3)
        uw = None  # (B, J) unary weights (psm.evidence; the chain roots)
        if config.evidence_weight > 0:
            uw = evidence_weights(
                view_disagreement_mm(heatmaps[sel], rig, heatmap_from_image[sel]),
                config.evidence_floor_mm, config.evidence_weight, config.evidence_max)
        if roots_of_chains is not None:
            agree = None  # only as far as the root's own views agree
            if config.chain_root_agree_mm > 0:
                agree = agreement_factor(
                    view_disagreement_mm(agree_maps[sel], rig, heatmap_from_image[sel]),
                    config.chain_root_agree_mm)
            cw = chain_root_weights(roots_of_chains[sel], config.chain_root_weight, agree)
            uw = cw * (1.0 if uw is None else uw)
        if uw is not None:
            uw = torch.as_tensor(np.ascontiguousarray(uw, dtype=np.float32), device=dev)
        out[sel] = _solve_chunk(hm, cameras, A, centre, skeleton, stencils, lengths_t, dirs,
                                spacings, config, dw, uw).cpu().numpy()
    out[reasons != 0] = np.nan
    return (out, reasons) if return_reasons else out


def _finite(value) -> bool:
    """A real, finite number (not a bool, a string or None)."""
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, (bool, np.bool_)) and math.isfinite(value))


def chain_roots(imu_limbs: np.ndarray, reading: np.ndarray, num_joints: int) -> np.ndarray:
    """Per frame, the joints where a chain of IMU limbs starts: the parent of an IMU limb
    with a reading whose own limb (to its parent) has none (``totalcapture16`` with every
    reading: the hips and shoulders).

    Args:
        imu_limbs: ``(L, 2)`` ``(parent, child)`` joint indices.
        reading: ``(N, L)`` bool, the limb's term is in the tree (a finite direction at a
            weight above 0).
    Returns:
        ``(N, num_joints)`` bool.
    """
    limbs = np.asarray(imu_limbs, dtype=np.int64).reshape(-1, 2)
    reading = np.asarray(reading, dtype=bool).reshape(-1, len(limbs))
    has = np.zeros((len(reading), num_joints), dtype=bool)  # the joint's own limb reads
    has[:, limbs[:, 1]] = reading
    out = np.zeros_like(has)
    for li, (p, _) in enumerate(limbs):
        out[:, p] |= reading[:, li] & ~has[:, p]
    return out


def _unsupported(heatmaps, roots, skeleton, directions, imu: LimbDirections | None):
    """``(N, J)`` int8 codes of the joints (OR)PSM must leave NaN (module doc).

    ``directions`` ``(N, J, 3)`` by child joint (None for PSM), from ``imu``.
    """
    N, J = heatmaps.shape[0], heatmaps.shape[2]
    signal = np.zeros((N, J), dtype=bool)
    for n in range(N):  # a frame at a time: no (N, V, J) float copy of the heatmaps
        signal[n] = (heatmaps[n] > 0).any(axis=(0, 2, 3))  # (J,)
    empty = ~signal.any(axis=1)  # (N,) frames the cameras saw nothing of
    if directions is not None:
        reading = np.isfinite(directions).all(-1)  # (N, J) by child joint
        if imu.weights is not None:
            reading[:, imu.limbs[:, 1]] &= imu.weights > 0
        for p, c in imu.limbs:  # an IMU limb places both of its ends
            signal[:, c] |= reading[:, c]
            signal[:, p] |= reading[:, c]
    reasons = np.where(signal, 0, NO_SIGNAL).astype(np.int8)
    unplaced = ~np.isfinite(roots).all(-1)
    reasons[unplaced & ~empty] = NO_POSITION
    reasons[unplaced & empty] = NO_SIGNAL
    return reasons


def _solve_chunk(hm, cameras, A, centre, skeleton, stencils, lengths, dirs, spacings, config,
                 direction_weights=None, unary_weights=None):
    """First level + refinement for one chunk of frames; ``(B, J, 3)`` float64.

    ``cameras`` are the rig's ``(K, dist, R, t)`` tensors (:meth:`Rig.to_tensors`);
    ``direction_weights`` ``(B, J)`` (optional) scales each joint's orientation term,
    ``unary_weights`` ``(B, J)`` (optional) each joint's unary.
    """
    B, J, n = hm.shape[0], hm.shape[2], config.num_bins
    h0 = config.first_spacing
    # The unary projects in float32 anyway; casting the rig once, not at every level.
    cameras = tuple(a.float() for a in cameras)
    A = A.float()
    grid = cube_grid(centre, config.grid_size_mm, n)  # (B, n^3, 3)
    unary = unary_log_potentials(
        grid, hm, *cameras, A, config.unary_eps, config.interpolation
    )  # (B, J, n^3)
    if unary_weights is not None:  # how far the image evidence may hold each joint
        unary_weights = unary_weights.to(unary.dtype)
        unary = unary * unary_weights.unsqueeze(-1)
    unary = unary.reshape(B, J, n, n, n)
    pots = {}
    if dirs is not None:
        for _, c in skeleton.limbs:
            d = dirs[:, c]  # (B, 3)
            if torch.isfinite(d).all(-1).any():
                vec = stencils[c].to(torch.float64) * h0  # (K, 3)
                kappa = config.orientation_weight
                if config.orientation_grid:  # the bins' quantisation (potentials)
                    kappa = grid_orientation_weight(kappa, h0, float(lengths[c]))
                pots[c] = orientation_log_potential(
                    vec.unsqueeze(0), d.unsqueeze(1), kappa, config.orientation_mode,
                )  # (B, K)
                if direction_weights is not None:
                    pots[c] = pots[c] * direction_weights[:, c, None]
                pots[c] = pots[c].to(unary.dtype)
    bins, _ = max_sum_grid(unary, skeleton, stencils, pots)  # (B, J, 3)
    poses = centre.unsqueeze(1) + (bins.to(torch.float64) - (n - 1) / 2) * h0  # (B, J, 3)
    if spacings:
        poses = refine_poses(
            poses, hm, cameras, A, skeleton, lengths, spacings, config.local_bins,
            config.epsilon_mm, config.refine_length_weight, dirs,
            config.orientation_weight if dirs is not None else 0.0,
            config.orientation_mode, config.unary_eps, config.refine_interpolation,
            direction_weights=direction_weights, grid_weighting=config.orientation_grid,
            unary_weights=unary_weights,
        )
    return poses
