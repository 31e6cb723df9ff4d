r"""Simulated 2D detector heatmaps with occlusion-tied failures, for experiments without a network.

Every joint in every view gets one of three outcomes, drawn independently:

- **normal**: one Gaussian peak at the true joint plus a jitter ``e ~ N(0, s^2 I)`` (mm at
  the root's depth, i.e. constant in crop pixels, like PCKh's radius);
- **wrong**: a weak peak at the (jittered) truth and a confident one at another joint's 2D
  location in that view: the mirrored joint (left <-> right) or, for midline joints and a
  ``1 - mirror_share`` fraction, a skeleton neighbour; candidates closer than
  ``min_wrong_mm`` are skipped so the mistake is a real one;
- **displaced**: the peak moved by ``L ~ U(50, 150)`` mm (converted to pixels at the joint's
  depth) in a random direction (plus jitter).

Failures are tied to occlusion: per joint type the probabilities for an occluded joint
are ``occlusion_odds`` times those of a visible one. Peaks are drawn as unnormalised
Gaussians (:func:`imupose.heatmaps.gaussian_heatmaps`, peak = amplitude); two peaks combine by
``max`` so each keeps its exact centre for decoding.

Rates: by default they are derived, per joint type, from target PCKh values (the paper's
SimpleBaseline rows of Table 1, :data:`SN_PCKH_HALF`, :data:`SN_PCKH_SIXTH`) and the
occlusion frequency of that joint type in the batch being simulated
(:func:`rates_from_targets`), so the decoded heatmaps reproduce the targets whatever the
rig's occlusion statistics. With ``g = 1 - PCKh@1/2``, ``m = 1 - PCKh@1/6``, ``q`` the
occluded fraction, ``k = occlusion_odds`` and ``T = head_mm / 6`` (50 mm)::

    wrong:      p_vis = g / (1 + q (k - 1)),  p_occ = k p_vis        (mean over joints = g)
    displaced:  d = displaced_share (m - g), split between occluded/visible the same way
    jitter:     P(|e| > T) = exp(-T^2 / (2 s^2)) = (m - g - d) / (1 - g - d)

(then refined for the jitter's effect on displaced peaks, :func:`rates_from_targets`).

Explicit rates (:class:`FailureRates` per joint type) override the targets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from imupose.errors import ShapeError, check_shape
from imupose.heatmaps import gaussian_heatmaps
from imupose.skeleton import TOTALCAPTURE16, Skeleton

# SimpleBaseline ("SN") on Total Capture, PCKh per joint type, after Table 1 of Zhang et al.
# (CVPR 2020); "others" = root, belly, neck, head. PROVENANCE: approximate values recalled
# from that table, NOT checked against the paper's text (it could not be retrieved where
# this was written). They have the table's shape (wrists < elbows < shoulders < legs at
# @1/6, all six > 90 % at @1/2); replace them with the exact numbers when at hand.
SN_PCKH_HALF: dict[str, float] = {
    "hip": 0.993, "knee": 0.980, "ankle": 0.977, "shoulder": 0.970, "elbow": 0.942,
    "wrist": 0.920, "others": 0.995,
}
SN_PCKH_SIXTH: dict[str, float] = {
    "hip": 0.865, "knee": 0.900, "ankle": 0.875, "shoulder": 0.775, "elbow": 0.800,
    "wrist": 0.740, "others": 0.900,
}


@dataclass(frozen=True)
class FailureRates:
    """Failure model of one joint type.

    Attributes:
        wrong_occluded, wrong_visible: probability of a confident wrong peak.
        displaced_occluded, displaced_visible: probability of a 50-150 mm displaced peak.
        jitter_mm: per-axis standard deviation of the localisation jitter, mm.
    """

    wrong_occluded: float = 0.0
    wrong_visible: float = 0.0
    displaced_occluded: float = 0.0
    displaced_visible: float = 0.0
    jitter_mm: float = 0.0


@dataclass(frozen=True)
class HeatmapSimConfig:
    """Options of :func:`simulate_heatmaps`.

    Attributes:
        sigma_px: Gaussian standard deviation, heatmap pixels (SimpleBaseline: 2 at 64x64).
        pckh_half, pckh_sixth: target PCKh@1/2 and @1/6 per joint type (``"others"`` for
            types not listed), used when ``rates`` is None.
        rates: explicit :class:`FailureRates` per joint type (``"others"`` as fallback).
        failure_scale: multiplies every failure probability and the jitter (0: clean).
        occlusion_odds: failure probability ratio occluded / visible.
        displaced_share: share of the @1/6-only misses produced by displaced peaks (the
            rest by jitter).
        displaced_mm: range of the displacement length.
        mirror_share: probability that a wrong peak goes to the mirrored joint (if any).
        min_wrong_mm: a wrong peak lands at least this far from the truth (when possible).
        peak_visible, peak_occluded: amplitude ranges of normal peaks.
        wrong_peak, weak_true_peak: amplitude ranges of the two peaks of a wrong outcome.
        displaced_peak: amplitude range of a displaced peak.
        background_noise: standard deviation of ``|N(0, b)|`` added everywhere (0: none).
        head_mm: PCKh head length (300 mm).
        box_mm: crop box side, used for ``px_per_mm`` when the caller gives none.
    """

    sigma_px: float = 2.0
    pckh_half: dict[str, float] = field(default_factory=lambda: dict(SN_PCKH_HALF))
    pckh_sixth: dict[str, float] = field(default_factory=lambda: dict(SN_PCKH_SIXTH))
    rates: dict[str, FailureRates] | None = None
    failure_scale: float = 1.0
    occlusion_odds: float = 10.0
    displaced_share: float = 0.5
    displaced_mm: tuple[float, float] = (50.0, 150.0)
    mirror_share: float = 0.7
    min_wrong_mm: float = 150.0
    peak_visible: tuple[float, float] = (0.8, 1.0)
    peak_occluded: tuple[float, float] = (0.5, 0.9)
    wrong_peak: tuple[float, float] = (0.7, 1.0)
    weak_true_peak: tuple[float, float] = (0.15, 0.45)
    displaced_peak: tuple[float, float] = (0.5, 0.9)
    background_noise: float = 0.0
    head_mm: float = 300.0
    box_mm: float = 2000.0


def _type_key(skeleton: Skeleton, j: int, table: dict) -> str:
    t = skeleton.joint_type(j)
    return t if t in table else "others"


def occluded_fraction(visibility: np.ndarray, skeleton: Skeleton) -> dict[str, float]:
    """Fraction of occluded (not visible) entries per joint type of ``(..., J)`` visibility."""
    vis = np.asarray(visibility, dtype=bool).reshape(-1, skeleton.num_joints)
    out: dict[str, list[float]] = {}
    for j in range(skeleton.num_joints):
        out.setdefault(skeleton.joint_type(j), []).extend((~vis[:, j]).tolist())
    return {k: float(np.mean(v)) if v else 0.0 for k, v in out.items()}


def _split(total: float, q: float, odds: float) -> tuple[float, float]:
    """(p_occ, p_vis) with p_occ = odds p_vis (capped at 1) and mean q p_occ + (1-q) p_vis."""
    total = min(max(total, 0.0), 1.0)
    p_vis = total / (1 + q * (odds - 1))
    p_occ = odds * p_vis
    if p_occ > 1:
        p_occ = 1.0
        p_vis = (total - q) / (1 - q) if q < 1 else 0.0
    return p_occ, max(p_vis, 0.0)


def _miss_rates(lengths: tuple[float, float], jitter_mm: float, T: float) -> tuple[float, float]:
    """P(|L u + e| > T) for a displaced peak and P(|e| > T) for a normal one, ``e`` the
    jitter; by a fixed quadrature (deterministic: no generator is consumed)."""
    L = np.linspace(lengths[0], lengths[1], 41)[:, None, None]  # (41, 1, 1) displacement
    # Jitter on a polar grid: radius quantiles of the Rayleigh law, uniform angles.
    p = (np.arange(32) + 0.5) / 32
    r = jitter_mm * np.sqrt(-2 * np.log(1 - p))[None, :, None]  # (1, 32, 1)
    a = np.linspace(0, 2 * np.pi, 24, endpoint=False)[None, None, :]  # (1, 1, 24)
    dist = np.sqrt((L + r * np.cos(a)) ** 2 + (r * np.sin(a)) ** 2)
    return float((dist > T).mean()), float(np.exp(-T**2 / (2 * jitter_mm**2))
                                           if jitter_mm > 0 else 0.0)


def rates_from_targets(
    config: HeatmapSimConfig, occluded: dict[str, float]
) -> dict[str, FailureRates]:
    """Failure rates per joint type that reproduce the config's target PCKh (module doc).

    The closed form of the module docstring is refined by a few fixed-point steps that
    account for the jitter moving some displaced peaks below 50 mm or beyond 150 mm.

    Args:
        occluded: occluded fraction per joint type (:func:`occluded_fraction`).
    """
    T6, T2 = config.head_mm / 6, config.head_mm / 2
    out = {}
    for jtype, q in occluded.items():
        key = jtype if jtype in config.pckh_half else "others"
        G = 1 - config.pckh_half[key]  # target misses @1/2
        m = max(1 - config.pckh_sixth[key], G)  # target misses @1/6
        d = config.displaced_share * (m - G)
        g, jitter = G, 0.0
        for _ in range(8):
            d6, j6 = _miss_rates(config.displaced_mm, jitter, T6)
            d2, j2 = _miss_rates(config.displaced_mm, jitter, T2)
            # @1/2 misses = wrong + displaced beyond 150 mm + jitter beyond 150 mm.
            g = max(G - d * d2 - (1 - G - d) * j2, 0.0)
            # @1/6 misses = wrong + displaced beyond 50 mm + jitter beyond 50 mm.
            jitter_miss = (m - g - d * d6) / max(1 - g - d, 1e-9)
            jitter = (T6 / math.sqrt(-2 * math.log(jitter_miss))
                      if 0 < jitter_miss < 1 else 0.0)
        w_occ, w_vis = _split(g, q, config.occlusion_odds)
        d_occ, d_vis = _split(d, q, config.occlusion_odds)
        d_occ = min(d_occ, 1 - w_occ)
        out[jtype] = FailureRates(w_occ, w_vis, d_occ, d_vis, jitter)
    return out


def _candidates(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Wrong-peak candidates per joint: ``(J, K)`` joint indices (-1 padding); column 0 is
    the mirror (-1 for midline joints), then graph neighbours at distance 1 and 2."""
    J = skeleton.num_joints
    nbr = [set() for _ in range(J)]
    for p, c in skeleton.limbs:
        nbr[p].add(c)
        nbr[c].add(p)
    lists = []
    mirror = skeleton.mirror()
    for j in range(J):
        near = set(nbr[j])
        for k in nbr[j]:
            near |= nbr[k]
        near.discard(j)
        m = int(mirror[j]) if mirror[j] != j else -1
        near.discard(m)
        lists.append([m] + sorted(near))
    K = max(len(v) for v in lists)
    table = np.full((J, K), -1, dtype=np.int64)
    for j, v in enumerate(lists):
        table[j, : len(v)] = v
    return table, mirror


