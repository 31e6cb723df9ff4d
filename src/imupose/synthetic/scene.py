r"""The synthetic multi-view + IMU world built from real motion capture.

:func:`build_synthetic_dataset` turns CMU clips into the bundle (docs/design.md, "The bundle"):

1. each clip is read (:mod:`imupose.formats.bvh`), subsampled (``step``, ``max_frames``) and
   placed on the floor of the rig's Z-up world (:mod:`imupose.synthetic.motion`) with a random
   heading, and gets a random body shape;
2. eight virtual IMUs ride on its limb bones (:mod:`imupose.imu.simulate`), one recording
   session (calibration, noise) per clip;
3. every view gets the Total Capture toolbox crop: a ``box_mm`` square around the ground
   truth root at its depth (:func:`~imupose.geometry.camera.root_box`), mapped onto an
   ``image_size`` crop and its ``heatmap_size`` heatmap;
4. per-joint visibility comes from the capsule body (:func:`imupose.synthetic.render.
   joint_visibility`) and the image bounds, and the heatmaps from the failure simulator
   (:mod:`imupose.synthetic.heatmap_sim`) at the true 2D joints; with ``render_images`` the
   crops are also ray-cast (:func:`imupose.synthetic.render.render_views`).

Frame ids: ``frame_ids = clip_index * FRAME_ID_STRIDE + frame`` where ``frame`` is the clip's
frame index after dropping the T-pose and ``clip_index`` is the clip's position in
``SceneConfig.clips``. One bundle holds all clips; ``subject`` is the clip id (clips joined
by ``+`` when several) and ``action`` the clip's action label (``mixed`` when several);
:meth:`SyntheticDataset.clip_bundle` cuts one clip out with its own subject/action.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from imupose.errors import ImuposeError
from imupose.formats.bundle import Bundle
from imupose.formats.bvh import load_motion
from imupose.geometry.camera import crop_affine, root_box, scale_affine
from imupose.geometry.rig import Rig
from imupose.imu.quaternion import matrix_to_quat_wxyz
from imupose.imu.simulate import REALISTIC_NOISE, ImuNoiseConfig, simulate_imus
from imupose.synthetic.body import BodyShape
from imupose.synthetic.mocap import clip_file, clip_name
from imupose.synthetic.motion import PlacementConfig, place_motion
from imupose.synthetic.render import RenderConfig, joint_visibility, render_views
from imupose.synthetic.rigs import WORLD_UP, RingConfig, capture_center, make_rig
from imupose.synthetic.splits import SHIPPED_CLIPS, clip_action

FRAME_ID_STRIDE = 100_000


def _heatmap_sim():
    from imupose.synthetic import heatmap_sim

    return heatmap_sim


@dataclass
class SceneConfig:
    """Everything that defines a synthetic dataset (all randomness flows from ``seed``).

    Attributes:
        clips: CMU clip ids (``"002_03"``) or clip file paths.
        mocap_dir: folder of the clips; None = ``$IMUPOSE_MOCAP_DIR``, else the shipped
            copy (:func:`imupose.synthetic.mocap.resolve_mocap_dir`).
        rig: ``"h36m:S9"`` (real Human3.6M rig of a subject) or ``"ring:V"``.
        ring: geometry of ``ring:V`` rigs.
        step: keep every ``step``-th frame. max_frames: at most this many per clip.
        image_size: ``(W, H)`` of the view crops (rendered images, crop affine).
        heatmap_size: ``(W, H)`` of the heatmaps.
        box_mm: side of the square box around the root that each crop shows.
        placement: floor / heading / rigid-limb options.
        yaw_tries: random headings tried per clip; the one keeping most joints in view wins.
        imu: IMU noise model.
        heatmaps: :class:`imupose.synthetic.heatmap_sim.HeatmapSimConfig` (None = its defaults,
            the paper's SimpleBaseline statistics).
        random_body: a random body shape (capsule radii) per clip, else the default.
        render_images: also ray-cast the crops (slow: ~V crops per frame).
        render: renderer options (its ``shape`` is replaced by the clip's body).
        max_memory_gb: refuse to build more heatmaps (and images) than this, in memory.
        seed: the one random seed.
    """

    clips: tuple[str, ...] = SHIPPED_CLIPS
    mocap_dir: str | None = None
    rig: str = "h36m:S9"
    ring: RingConfig = field(default_factory=RingConfig)
    step: int = 1
    max_frames: int | None = None
    image_size: tuple[int, int] = (256, 256)
    heatmap_size: tuple[int, int] = (64, 64)
    box_mm: float = 2000.0
    placement: PlacementConfig = field(default_factory=PlacementConfig)
    yaw_tries: int = 8
    imu: ImuNoiseConfig = field(default_factory=lambda: REALISTIC_NOISE)
    heatmaps: object | None = None
    random_body: bool = True
    render_images: bool = False
    render: RenderConfig = field(default_factory=RenderConfig)
    max_memory_gb: float = 8.0
    seed: int = 0

    def __post_init__(self) -> None:
        self.clips = tuple(self.clips)
        if not self.clips:
            raise ImuposeError("SceneConfig.clips: expected at least one clip id")
        if self.step < 1 or (self.max_frames is not None and self.max_frames < 1):
            raise ImuposeError("SceneConfig: step and max_frames must be >= 1")
        for name in ("image_size", "heatmap_size"):
            size = tuple(int(v) for v in getattr(self, name))
            if len(size) != 2 or min(size) < 2:
                raise ImuposeError(f"SceneConfig.{name}: expected (W, H) >= 2, got {size}")
            setattr(self, name, size)


@dataclass
class SyntheticDataset:
    """A built dataset.

    Attributes:
        bundle: the bundle (docs/design.md, "The bundle") (simulated heatmaps, rig, crops, IMU limb
            directions, ground truth).
        imu_raw: arrays of ``imu_raw.npz``: ``quats (N, L, 4)`` raw readings in each
            sensor's global frame (NaN = dropped), ``clip_index (N,)``, and per clip
            ``sensor_to_bone (C, L, 4)``, ``heading (C, L)``, ``limb_in_bone (C, L, 3)``,
            ``up (3,)``, ``failed (N, L)``, ``bone_quats (N, L, 4)`` (ground truth bone ->
            world), ``clips (C,)``, ``imu_limbs (L, 2)``, ``frame_time (C,)``.
        images: ``(N, V, H, W, 3)`` uint8 crops when rendered, else None.
        crop_from_image: ``(N, V, 2, 3)`` image pixel -> ``image_size`` crop affine.
        clips: the clip ids; clip_index: ``(N,)`` clip of each frame.
    """

    bundle: Bundle
    imu_raw: dict[str, np.ndarray]
    images: np.ndarray | None
    crop_from_image: np.ndarray
    clips: tuple[str, ...]
    clip_index: np.ndarray

    def clip_bundle(self, clip: str) -> Bundle:
        """The frames of one clip, with ``subject`` = clip id and its action label."""
        if clip not in self.clips:
            raise ImuposeError(f"clip {clip!r} is not in this dataset: {self.clips}")
        sub = self.bundle.subset(self.clip_index == self.clips.index(clip))
        return replace(sub, subject=clip, action=clip_action(clip))


def clip_path(clip: str, mocap_dir: str | os.PathLike | None = None) -> Path:
    """The BVH file of ``clip`` (an id like ``"002_03"`` or a path to a clip file), found
    by the one rule of :func:`imupose.synthetic.mocap.resolve_mocap_dir`."""
    return clip_file(clip, mocap_dir)


def build_synthetic_dataset(config: SceneConfig, progress: bool = True) -> SyntheticDataset:
    """Build the synthetic dataset of ``config`` (see the module docstring)."""
    rng = np.random.default_rng(config.seed)
    cameras = make_rig(config.rig, config.ring)
    rig = Rig.from_cameras(cameras)
    K, dist, R, t = rig.to_arrays().values()  # writable copies for the renderer's kernels
    sizes = rig.image_size  # (V, 2)
    center = capture_center(cameras)

    joints, bones, dirs, quats, clip_index, frame_ids, shapes = [], [], [], [], [], [], []
    per_clip: dict[str, list] = {"sensor_to_bone": [], "heading": [], "limb_in_bone": [],
                                 "frame_time": []}
    failed = []
    names = tuple(clip_name(c) for c in config.clips)
    for ci, clip in enumerate(tqdm(config.clips, desc="clips", disable=not progress)):
        motion = load_motion(clip_path(clip, config.mocap_dir))
        keep = np.arange(0, motion.joints.shape[0], config.step)[: config.max_frames]
        motion = replace(motion, joints=motion.joints[keep],
                         bone_rotations=motion.bone_rotations[keep])
        placed = _place_in_view(motion, center, config, rng, rig)
        dt = motion.frame_time * config.step
        imu = simulate_imus(placed.bone_rotations, placed.limb_dirs, dt, config.imu, rng,
                            up=WORLD_UP)
        joints.append(placed.joints)
        bones.append(matrix_to_quat_wxyz(placed.bone_rotations))
        dirs.append(imu.limb_dirs)
        quats.append(imu.quats)
        failed.append(imu.failed)
        clip_index.append(np.full(len(keep), ci))
        frame_ids.append(ci * FRAME_ID_STRIDE + keep)
        shapes.append(BodyShape.sample(rng) if config.random_body else config.render.shape)
        for k in ("sensor_to_bone", "heading", "limb_in_bone"):
            per_clip[k].append(getattr(imu.calibration, k))
        per_clip["frame_time"].append(dt)
    skeleton = placed.skeleton
    joints_3d = np.concatenate(joints)  # (N, J, 3)
    clip_index = np.concatenate(clip_index)
    N, V = len(joints_3d), rig.num_views
    W, H = config.heatmap_size
    need = N * V * skeleton.num_joints * W * H * 4
    if config.render_images:
        need += N * V * config.image_size[0] * config.image_size[1] * 3
    if need > config.max_memory_gb * 1e9:
        raise ImuposeError(
            f"{N} frames x {V} views need {need / 1e9:.1f} GB of heatmaps/images, more than "
            f"max_memory_gb = {config.max_memory_gb:g}; keep fewer frames (step, max_frames)"
        )

    joints_2d = rig.project(joints_3d)  # (N, V, J, 2) image px
    centre, box = root_box(joints_3d[:, None, skeleton.root], K, R, t, config.box_mm)
    crop_from_image = crop_affine(centre, box, config.image_size)  # (N, V, 2, 3)
    heatmap_from_image = scale_affine(crop_from_image, config.image_size, config.heatmap_size)

    visibility = np.empty((N, V, skeleton.num_joints), dtype=bool)
    for ci in range(len(config.clips)):
        sel = clip_index == ci
        visibility[sel] = joint_visibility(
            joints_3d[sel], K, dist, R, t, shapes[ci], skeleton,
            config.render.occlusion_margin_mm,
        )
    in_image = np.all(
        (joints_2d >= -0.5) & (joints_2d <= sizes[None, :, None, :] - 0.5), axis=-1
    ) & np.isfinite(joints_2d).all(-1)
    visibility &= in_image

    hm_points = np.einsum("nvab,nvjb->nvja", heatmap_from_image[..., :2], joints_2d) \
        + heatmap_from_image[:, :, None, :, 2]  # (N, V, J, 2) heatmap px
    # Heatmap pixels per mm at each joint's depth: the crop's scale times f / z.
    z = np.einsum("vab,njb->nvja", R, joints_3d)[..., 2] + t[None, :, None, 2]  # (N, V, J)
    focal = 0.5 * (K[:, 0, 0] + K[:, 1, 1])  # (V,)
    hm_scale = np.hypot(heatmap_from_image[..., 0, 0], heatmap_from_image[..., 1, 0])  # (N, V)
    px_per_mm = hm_scale[..., None] * focal[None, :, None] / np.where(z > 0, z, np.nan)
    px_per_mm = np.where(np.isfinite(px_per_mm), px_per_mm, hm_scale[..., None] * 1e-3)
    heatmaps = _heatmap_sim().simulate_heatmaps(
        hm_points, visibility, px_per_mm, skeleton=skeleton, size=config.heatmap_size, rng=rng,
        config=config.heatmaps, progress=progress,
    ).astype(np.float32, copy=False)

    subject = "+".join(names)
    actions = {clip_action(n) for n in names}
    bundle = Bundle.from_rig(
        skeleton, heatmaps, rig, heatmap_from_image,
        imu_limbs=np.array(skeleton.imu_limbs), limb_dirs=np.concatenate(dirs),
        joints_3d=joints_3d, joints_2d=joints_2d, visibility=visibility,
        frame_ids=np.concatenate(frame_ids), subject=subject,
        action=actions.pop() if len(actions) == 1 else "mixed",
    )

    images = None
    if config.render_images:
        images = np.empty((N, V, config.image_size[1], config.image_size[0], 3), dtype=np.uint8)
        for n in tqdm(range(N), desc="render", disable=not progress):
            cfg = replace(config.render, shape=shapes[clip_index[n]])
            out = render_views(joints_3d[n], K, dist, R, t, crop_from_image[n],
                               config.image_size, rng, cfg, skeleton)
            images[n] = out.images

    imu_raw = {
        "quats": np.concatenate(quats), "bone_quats": np.concatenate(bones),
        "failed": np.concatenate(failed), "clip_index": clip_index,
        "frame_ids": bundle.frame_ids, "clips": np.array(names),
        "imu_limbs": np.array(skeleton.imu_limbs), "up": WORLD_UP.copy(),
        **{k: np.stack(v) if k != "frame_time" else np.array(v) for k, v in per_clip.items()},
    }
    return SyntheticDataset(bundle=bundle, imu_raw=imu_raw, images=images,
                            crop_from_image=crop_from_image, clips=names,
                            clip_index=clip_index)


def _place_in_view(motion, center, config, rng, rig: Rig):
    """Place the clip; with random yaw, the best of ``yaw_tries`` random headings.

    Long walks leave a real rig's field of view for some headings; keeping the heading
    that keeps most joints inside all images (still random, drawn from ``rng``) uses the
    capture volume as a real recording would.
    """
    tries = config.yaw_tries if config.placement.random_yaw else 1
    best, best_score = None, -1.0
    for _ in range(tries):
        placed = place_motion(motion, center, config.placement, rng)
        uv = rig.project(placed.joints)  # (T, V, J, 2)
        score = float(np.mean(np.all((uv >= 0) & (uv < rig.image_size[None, :, None, :] - 1),
                                     -1)))
        if score > best_score:
            best, best_score = placed, score
    return best
