"""Beyond the paper: IMU calibration from video, sensor reliability, temporal smoothing.

Four experiments on the synthetic world (real CMU motion, real Human3.6M S9 rig, heatmaps
from :mod:`imupose.synthetic.heatmap_sim`, virtual IMUs of :mod:`imupose.imu.simulate`):

A. Calibration from a vision-only pass (:mod:`imupose.imu.calibration_from_video`) vs
   sequence length. Vision = RANSAC triangulation of the decoded simulated heatmaps of
   long clips at 60 fps (PSM would cost too much on 1000-frame windows). Windows of
   ``n`` frames at random offsets, a fresh IMU session (mounting, global frames,
   realistic noise: 1.5 deg white, bias walk, 3 deg/min drift, 1 % dropouts) per trial.
   Two suits: per-sensor heading-only global frames (Total Capture's model) and one
   shared full-3D global frame. Errors vs truth: global rotation, sensor-frame limb axis,
   full sensor-to-bone (limb axis + hinge axis of the knee/elbow; truth from the mocap
   bone rotations).
B. Heading drift: a long clip, sensors drifting 60 deg/min; direction error of the true
   (static) calibration, the video calibration, and the video calibration with sliding
   window heading tracking.
C. MPJPE (mm) of PSM (vision only), ORPSM with the raw IMUs and ORPSM with reliability
   weights (:mod:`imupose.imu.reliability`, vision evidence = the PSM poses) on the test
   clips (every 8th frame), at IMU noise 0/5/10/20 deg, with heading drift and with one
   sensor failing (stuck or flipped).
D. Temporal smoothing (:mod:`imupose.temporal`): MPJPE with and without, on the outputs of
   C (7.5 fps) and on a 30 fps pass of triangulation, PSM and weighted ORPSM (5° IMUs).

``--tune`` runs only the reliability sweep on training clips (every second clip of
:data:`imupose.synthetic.splits.TRAIN_CLIPS`, never a test clip): it measures ``theta_v``
(the pooled 0.25-quantile disagreement of noise-free IMUs with PSM) and picks the
steadiness gain ``g`` over C's conditions with the simulated SN detector and with one
failing 2.5x as often; the defaults of :class:`~imupose.imu.reliability.ReliabilityConfig`
(``NOISE_VISION_DEG``, ``SPREAD_GAIN``) are its output (``sigma_0`` and the noise gate come
from the earlier median-pool sweep, rescaled). ``--previous`` adds the reliability before
the steadiness threshold to C. ``--figure PATH`` saves A as a plot. Results:
docs/imu_beyond.md.

    python benchmarks/imu_beyond.py [--frames 12] [--trials 8] [--device cpu] [--skip A,B]
        [--previous]
    python benchmarks/imu_beyond.py --tune
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import torch

import imupose.synthetic as synthetic
from imupose.imu import (
    REALISTIC_NOISE,
    ImuNoiseConfig,
    ReliabilityConfig,
    VideoCalibrationConfig,
    anatomical_from_axes,
    axis_angle_to_quat_wxyz,
    calibrate_from_video,
    calibrate_with_heading_drift,
    estimate_hinge_axes,
    hinge_dirs_from_poses,
    limb_dirs_from_poses,
    limb_dirs_from_sensor_quats,
    quat_conjugate,
    quat_multiply,
    quat_rotate,
    quat_wxyz_to_matrix,
    random_rotations,
    reliability_from_poses,
    rotation_angle_deg,
    simulate_imus,
    vector_angle_deg,
)
from imupose.pipelines import estimate_psm
from imupose.psm import PSMConfig, estimate_limb_lengths, triangulate_heatmaps
from imupose.synthetic import TEST_CLIPS, TRAIN_CLIPS
from imupose.temporal import smooth_poses

# Folder of the CMU clips; None: $IMUPOSE_MOCAP_DIR, else data/mocap/cmu (--mocap-dir sets it).
MOCAP: str | None = None
UP = np.array([0.0, 0.0, 1.0])
LONG_CLIPS = ("002_07", "002_05")  # 1125 and 926 frames at 60 fps
LENGTHS = (50, 100, 200, 500, 1000)
QUICK = False  # --quick: a check that every part runs (CI), on a few frames; no measurement


def scene(clips, step, frames, seed, noise=REALISTIC_NOISE, failure_scale=1.0):
    heatmaps = None if failure_scale == 1.0 else synthetic.HeatmapSimConfig(
        failure_scale=failure_scale)
    cfg = synthetic.SceneConfig(clips=tuple(clips), mocap_dir=MOCAP, rig="h36m:S9", step=step,
                                max_frames=frames, seed=seed, imu=noise, heatmaps=heatmaps)
    return synthetic.build_synthetic_dataset(cfg, progress=False)


def gt_dirs(bundle):
    return limb_dirs_from_poses(bundle.joints_3d, bundle.imu_limb_indices)


# --------------------------------------------------------------------------- A, B


def calibration_experiment(trials: int, seed: int, figure: str | None = None):
    rng = np.random.default_rng(seed)
    clips = []
    for ci, clip in enumerate(LONG_CLIPS):
        data = scene((clip,), 1, 2 * max(LENGTHS) if QUICK else None, seed + ci)
        b = data.bundle
        vision = triangulate_heatmaps(b.heatmaps, b.rig, b.heatmap_from_image)
        bone = quat_wxyz_to_matrix(data.imu_raw["bone_quats"])  # (N, L, 3, 3) world <- bone
        clips.append(dict(name=clip, vision=vision, gt=b.joints_3d, bone=bone,
                          dirs=gt_dirs(b), dt=float(data.imu_raw["frame_time"][0]),
                          limbs=b.imu_limb_indices, parents=b.skeleton.parents))
        del data, b
    suits = {
        "per-sensor heading": VideoCalibrationConfig(shared_global=False, global_dof="heading"),
        "shared full 3D": VideoCalibrationConfig(shared_global=True, global_dof="full"),
    }
    rows = {(s, n): [] for s in suits for n in LENGTHS}
    vis_err = []
    for n in LENGTHS:
        for k in range(trials):
            usable = [c for c in clips if len(c["gt"]) >= n]
            c = usable[k % len(usable)]
            s = int(rng.integers(0, len(c["gt"]) - n + 1))
            sl = slice(s, s + n)
            imu = simulate_imus(c["bone"][sl], c["dirs"][sl], c["dt"], REALISTIC_NOISE, rng,
                                up=UP)
            cal_true = imu.calibration
            G_heading = quat_wxyz_to_matrix(cal_true.world_to_global)  # (L, 3, 3)
            axis_true = quat_rotate(quat_conjugate(cal_true.sensor_to_bone),
                                    cal_true.limb_in_bone)
            # True hinge axis in the sensor frame from the mocap bones and true joints.
            n_gt = hinge_dirs_from_poses(c["gt"][sl], c["limbs"], c["parents"])
            R_bs = quat_wxyz_to_matrix(cal_true.sensor_to_bone)
            v = np.einsum("lji,flkj,flk->fli", R_bs, c["bone"][sl], n_gt)  # R_bs^T R_wb^T n
            ok = np.isfinite(v).all(-1)
            hinge_true = np.where(ok[..., None], v, 0).sum(0)
            hinge_true /= np.linalg.norm(hinge_true, axis=-1, keepdims=True)
            vision_dirs = limb_dirs_from_poses(c["vision"][sl], c["limbs"])
            vis_err.append(np.nanmean(vector_angle_deg(vision_dirs, c["dirs"][sl])))
            n_vis = hinge_dirs_from_poses(c["vision"][sl], c["limbs"], c["parents"])
            for suit, cfg in suits.items():
                if cfg.shared_global:
                    G = quat_wxyz_to_matrix(random_rotations(1, rng))[0]
                    # Readings in one shared global frame G: q' = G^T H_i q_i.
                    q = quat_multiply(quat_conjugate(_quat(G))[None, None],
                                      quat_multiply(cal_true.world_to_global[None], imu.quats))
                    G_true = np.broadcast_to(G, G_heading.shape)
                else:
                    q, G_true = imu.quats, G_heading
                cal = calibrate_from_video(q, vision_dirs, cfg)
                hinge = estimate_hinge_axes(cal, q, n_vis)
                rows[(suit, n)].append(np.stack((
                    rotation_angle_deg(cal.world_from_global, G_true),
                    vector_angle_deg(cal.limb_axis_in_sensor, axis_true),
                    rotation_angle_deg(anatomical_from_axes(cal.limb_axis_in_sensor, hinge),
                                       anatomical_from_axes(axis_true, hinge_true)),
                )))  # (3, L)
    print(f"\nA. Calibration from a vision-only pass (triangulated simulated heatmaps, mean "
          f"limb direction error of the vision pass {np.mean(vis_err):.1f} deg), realistic "
          f"IMU noise, {trials} trials per length (random windows of {', '.join(LONG_CLIPS)} "
          f"at 60 fps, a new IMU session each); degrees, mean / 90th percentile over trials x "
          f"8 sensors")
    print("| suit | frames | global | limb axis (sensor frame) | full sensor-to-bone |")
    print("|---|---:|---:|---:|---:|")
    for suit in suits:
        for n in LENGTHS:
            e = np.stack(rows[(suit, n)])  # (T, 3, L)
            cells = [f"{np.mean(e[:, i]):.2f} / {np.percentile(e[:, i], 90):.2f}"
                     for i in range(3)]
            print(f"| {suit} | {n} | " + " | ".join(cells) + " |")
    if figure:
        _calibration_figure(rows, suits, figure)
    return clips


def _calibration_figure(rows, suits, path):
    """Mean error (and 90th percentile, dashed) vs frames, one panel per suit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ("global", "limb axis", "full sensor-to-bone")
    fig, axes = plt.subplots(1, len(suits), figsize=(9, 3.4), sharey=True)
    for ax, suit in zip(axes, suits):
        e = np.stack([np.stack(rows[(suit, n)]) for n in LENGTHS])  # (lengths, T, 3, L)
        for i, (name, colour) in enumerate(zip(names, ("C0", "C1", "C2"))):
            x = e[:, :, i].reshape(len(LENGTHS), -1)  # (lengths, T * L)
            ax.plot(LENGTHS, x.mean(1), "o-", color=colour, label=f"{name} (mean)")
            ax.plot(LENGTHS, np.percentile(x, 90, axis=1), "--", color=colour, alpha=0.6)
        ax.set_xscale("log")
        ax.set_xlabel("frames (60 fps)")
        ax.set_title(suit)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("error (deg); dashed: 90th pct")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")


