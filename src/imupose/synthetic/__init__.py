"""The synthetic world: mocap clips placed in camera rigs, rendered, with simulated
heatmaps and IMUs (:func:`build_synthetic_dataset` puts it together)."""

from imupose.synthetic.camera_rigs import h36m_cameras, look_at, ring_rig
from imupose.synthetic.heatmap_sim import (
    SN_PCKH_HALF,
    SN_PCKH_SIXTH,
    HeatmapSimConfig,
    occluded_fraction,
    rates_from_targets,
    simulate_heatmaps,
)
from imupose.synthetic.mocap import clip_files, clip_name, resolve_mocap_dir
from imupose.synthetic.motion import PlacementConfig, place_motion
from imupose.synthetic.render import RenderConfig, joint_visibility, render_views
from imupose.synthetic.rigs import capture_center, make_rig
from imupose.synthetic.scene import SceneConfig, SyntheticDataset, build_synthetic_dataset
from imupose.synthetic.splits import TEST_CLIPS, TRAIN_CLIPS
from imupose.synthetic.toy import clean_bundle, toy_poses

__all__ = [
    "SN_PCKH_HALF",
    "SN_PCKH_SIXTH",
    "TEST_CLIPS",
    "TRAIN_CLIPS",
    "HeatmapSimConfig",
    "PlacementConfig",
    "RenderConfig",
    "SceneConfig",
    "SyntheticDataset",
    "build_synthetic_dataset",
    "capture_center",
    "clean_bundle",
    "clip_files",
    "clip_name",
    "h36m_cameras",
    "joint_visibility",
    "look_at",
    "make_rig",
    "occluded_fraction",
    "place_motion",
    "rates_from_targets",
    "render_views",
    "resolve_mocap_dir",
    "ring_rig",
    "simulate_heatmaps",
    "toy_poses",
]