def _uniform(rng: np.random.Generator, lohi: tuple[float, float], shape) -> np.ndarray:
    return rng.uniform(lohi[0], lohi[1], shape)


def simulate_heatmaps(
    joints_hm: np.ndarray,
    visibility: np.ndarray,
    px_per_mm: np.ndarray | None = None,
    skeleton: Skeleton = TOTALCAPTURE16,
    size: tuple[int, int] = (64, 64),
    rng: np.random.Generator | None = None,
    config: HeatmapSimConfig | None = None,
    progress: bool = False,
    chunk: int = 32,
    return_outcomes: bool = False,
):
    """Simulated heatmaps of a 2D detector at the true joints, with failures.

    Args:
        joints_hm: ``(N, V, J, 2)`` true joints in heatmap pixels ``(x, y)``; NaN rows give
            an all-zero heatmap.
        visibility: ``(N, V, J)`` bool, False = occluded (or outside the image).
        px_per_mm: heatmap pixels per mm at each joint's depth ``(N, V, J)`` or at the
            root's ``(N, V)``; None: the toolbox crop's ``size[0] / box_mm`` (exact at
            the root depth for a ``box_mm`` box around the root).
        skeleton: joint order (types, mirrors, neighbours).
        size: heatmap ``(W, H)``.
        rng: the randomness (a fresh default generator if None).
        config: :class:`HeatmapSimConfig` (None: defaults, the paper's SN statistics).
        progress: show a tqdm bar over frames.
        chunk: frames per block.
        return_outcomes: also return ``outcome`` ``(N, V, J)`` int8 (0 normal, 1 wrong,
            2 displaced) and ``peak`` ``(N, V, J, 2)`` the location of the strongest peak.
    Returns:
        ``(N, V, J, H, W)`` float32 heatmaps (and the outcome dict with
        ``return_outcomes``).
    """
    config = HeatmapSimConfig() if config is None else config
    rng = np.random.default_rng() if rng is None else rng
    pts = np.asarray(joints_hm, dtype=np.float64)
    J = skeleton.num_joints
    check_shape("joints_hm", pts, ("N", "V", J, 2))
    N, V = pts.shape[:2]
    vis = np.asarray(visibility, dtype=bool)
    check_shape("visibility", vis, (N, V, J))
    W, H = int(size[0]), int(size[1])
    if W < 1 or H < 1:
        raise ShapeError(f"size: expected positive (W, H), got {size}")
    if px_per_mm is None:
        scale = np.full((N, V, J), W / config.box_mm)
    else:
        scale = np.asarray(px_per_mm, dtype=np.float64)
        if scale.shape == (N, V):
            scale = np.broadcast_to(scale[..., None], (N, V, J))
        check_shape("px_per_mm", scale, (N, V, J))
    known = np.isfinite(pts).all(-1)  # (N, V, J)
    if not np.all(np.isfinite(scale[known]) & (scale[known] > 0)):
        raise ShapeError("px_per_mm: expected finite positive scales where joints are known")
    rates = config.rates or rates_from_targets(
        config, occluded_fraction(vis[known.all(-1)] if known.all(-1).any() else vis, skeleton)
    )

    def per_joint(attr: str) -> np.ndarray:
        return np.array([
            getattr(rates.get(skeleton.joint_type(j), rates.get("others", FailureRates())), attr)
            for j in range(J)
        ])

    f = config.failure_scale
    p_wrong = np.where(vis, per_joint("wrong_visible"), per_joint("wrong_occluded")) * f
    p_disp = np.where(vis, per_joint("displaced_visible"), per_joint("displaced_occluded")) * f
    p_wrong = np.clip(p_wrong, 0, 1)
    p_disp = np.clip(p_disp, 0, 1 - p_wrong)
    jitter_mm = per_joint("jitter_mm") * f  # (J,)

    # Outcomes and peak positions, all frames at once (cheap); rendering is chunked.
    u = rng.random((N, V, J))
    outcome = np.where(u < p_wrong, 1, np.where(u < p_wrong + p_disp, 2, 0)).astype(np.int8)
    # Jitter is a detector's localisation noise: constant in crop pixels, so it is scaled
    # at the root's depth (the crop's scale, and PCKh's); displacements, which confuse the
    # joint with nearby body parts, at the joint's own depth.
    root_scale = scale[..., skeleton.root : skeleton.root + 1]  # (N, V, 1)
    jitter = rng.normal(0.0, 1.0, (N, V, J, 2)) * (jitter_mm[None, None, :, None]
                                                    * root_scale[..., None])
    true_peak = pts + jitter
    angle = rng.uniform(0, 2 * np.pi, (N, V, J))
    length = _uniform(rng, config.displaced_mm, (N, V, J)) * scale
    shift = np.stack((np.cos(angle), np.sin(angle)), -1) * length[..., None]
    main = np.where((outcome == 2)[..., None], true_peak + shift, true_peak)

    table, _ = _candidates(skeleton)  # (J, K)
    cand = np.where(table >= 0, table, 0)
    cand_pts = pts[:, :, cand]  # (N, V, J, K, 2)
    far = np.linalg.norm(cand_pts - pts[:, :, :, None], axis=-1)  # (N, V, J, K)
    valid = (table >= 0)[None, None] & np.isfinite(far) & (
        far >= config.min_wrong_mm * scale[..., None])
    # Mirror with probability mirror_share (if valid), else a random valid neighbour.
    score = rng.random(valid.shape) + np.where(
        (np.arange(table.shape[1]) == 0)[None, None, None]
        & (rng.random((N, V, J, 1)) < config.mirror_share), 2.0, 0.0)
    score = np.where(valid, score, -1.0)
    # No valid candidate: the farthest known one (still a wrong joint).
    fallback = np.where((table >= 0)[None, None] & np.isfinite(far), far, -1.0)
    pick = np.where(valid.any(-1), score.argmax(-1), fallback.argmax(-1))  # (N, V, J)
    wrong_pts = np.take_along_axis(cand_pts, pick[..., None, None], axis=3)[..., 0, :]
    wrong_pts = wrong_pts + jitter
    main = np.where((outcome == 1)[..., None], wrong_pts, main)

    amp_main = np.where(vis, _uniform(rng, config.peak_visible, (N, V, J)),
                        _uniform(rng, config.peak_occluded, (N, V, J)))
    amp_main = np.where(outcome == 1, _uniform(rng, config.wrong_peak, (N, V, J)), amp_main)
    amp_main = np.where(outcome == 2, _uniform(rng, config.displaced_peak, (N, V, J)), amp_main)
    amp_weak = np.where(outcome == 1, _uniform(rng, config.weak_true_peak, (N, V, J)), 0.0)
    main = np.where(known[..., None], main, np.nan)

    out = np.empty((N, V, J, H, W), dtype=np.float32)
    for start in tqdm(range(0, N, chunk), desc="heatmaps", disable=not progress):
        sl = slice(start, start + chunk)
        g_main = gaussian_heatmaps(torch.from_numpy(main[sl]).float(), (W, H), config.sigma_px)
        hm = g_main * torch.from_numpy(amp_main[sl]).float()[..., None, None]  # (n, V, J, H, W)
        weak = amp_weak[sl]
        if (weak > 0).any():
            g_true = gaussian_heatmaps(torch.from_numpy(true_peak[sl]).float(), (W, H),
                                       config.sigma_px)
            hm = torch.maximum(hm, g_true * torch.from_numpy(weak).float()[..., None, None])
        if config.background_noise > 0:
            noise = np.abs(rng.normal(0, config.background_noise, hm.shape))
            hm = hm + torch.from_numpy(noise).float()
        out[sl] = hm.numpy()
    if return_outcomes:
        return out, {"outcome": outcome, "peak": main}
    return out