def _quat(R):
    from imupose.imu import matrix_to_quat_wxyz

    return matrix_to_quat_wxyz(R)


def drift_experiment(clips, seed: int, rate_deg_per_min: float = 60.0, window: int = 121):
    rng = np.random.default_rng(seed)
    c = clips[0]
    noise = ImuNoiseConfig(white_noise_deg=1.5, heading_drift_deg_per_min=rate_deg_per_min)
    imu = simulate_imus(c["bone"], c["dirs"], c["dt"], noise, rng, up=UP)
    vision_dirs = limb_dirs_from_poses(c["vision"], c["limbs"])
    cfg = VideoCalibrationConfig(shared_global=False, global_dof="heading")
    static = calibrate_from_video(imu.quats, vision_dirs, cfg)
    tracked, G_t = calibrate_with_heading_drift(imu.quats, vision_dirs, window, cfg)
    err = {
        "true calibration (static)": vector_angle_deg(imu.limb_dirs, c["dirs"]),
        "video calibration (static)": vector_angle_deg(static.limb_dirs(imu.quats), c["dirs"]),
        f"video calibration + heading tracking ({window}-frame windows)":
            vector_angle_deg(tracked.limb_dirs(imu.quats, G_t), c["dirs"]),
    }
    T = len(c["dirs"]) * c["dt"]
    print(f"\nB. Heading drift {rate_deg_per_min:g} deg/min per sensor (random sign), 1.5 deg "
          f"white noise, clip {c['name']} ({len(c['dirs'])} frames, {T:.1f} s; drift reaches "
          f"{rate_deg_per_min * T / 60:.0f} deg): IMU limb direction error vs the true limb "
          "(degrees)")
    print("| calibration | mean | 90th pct | last 10 % of frames |")
    print("|---|---:|---:|---:|")
    tail = slice(int(0.9 * len(c["dirs"])), None)
    for k, e in err.items():
        print(f"| {k} | {np.nanmean(e):.2f} | {np.nanpercentile(e, 90):.2f} | "
              f"{np.nanmean(e[tail]):.2f} |")


