r"""Human3.6M from the H36M-Toolbox pickles, with virtual IMUs (the paper's Table 4).

``h36m_{train,validation}.pkl`` (H36M-Toolbox ``generate_labels.py``): one dict per image::

    image             's_09_act_02_subact_01_ca_01/s_09_act_02_subact_01_ca_01_000001.jpg'
    joints_2d         (17, 2) px, from Poses_D2_Positions
    joints_3d         (17, 3) camera frame mm, from Poses_D3_Positions_mono_UNIVERSAL
                      (a normalised skeleton shared by all subjects: NOT the subject's)
    joints_3d_camera  (17, 3) camera frame mm, from Poses_D3_Positions_mono (real skeleton)
    joints_vis        (17, 3) ones;  center, scale (box / 200 px), box (x_tl, y_tl, x_br, y_br)
    subject, action (2..16), subaction (1, 2), camera_id (0..3), image_id (1-based),
    video_id, source 'h36m', camera {R, T (3, 1) centre mm, fx, fy, cx, cy, k (3, 1), p (2, 1)}

The 17 joints are Human3.6M's 32 at ``[0, 1, 2, 3, 6, 7, 8, 12, 16, 14, 15, 17, 18, 19, 25,
26, 27]``, which is the ``h36m17`` order. imupose uses ``joints_3d_camera`` (the real
skeleton) and maps it to the world with ``x_world = R^T x_cam + T`` per view, averaging the
views. The toolbox's train/test split is S1, 5, 6, 7, 8 / S9, 11.

Virtual IMUs (the paper's proof of concept): the unit directions ``(child - parent)/||·||``
of the 8 IMU limbs from the world ground truth; optionally through
:func:`imupose.imu.simulate.simulate_imus` (white noise, bias walk, heading drift, dropout)
per sequence, with bone frames built twist-free from the limb directions (global-frame
noise makes the twist irrelevant to the limb direction).
"""

from __future__ import annotations

import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from imupose.errors import InputFileError
from imupose.formats.calibration.h36m import H36M_CAMERA_IDS, H36M_IMAGE_SIZES
from imupose.imu.simulate import ImuNoiseConfig, simulate_imus
from imupose.skeleton import H36M17, Skeleton

from .multiview_frames import MultiViewFrame
from .toolbox_pickles import (
    ImageStore,
    camera_from_toolbox,
    entry_array,
    entry_keys,
    group_by_instant,
    load_pickle_list,
)

H36M32_TO_H36M17 = (0, 1, 2, 3, 6, 7, 8, 12, 16, 14, 15, 17, 18, 19, 25, 26, 27)
FPS = 50.0
REAL_KEY = "joints_3d_camera"
UNIVERSAL_KEY = "joints_3d"
# Views of one instant must agree on the world joints; Human3.6M's per-camera files are
# transforms of the same mocap, so more than this means the wrong key or camera.
VIEW_AGREEMENT_MM = 5.0


