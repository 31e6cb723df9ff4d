"""Checks of the synthetic world's motion and IMUs over all shared CMU clips.

Prints, per clip: frames, the largest bone-length std over the limbs that are single BVH
bones (the 8 IMU limbs and root-hips) and over all limbs without / with rigid limbs, the
floor (lowest-ankle percentile) and the median / 5th / 95th percentile head height above
the floor, and the fraction of joints inside the H36M S9 images. Then the IMU figures:
zero-noise direction error and white-noise RMS against the configured RMS.

    python benchmarks/synthetic_motion_checks.py [--mocap-dir DIR]
"""

from __future__ import annotations

import argparse

import numpy as np

from imupose.formats import load_motion
from imupose.geometry import cameras_to_arrays, project_points
from imupose.imu import (
    ImuNoiseConfig,
    matrix_to_quat_wxyz,
    quat_angle_between,
    sensor_quats_from_bones,
    simulate_imus,
)
from imupose.skeleton import TOTALCAPTURE16 as S
from imupose.synthetic import (
    PlacementConfig,
    capture_center,
    clip_files,
    clip_name,
    make_rig,
    place_motion,
    resolve_mocap_dir,
)


def _limb_std(joints: np.ndarray, limbs) -> np.ndarray:
    return np.array([np.linalg.norm(joints[:, c] - joints[:, p], axis=-1).std() for p, c in limbs])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--mocap-dir", default=None,
                        help="folder of the CMU clips (default: $IMUPOSE_MOCAP_DIR, "
                        "else data/mocap/cmu)")
    args = parser.parse_args()
    paths = list(clip_files(args.mocap_dir).values())
    if not paths:
        raise SystemExit(f"no clips in {resolve_mocap_dir(args.mocap_dir)}")
    cams = make_rig("h36m:S9")
    rig = cameras_to_arrays(cams)
    center = capture_center(cams)
    rigid_bones = [tuple(x) for x in S.imu_limb_indices] + [(0, S.index("lhip")),
                                                              (0, S.index("rhip"))]
    rng = np.random.default_rng(0)
    print(f"{'clip':8s} {'frames':>6s} {'bone std':>9s} {'all raw':>8s} {'all rigid':>9s} "
          f"{'ankle p5':>8s} {'head med':>8s} {'head p5':>8s} {'head p95':>8s} {'in img':>6s}")
    worst = {"bone": 0.0, "raw": 0.0, "rigid": 0.0}
    heads, imu_err0, imu_rms = [], [], []
    for path in paths:
        m = load_motion(path)
        raw = place_motion(m, center, PlacementConfig(rigid_limbs=False), rng)
        rig_m = place_motion(m, center, PlacementConfig(), rng)
        bone = _limb_std(raw.joints, rigid_bones).max()
        all_raw = _limb_std(raw.joints, S.limbs).max()
        all_rigid = _limb_std(rig_m.joints, S.limbs).max()
        worst = {"bone": max(worst["bone"], bone), "raw": max(worst["raw"], all_raw),
                 "rigid": max(worst["rigid"], all_rigid)}
        z = rig_m.joints[..., 2]
        ank = np.percentile(z[:, [S.index("lankle"), S.index("rankle")]].min(1), 5)
        head = z[:, S.index("head")]
        heads.append(np.median(head))
        uv = project_points(rig_m.joints[:, None], rig["K"], rig["dist"], rig["R"], rig["t"])
        inside = ((uv >= 0) & (uv < 1000)).all(-1).mean()
        print(f"{clip_name(path):8s} {len(z):6d} {bone:9.2e} {all_raw:8.2f} "
              f"{all_rigid:9.2e} {ank:8.1f} {np.median(head):8.0f} "
              f"{np.percentile(head, 5):8.0f} {np.percentile(head, 95):8.0f} {inside:6.3f}")
        # IMUs on this clip: exact without noise, configured RMS with white noise.
        out = simulate_imus(rig_m.bone_rotations, rig_m.limb_dirs, m.frame_time,
                            ImuNoiseConfig(), rng)
        imu_err0.append(np.abs(out.limb_dirs - rig_m.limb_dirs).max())
        noisy = simulate_imus(rig_m.bone_rotations, rig_m.limb_dirs, m.frame_time,
                              ImuNoiseConfig(white_noise_deg=2.0), rng)
        true = sensor_quats_from_bones(matrix_to_quat_wxyz(rig_m.bone_rotations),
                                       noisy.calibration)
        imu_rms.append(np.rad2deg(quat_angle_between(noisy.quats, true)) ** 2)
    print(f"\n{len(paths)} clips: max bone-length std, single-bone limbs {worst['bone']:.2e} mm; "
          f"all limbs raw {worst['raw']:.2f} mm; all limbs rigid {worst['rigid']:.2e} mm")
    print(f"median head height over clips: min {min(heads):.0f} max {max(heads):.0f} mm")
    rms = np.sqrt(np.mean(np.concatenate([e.ravel() for e in imu_rms])))
    print(f"IMUs: zero-noise max |limb dir error| {max(imu_err0):.2e}; "
          f"white noise 2.00 deg configured -> {rms:.3f} deg measured RMS")


if __name__ == "__main__":
    main()
