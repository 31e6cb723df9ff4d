"""Tiny procedural scenes with known answers, for tests and the interim demo.

Not a motion model: a rest pose built from joint names, swung limbs and a walk around a
1 m circle around the origin (inside the Human3.6M capture area, so the real
:func:`~imupose.synthetic.camera_rigs.h36m_cameras` see it, as does any
:func:`~imupose.synthetic.camera_rigs.ring_rig`), with clean Gaussian heatmaps rendered at the
exact projections. World frame: z up, floor at z = 0, millimetres (as Human3.6M).
"""

from __future__ import annotations

import numpy as np

from imupose.formats.bundle import Bundle
from imupose.geometry.camera import Camera, apply_affine, crop_affine, root_box
from imupose.geometry.rig import Rig
from imupose.heatmaps import gaussian_heatmaps
from imupose.skeleton import Skeleton

# Rest positions (x = subject's left, y = forward, z = up), mm.
_REST = {
    "root": (0, 0, 950), "belly": (0, 0, 1200), "neck": (0, 0, 1500), "nose": (0, 90, 1600),
    "head": (0, 0, 1720),
    "lhip": (120, 0, 930), "lknee": (120, 10, 510), "lankle": (120, -10, 90),
    "lshoulder": (180, 0, 1460), "lelbow": (190, 0, 1180), "lwrist": (200, 30, 930),
}
_SWING = {"hip": 0.5, "knee": 0.6, "shoulder": 0.45, "elbow": 0.5}  # amplitude, rad


def _rest_pose(skeleton: Skeleton) -> np.ndarray:
    out = []
    for name in skeleton.joint_names:
        key = "l" + name[1:] if name[:1] == "r" and "l" + name[1:] in _REST else name
        if key not in _REST:
            raise ValueError(f"toy poses know no rest position for joint {name!r}")
        x, y, z = _REST[key]
        out.append((-x if key != name else x, y, z))
    return np.asarray(out, dtype=np.float64)


def _rot_x(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1),
                     np.stack([z, s, c], -1)], -2)


def _rot_z(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def toy_poses(skeleton: Skeleton, num_frames: int, seed: int = 0, fps: float = 25.0):
    """A person walking around a 1 m circle with swinging arms and legs.

    Returns:
        ``(num_frames, J, 3)`` float64 world joints, mm.
    """
    rng = np.random.default_rng(seed)
    rest = _rest_pose(skeleton) * rng.uniform(0.9, 1.1)
    rest[:, 2] -= rest[:, 2].min() - 80  # ankles 8 cm above the floor
    J, T = skeleton.num_joints, np.arange(num_frames) / fps
    phase = 2 * np.pi * 0.9 * T + rng.uniform(0, 2 * np.pi)  # (N,) gait phase
    angles = np.zeros((num_frames, J))
    for j in range(J):
        kind = skeleton.joint_type(j)
        if kind in _SWING:
            side = 1.0 if skeleton.is_left(j) else -1.0
            angles[:, j] = _SWING[kind] * np.sin(phase + (kind in ("hip", "knee")) * np.pi) * side
            if kind in ("knee", "elbow"):
                angles[:, j] = np.abs(angles[:, j]) * (-1 if kind == "knee" else 1)
    # Forward kinematics: joint j's local rotation turns the offsets of its descendants.
    world_rot = np.zeros((num_frames, J, 3, 3))
    pos = np.zeros((num_frames, J, 3))
    yaw = _rot_z(0.4 * T + rng.uniform(0, 2 * np.pi))  # (N, 3, 3)
    for j in skeleton.topological_order:
        p = skeleton.parents[j]
        local = _rot_x(angles[:, j])  # (N, 3, 3)
        if p < 0:
            world_rot[:, j] = yaw @ local
            centre = 1000 * np.stack([np.cos(0.4 * T), np.sin(0.4 * T), 0 * T], -1)
            pos[:, j] = centre + np.array([0, 0, rest[j, 2]])
        else:
            offset = rest[j] - rest[p]
            pos[:, j] = pos[:, p] + np.einsum("nab,b->na", world_rot[:, p], offset)
            world_rot[:, j] = world_rot[:, p] @ local
    return pos


def clean_bundle(
    skeleton: Skeleton,
    joints_3d: np.ndarray,
    cameras: list[Camera] | Rig,
    heatmap_size: tuple[int, int] = (64, 64),
    sigma: float = 2.0,
    box_mm: float = 2000.0,
) -> Bundle:
    """A bundle of noise-free Gaussian heatmaps at the projections of known poses.

    Crops follow the Total Capture / H36M toolbox: a ``box_mm`` box around the root
    (:func:`root_box`), mapped onto the heatmap by :func:`crop_affine`. IMU directions
    are the exact ground-truth limb directions; limb lengths their sequence means.

    Args:
        joints_3d: ``(N, J, 3)`` world joints, mm.
    """
    rig = cameras if isinstance(cameras, Rig) else Rig.from_cameras(cameras)
    root = joints_3d[:, skeleton.root]  # (N, 3)
    centre, size = root_box(root[:, None], rig.K[None], rig.R[None], rig.t[None],
                            box_mm)  # (N, V, 2)
    A = crop_affine(centre, size, heatmap_size)  # (N, V, 2, 3)
    joints_2d = rig.project(joints_3d)  # (N, V, J, 2) image px
    heat_px = apply_affine(joints_2d, A)  # (N, V, J, 2)
    heatmaps = gaussian_heatmaps(heat_px, heatmap_size, sigma).astype(np.float32)
    sizes = rig.image_size  # (V, 2); None only for a Rig of unknown image sizes
    if sizes is None:
        sizes = np.array([c.image_size for c in rig.cameras()])
    inside = (joints_2d >= -0.5).all(-1) & (joints_2d < sizes[None, :, None] - 0.5).all(-1)
    limbs = skeleton.imu_limb_indices  # (L, 2)
    d = joints_3d[:, limbs[:, 1]] - joints_3d[:, limbs[:, 0]]  # (N, L, 3)
    parents = np.array(skeleton.parents)
    non_root = [j for j in range(skeleton.num_joints) if parents[j] >= 0]
    lengths = np.linalg.norm(joints_3d[:, non_root] - joints_3d[:, parents[non_root]], axis=-1)
    return Bundle.from_rig(
        skeleton, heatmaps, rig, A,
        imu_limbs=np.array(skeleton.imu_limbs, dtype=str).reshape(-1, 2),
        limb_dirs=d / np.linalg.norm(d, axis=-1, keepdims=True),
        limb_lengths_mm=lengths.mean(0), joints_3d=joints_3d, joints_2d=joints_2d,
        visibility=inside & np.isfinite(joints_2d).all(-1),
        frame_ids=np.arange(len(joints_3d)),
    )