def read_h36m_frames(
    annotations: str | Path,
    images: str | Path | None = None,
    cameras: tuple[int, ...] = (0, 1, 2, 3),
    subjects: tuple[int, ...] | None = None,
    step: int = 1,
    camera_data: str | Path | None = None,
    imu_noise: ImuNoiseConfig | None = None,
    seed: int = 0,
    allow_universal: bool = False,
    check_images: bool = True,
    progress: bool = False,
    trusted: bool = False,
) -> list[MultiViewFrame]:
    """Multi-view frames of an H36M-Toolbox pickle, with virtual IMU limb directions.

    Args:
        annotations: ``h36m_train.pkl`` or ``h36m_validation.pkl``.
        images: the ``images`` folder or images zip (``None``: no images).
        cameras: 0-based camera ids in view order. subjects: keep only these.
        step: keep every ``step``-th instant (the paper's code: 5 train, 64 test).
        camera_data: ``camera_data.pkl``; when given, its cameras replace the entries'.
        imu_noise: ``None`` for exact directions, else the simulated sensor noise.
        allow_universal: fall back to ``joints_3d`` (universal skeleton, with a warning)
            when ``joints_3d_camera`` is absent, as in older toolbox pickles.
        trusted: unpickle any class (default: containers and numpy arrays only).
    Raises:
        InputFileError: malformed pickle, missing key / wrong shape (entry and key named),
            views that disagree on the world joints, a missing image or camera.
    """
    path = Path(annotations)
    db = load_pickle_list(path, trusted)
    store = ImageStore(images) if images is not None else None
    groups, _ = group_by_instant(path, db, tuple(cameras))
    if subjects is not None:
        groups = [g for g in groups if g[0][0] in subjects]
    groups = groups[::step]
    key3d = REAL_KEY
    if groups and REAL_KEY not in db[groups[0][1][0]]:
        if not allow_universal:
            i = groups[0][1][0]
            raise InputFileError(path, f"entry {i} key {REAL_KEY!r}",
                                 "the real-skeleton camera-frame joints (H36M-Toolbox "
                                 "generate_labels.py); pass allow_universal=True to use the "
                                 "normalised 'joints_3d'", "missing")
        warnings.warn(f"{path}: no {REAL_KEY!r}; using the universal-skeleton {UNIVERSAL_KEY!r}",
                      stacklevel=2)
        key3d = UNIVERSAL_KEY
    rigs = _camera_data_rigs(camera_data, {g[0][0] for g in groups}) if camera_data else None
    J = H36M17.num_joints
    frames = []
    for (subject, action, subaction, image_id), idx in tqdm(groups, desc="h36m",
                                                            disable=not progress):
        cams, uv, vis, centers, scales, refs, world = [], [], [], [], [], [], []
        for v, i in enumerate(idx):
            e = db[i]
            size = H36M_IMAGE_SIZES[H36M_CAMERA_IDS[cameras[v]]]
            cam = camera_from_toolbox(path, i, e, size)
            if rigs is not None:
                cam = rigs[subject][cameras[v]]
            cams.append(cam)
            uv.append(entry_array(path, i, e, "joints_2d", (J, 2)))
            vis.append(entry_array(path, i, e, "joints_vis", (J, None))[:, 0])
            centers.append(entry_array(path, i, e, "center", (2,)))
            scales.append(entry_array(path, i, e, "scale", (2,)))
            x_cam = entry_array(path, i, e, key3d, (J, 3))
            world.append((x_cam - cam.t) @ cam.R)  # R^T (x_cam - t) = R^T x_cam + C
            if store is not None:
                if "image" not in e:
                    raise InputFileError(path, f"entry {i}", "a key 'image'", entry_keys(e))
                if not isinstance(e["image"], str):
                    raise InputFileError(path, f"entry {i} key 'image'", "an image path",
                                         type(e["image"]).__name__)
                if check_images:
                    store.check(e["image"])
                refs.append(store.ref(e["image"]))
        world = np.stack(world)  # (V, J, 3)
        spread = float(np.abs(world - world.mean(0)).max())
        if spread > VIEW_AGREEMENT_MM:
            raise InputFileError(path, f"entries {idx} key {key3d!r}",
                                 f"views that agree on the world joints within "
                                 f"{VIEW_AGREEMENT_MM} mm", f"{spread:.1f} mm apart")
        frames.append(MultiViewFrame(
            skeleton=H36M17, subject=subject, action=action, subaction=subaction,
            frame=image_id, images=refs, cameras=cams, center=np.stack(centers),
            scale=np.stack(scales), joints_2d=np.stack(uv), visibility=np.stack(vis),
            joints_3d=world.mean(0), camera_ids=tuple(cameras),
        ))
    add_virtual_imus(frames, imu_noise, seed)
    return frames


def _camera_data_rigs(path, subjects) -> dict:
    from imupose.formats.calibration.h36m import read_h36m_pkl

    rigs = {}
    for s in subjects:
        cams = read_h36m_pkl(path, s)
        by_name = {c.name: c for c in cams}
        rigs[s] = {}
        for cid, name in enumerate(H36M_CAMERA_IDS):
            if name in by_name:
                rigs[s][cid] = by_name[name]
            elif cid < len(cams):
                rigs[s][cid] = cams[cid]
        missing = [c for c in range(4) if c not in rigs[s]]
        if missing:
            raise InputFileError(path, f"subject {s}", "cameras 1-4", f"no camera {missing}")
    return rigs


def limb_directions(joints_3d: np.ndarray, skeleton: Skeleton = H36M17) -> np.ndarray:
    """``(..., L, 3)`` unit IMU limb directions (parent -> child) of ``(..., J, 3)`` joints."""
    pairs = skeleton.imu_limb_indices
    d = joints_3d[..., pairs[:, 1], :] - joints_3d[..., pairs[:, 0], :]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def twist_free_bone_rotations(limb_dirs: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` bone -> world rotations whose third column is the limb direction."""
    z = limb_dirs / np.linalg.norm(limb_dirs, axis=-1, keepdims=True)
    helper = np.where(np.abs(z[..., 2:3]) < 0.9, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def add_virtual_imus(frames: list[MultiViewFrame], noise: ImuNoiseConfig | None,
                     seed: int = 0) -> None:
    """Set each frame's ``limb_dirs`` from its ground truth, through the noise model if any.

    Noise is simulated per sequence ``(subject, action, subaction)`` over its frames in
    ``image_id`` order, with the frame spacing taken from the ``image_id`` steps (50 fps).
    """
    if not frames:
        return
    skeleton = frames[0].skeleton
    if noise is None:
        for fr in frames:
            fr.limb_dirs = limb_directions(fr.joints_3d, skeleton)
        return
    rng = np.random.default_rng(seed)
    by_seq: dict[tuple, list[MultiViewFrame]] = defaultdict(list)
    for fr in frames:
        by_seq[(fr.subject, fr.action, fr.subaction)].append(fr)
    for key in sorted(by_seq):
        seq = sorted(by_seq[key], key=lambda f: f.frame)
        dirs = limb_directions(np.stack([f.joints_3d for f in seq]), skeleton)  # (N, L, 3)
        ids = np.array([f.frame for f in seq])
        spacing = float(np.median(np.diff(ids))) if len(ids) > 1 else 1.0
        readings = simulate_imus(twist_free_bone_rotations(dirs), dirs, spacing / FPS, noise,
                                 rng, up=np.array([0.0, 0.0, 1.0]))
        for f, d in zip(seq, readings.limb_dirs):
            f.limb_dirs = d