# --------------------------------------------------------------------------- C, D


def _failing(imu, calib, rng, mode):
    """One random sensor fails (``mode``) from a random frame in the first third."""
    q = imu.quats.copy()
    N, L = q.shape[:2]
    i, start = int(rng.integers(0, L)), int(rng.integers(0, max(N // 3, 1)))
    if mode == "stuck":
        q[start:, i] = q[start, i]
    else:
        q[start:, i] = quat_multiply(q[start:, i], np.array([0.0, 1.0, 0.0, 0.0]))
    failed = np.zeros((N, L), dtype=bool)
    failed[start:, i] = True
    return limb_dirs_from_sensor_quats(q, calib), failed


def _drifted(imu, calib, rng, dt, offset_deg=20.0, rate_deg_per_s=1.0):
    """Headings drifted since calibration: ``±(offset + rate t)`` per sensor."""
    N, L = imu.quats.shape[:2]
    sign = rng.choice([-1.0, 1.0], L)
    angle = np.radians(offset_deg + rate_deg_per_s * dt * np.arange(N))[:, None] * sign
    q = quat_multiply(axis_angle_to_quat_wxyz(np.broadcast_to(UP, (N, L, 3)), angle), imu.quats)
    return limb_dirs_from_sensor_quats(q, calib)


CONDITIONS = ("0°", "5°", "10°", "20°", "heading drift", "1 stuck", "1 flipped")


def imu_condition(name, bone, dirs, dt, rng):
    """``(limb_dirs (N, L, 3), failed (N, L))`` for one IMU condition."""
    base = ImuNoiseConfig(white_noise_deg=float(name[:-1])) if name.endswith("°") else \
        ImuNoiseConfig(white_noise_deg=1.5)
    imu = simulate_imus(bone, dirs, dt, base, rng, up=UP)
    failed = np.zeros(dirs.shape[:2], dtype=bool)
    if name == "heading drift":
        return _drifted(imu, imu.calibration, rng, dt), failed
    if name.startswith("1 "):
        return _failing(imu, imu.calibration, rng, name[2:])
    return imu.limb_dirs, failed


def _orpsm_runs(clips, frames, step, seed, device, rel_cfgs, raw=True, failure_scale=1.0):
    """PSM, raw ORPSM and one weighted ORPSM per entry of ``rel_cfgs`` on ``clips``.

    Returns ``(poses, gt (N, J, 3), segments (N,), skeleton, weights, theta_v, info)``:
    ``poses[key]`` ``(N, J, 3)``, ``weights[(name, condition)] = (w, failed)`` ``(N, L)``,
    ``theta_v`` the pooled ``noise_quantile`` of the disagreement of the noise-free (0°)
    IMUs with PSM;
    ``raw=False`` skips the raw ORPSM runs; ``failure_scale`` scales the simulated
    detector's failure rates and jitter (a weaker detector).
    """
    data = scene(clips, step, frames, seed, failure_scale=failure_scale)
    cfg = PSMConfig()
    rng = np.random.default_rng(seed + 1)
    out = {"PSM": []}
    for c in CONDITIONS:
        out[f"ORPSM raw {c}"] = []
        for name in rel_cfgs:
            out[f"ORPSM {name} {c}"] = []
    gts, segs, clean_theta = [], [], []
    weights = {(name, c): [] for name in rel_cfgs for c in CONDITIONS}
    t0 = time.perf_counter()
    for ci, clip in enumerate(data.clips):
        b = data.clip_bundle(clip)
        sel = data.clip_index == ci
        gts.append(b.joints_3d)
        segs.append(np.full(b.num_frames, ci))
        tri = triangulate_heatmaps(b.heatmaps, b.rig, b.heatmap_from_image)
        lengths = estimate_limb_lengths(tri, b.skeleton)
        psm = estimate_psm(b, False, cfg, limb_lengths=lengths, device=device)
        out["PSM"].append(psm)
        bone = quat_wxyz_to_matrix(data.imu_raw["bone_quats"][sel])
        dt = float(data.imu_raw["frame_time"][ci])
        vision_dirs = limb_dirs_from_poses(psm, b.imu_limb_indices)
        for c in CONDITIONS:
            dirs, failed = imu_condition(c, bone, gt_dirs(b), dt, rng)
            if c == "0°":
                clean_theta.append(vector_angle_deg(dirs, vision_dirs).ravel())
            bc = replace(b, limb_dirs=dirs)
            if raw:
                out[f"ORPSM raw {c}"].append(estimate_psm(bc, True, cfg, limb_lengths=lengths,
                                                          device=device))
            for name, rel_cfg in rel_cfgs.items():
                w = reliability_from_poses(dirs, psm, b.imu_limb_indices, rel_cfg)
                weights[(name, c)].append((w, failed))
                out[f"ORPSM {name} {c}"].append(estimate_psm(
                    bc, True, cfg, limb_lengths=lengths, device=device, limb_weights=w))
    poses = {k: np.concatenate(v) for k, v in out.items() if v}
    weights = {k: tuple(np.concatenate(x) for x in zip(*v)) for k, v in weights.items()}
    # The suit's noise level is a pooled quantile (ReliabilityConfig.noise_quantile).
    theta_v = float(np.nanquantile(np.concatenate(clean_theta), ReliabilityConfig().noise_quantile))
    info = (f"{', '.join(data.clips)}; every {step}th frame, <= {frames} per clip: "
            f"{sum(len(g) for g in gts)} frames, 4 views H36M S9, simulated SN heatmaps"
            + (f" with failures x {failure_scale:g}" if failure_scale != 1.0 else "") + "); PSM "
            f"{cfg.num_bins}^3 bins + refinement, kappa {cfg.orientation_weight}; "
            f"{time.perf_counter() - t0:.0f} s")
    return (poses, np.concatenate(gts), np.concatenate(segs), data.bundle.skeleton, weights,
            theta_v, info)


def _mpjpe_table(err, rel_names, labels):
    """Print the MPJPE table; returns ``{name: worst weighted - vision-only (mm)}``."""
    print("| method | " + " | ".join(CONDITIONS) + " |")
    print("|---|" + "---:|" * len(CONDITIONS))
    print("| PSM (vision only) | " + " | ".join(f"{err['PSM']:.1f}" for _ in CONDITIONS) + " |")
    print("| ORPSM, raw IMUs | " + " | ".join(f"{err[f'ORPSM raw {c}']:.1f}" for c in CONDITIONS)
          + " |")
    worst = {}
    for name in rel_names:
        print(f"| {labels[name]} | " + " | ".join(f"{err[f'ORPSM {name} {c}']:.1f}"
                                                  for c in CONDITIONS) + " |")
        worst[name] = max(err[f"ORPSM {name} {c}"] - err["PSM"] for c in CONDITIONS)
    return worst


def _gain_and_weights(err, weights, name):
    gain = []
    for c in CONDITIONS:
        raw, rel = err["PSM"] - err[f"ORPSM raw {c}"], err["PSM"] - err[f"ORPSM {name} {c}"]
        gain.append(f"{100 * rel / raw:.0f} %" if raw > 0.5 else "-")
    print("| gain kept (weighted vs raw, where raw gains > 0.5 mm) | " + " | ".join(gain)
          + " |")
    ws = []
    for c in CONDITIONS:
        w, f = weights[(name, c)]
        ws.append(f"{w[~f].mean():.2f}" + (f" / {w[f].mean():.2f}" if f.any() else ""))
    print("| mean weight (healthy / failed sensor) | " + " | ".join(ws) + " |")


def mpjpe_experiment(frames: int, step: int, seed: int, device: str, rel_cfg,
                     previous: bool = False):
    cfgs = {"rel": rel_cfg, **({"prev": previous_reliability()} if previous else {})}
    poses, gt, segs, skeleton, weights, theta_v, info = _orpsm_runs(
        TEST_CLIPS[:2] if QUICK else TEST_CLIPS, frames, step, seed, device, cfgs)
    err = {k: float(np.linalg.norm(v - gt, axis=-1).mean()) for k, v in poses.items()}
    noise = (f"noise weight theta_v {rel_cfg.noise_vision_deg:g} deg, sigma_0 "
             f"{rel_cfg.noise_scale_deg} deg" if rel_cfg.noise_scale_deg else "no noise weight")
    gate = (f"noise gate {rel_cfg.noise_threshold_deg:g} / {rel_cfg.noise_softness_deg:g} deg"
            if rel_cfg.noise_threshold_deg else "no noise gate")
    print(f"\nC. MPJPE (mm, all 16 joints) on the synthetic test clips ({info}; reliability: "
          f"median over {rel_cfg.window} frames, threshold {rel_cfg.threshold_deg:g} deg, "
          f"softness {rel_cfg.softness_deg:g} deg, steadiness gain {rel_cfg.spread_gain:g} "
          f"over {rel_cfg.spread_window} frames, frozen gate "
          f"{'off' if rel_cfg.stuck_speed_deg is None else 'on'}; {rel_cfg.noise_pooling}-"
          f"pooled {rel_cfg.noise_window}-frame {rel_cfg.noise_quantile:g}-quantile, {noise}, "
          f"{gate}; measured theta_v (that quantile) of noise-free IMUs vs PSM here "
          f"{theta_v:.1f} deg")
    labels = {"rel": "ORPSM + reliability", "prev": "ORPSM + previous reliability"}
    worst = _mpjpe_table(err, list(cfgs), labels)
    _gain_and_weights(err, weights, "rel")
    if previous:
        print("previous reliability (no steadiness threshold, no frozen gate, median pool):")
        _gain_and_weights(err, weights, "prev")
        print(f"previous: worst weighted - vision-only: {worst['prev']:+.2f} mm")
    print(f"worst weighted - vision-only: {worst['rel']:+.2f} mm")
    return poses, gt, segs, skeleton


TUNE_GAINS = (4.0, 8.0, 12.0)
WEAK_VISION = 2.5  # --tune's second vision: the simulated detector's failures x 2.5


def previous_reliability() -> ReliabilityConfig:
    """The method before the spread threshold, the frozen gate and the quantile pool."""
    return ReliabilityConfig(spread_gain=0.0, stuck_speed_deg=None, noise_quantile=0.5,
                             noise_vision_deg=5.6, noise_scale_deg=3.0,
                             noise_threshold_deg=13.0, noise_softness_deg=1.5,
                             noise_sample_max_deg=None)


def tune_experiment(frames: int, step: int, seed: int, device: str, clips=TRAIN_CLIPS[::2]):
    """``theta_v`` and the spread gain on training clips, with the SN detector and a weaker one.

    ``theta_v`` (``NOISE_VISION_DEG``): the pooled ``noise_quantile`` of the disagreement of
    noise-free IMUs with PSM. The weighted ORPSM must tell an IMU fault from a vision
    failure: the gain sweep runs every IMU condition twice, with the simulated SN heatmaps
    and with their failures x ``WEAK_VISION`` (vision failing often, IMUs healthy or
    faulty). Pick: least mean weighted MPJPE over both tables among the gains whose
    weighted ORPSM is nowhere worse than vision-only (``SPREAD_GAIN``). The previous method
    is printed beside it; ``sigma_0`` stays at the earlier sweep's 3 deg.
    """
    probe = _orpsm_runs(clips, frames, step, seed + 100, device, {}, raw=False)
    theta_v = round(probe[5], 1)
    del probe
    cfgs = {"prev": previous_reliability()}
    cfgs.update({f"g{k}": ReliabilityConfig(spread_gain=g, noise_vision_deg=theta_v)
                 for k, g in enumerate(TUNE_GAINS)})
    labels = {"prev": "weighted, previous method"}
    labels.update({f"g{k}": f"weighted, gain {g:g}" for k, g in enumerate(TUNE_GAINS)})
    worst, mean = {k: -np.inf for k in cfgs}, {k: 0.0 for k in cfgs}
    for scale in (1.0, WEAK_VISION):
        poses, gt, _, _, weights, _, info = _orpsm_runs(
            clips, frames, step, seed + 100, device, cfgs, failure_scale=scale)
        err = {k: float(np.linalg.norm(v - gt, axis=-1).mean()) for k, v in poses.items()}
        print(f"\nTUNE. Spread gain on TRAINING clips ({info}; measured theta_v (noise-free "
              f"IMUs vs PSM, pooled {ReliabilityConfig().noise_quantile:g}-quantile, SN "
              f"detector) {theta_v:g} deg, sigma_0 {ReliabilityConfig().noise_scale_deg:g} deg")
        w = _mpjpe_table(err, list(cfgs), labels)
        for k in cfgs:
            worst[k] = max(worst[k], w[k])
            mean[k] += np.mean([err[f"ORPSM {k} {c}"] for c in CONDITIONS]) / 2
        for k in cfgs:
            ws = []
            for c in CONDITIONS:
                wk, f = weights[(k, c)]
                ws.append(f"{wk[~f].mean():.2f}" + (f" / {wk[f].mean():.2f}" if f.any() else ""))
            print(f"| mean weight (healthy / failed), {labels[k]} | " + " | ".join(ws) + " |")
    for k in cfgs:
        print(f"{labels[k]}: worst - vision-only {worst[k]:+.2f} mm, mean over conditions "
              f"and both detectors {mean[k]:.2f} mm")
    ok = [k for k in cfgs if k != "prev" and worst[k] <= 0] or [k for k in cfgs if k != "prev"]
    best = min(ok, key=lambda k: mean[k])
    print(f"chosen: noise_vision_deg={theta_v:g}, spread_gain={cfgs[best].spread_gain:g}")


def temporal_experiment(poses, gt, segments, skeleton, seed, device, rel_cfg):
    print("\nD. Temporal smoothing (off by default; Savitzky-Golay 7 frames, order 2, outlier "
          "test 80 mm / 4 MAD, gaps <= 5 frames filled, longer ones and outliers at a clip's "
          "ends left NaN, median bone lengths re-imposed), MPJPE mm without -> with; 'without, "
          "same' on the joint samples the smoothed poses have, 'NaN' the share they lack")
    print("| input | frame rate | without | without, same | with | NaN |")
    print("|---|---|---:|---:|---:|---:|")

    def row(name, rate, raw, sm, truth):
        e0 = np.linalg.norm(raw - truth, axis=-1)  # (N, J)
        e1 = np.linalg.norm(sm - truth, axis=-1)
        ok = np.isfinite(e1)
        print(f"| {name} | {rate} | {np.nanmean(e0):.1f} | {np.nanmean(e0[ok]):.1f} | "
              f"{np.nanmean(e1):.1f} | {100 * (1 - ok.mean()):.1f} % |")

    for k in ("PSM", "ORPSM raw 5°", "ORPSM rel 5°", "ORPSM rel 1 flipped"):
        row(k, "7.5 fps", poses[k], smooth_poses(poses[k], skeleton, segments=segments), gt)
    data = scene(TEST_CLIPS[:2], 2, 4, seed + 7) if QUICK else scene(TEST_CLIPS, 2, 60, seed + 7)
    b = data.bundle
    tri = triangulate_heatmaps(b.heatmaps, b.rig, b.heatmap_from_image)
    runs = {"triangulation": tri, "PSM": [], "ORPSM + reliability, 5° IMUs": []}
    cfg, rng = PSMConfig(), np.random.default_rng(seed + 8)
    for ci, clip in enumerate(data.clips):
        bc = data.clip_bundle(clip)
        lengths = estimate_limb_lengths(tri[data.clip_index == ci], bc.skeleton)
        psm = estimate_psm(bc, False, cfg, limb_lengths=lengths, device=device)
        bone = quat_wxyz_to_matrix(data.imu_raw["bone_quats"][data.clip_index == ci])
        dirs, _ = imu_condition("5°", bone, gt_dirs(bc), float(data.imu_raw["frame_time"][ci]),
                                rng)
        w = reliability_from_poses(dirs, psm, bc.imu_limb_indices, rel_cfg)
        runs["PSM"].append(psm)
        runs["ORPSM + reliability, 5° IMUs"].append(estimate_psm(
            replace(bc, limb_dirs=dirs), True, cfg, limb_lengths=lengths, device=device,
            limb_weights=w))
    for k, v in runs.items():
        v = np.concatenate(v) if isinstance(v, list) else v
        sm = smooth_poses(v, b.skeleton, segments=data.clip_index)
        row(f"{k} ({b.num_frames} frames)", "30 fps", v, sm, b.joints_3d)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--mocap-dir", default=None,
                        help="folder of the CMU clips (default: $IMUPOSE_MOCAP_DIR, "
                        "else data/mocap/cmu)")
    parser.add_argument("--frames", type=int, default=12, help="test frames per clip (C)")
    parser.add_argument("--step", type=int, default=8)
    parser.add_argument("--trials", type=int, default=8, help="calibration trials per length")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threshold", type=float, default=ReliabilityConfig().threshold_deg)
    parser.add_argument("--skip", default="", help="comma list of parts to skip: A,B,C,D")
    parser.add_argument("--figure", default=None,
                        help="save the calibration-vs-length plot of A here (.png)")
    parser.add_argument("--tune", action="store_true",
                        help="only the reliability sweep on training clips (sets defaults)")
    parser.add_argument("--previous", action="store_true", help="C also with the previous "
                        "reliability (before the steadiness threshold and the frozen gate)")
    parser.add_argument("--quick", action="store_true", help="1 calibration trial on 200 "
                        "frames, 2 test clips x 2 frames: a check that it runs (CI)")
    args = parser.parse_args()
    if args.quick:
        global LONG_CLIPS, LENGTHS, QUICK
        args.trials, args.frames = 1, 2
        LONG_CLIPS, LENGTHS, QUICK = LONG_CLIPS[:1], (50, 100), True
    global MOCAP
    MOCAP = args.mocap_dir
    torch.set_num_threads(1)
    skip = set(args.skip.upper().split(",")) - {""}
    start = time.perf_counter()
    if args.tune:
        tune_experiment(args.frames, args.step, args.seed, args.device)
        print(f"\ntotal {time.perf_counter() - start:.0f} s")
        return
    if not {"A", "B"} <= skip:
        clips = (calibration_experiment(args.trials, args.seed, args.figure)
                 if "A" not in skip else None)
        if "B" not in skip:
            if clips is None:
                clips = calibration_experiment(1, args.seed)
            drift_experiment(clips, args.seed)
        print(f"(A+B: {time.perf_counter() - start:.0f} s)")
    if not {"C", "D"} <= skip:
        rel_cfg = ReliabilityConfig(threshold_deg=args.threshold)
        poses, gt, segs, sk = mpjpe_experiment(args.frames, args.step, args.seed, args.device,
                                               rel_cfg, args.previous)
        if "D" not in skip:
            temporal_experiment(poses, gt, segs, sk, args.seed, args.device, rel_cfg)
    print(f"\ntotal {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
