"""The synthetic world: mocap clips placed in camera rigs, rendered, with simulated
heatmaps and IMUs (:func:`build_synthetic_dataset` puts it together).

Every name loads on first use: importing one module does not import the others.
"""

from imupose._lazy import lazy_face

# name -> its module, imported on first use (PEP 562): importing one module of the
# package does not import them all.
_LAZY: dict[str, str] = {
    "SN_PCKH_HALF": "imupose.synthetic.heatmap_sim",
    "SN_PCKH_SIXTH": "imupose.synthetic.heatmap_sim",
    "TEST_CLIPS": "imupose.synthetic.splits",
    "TRAIN_CLIPS": "imupose.synthetic.splits",
    "BodyShape": "imupose.synthetic.body",
    "HeatmapSimConfig": "imupose.synthetic.heatmap_sim",
    "SessionConfig": "imupose.synthetic.session",
    "build_session": "imupose.synthetic.session",
    "sensor_map_yaml": "imupose.synthetic.session",
    "write_recording": "imupose.synthetic.session",
    "PlacementConfig": "imupose.synthetic.motion",
    "RenderConfig": "imupose.synthetic.render",
    "SceneConfig": "imupose.synthetic.scene",
    "SyntheticDataset": "imupose.synthetic.scene",
    "build_synthetic_dataset": "imupose.synthetic.scene",
    "capture_center": "imupose.synthetic.rigs",
    "clean_bundle": "imupose.synthetic.toy",
    "clip_files": "imupose.synthetic.mocap",
    "clip_name": "imupose.synthetic.mocap",
    "h36m_cameras": "imupose.synthetic.camera_rigs",
    "joint_visibility": "imupose.synthetic.render",
    "look_at": "imupose.synthetic.camera_rigs",
    "make_rig": "imupose.synthetic.rigs",
    "occluded_fraction": "imupose.synthetic.heatmap_sim",
    "place_motion": "imupose.synthetic.motion",
    "rates_from_targets": "imupose.synthetic.heatmap_sim",
    "render_views": "imupose.synthetic.render",
    "resolve_mocap_dir": "imupose.synthetic.mocap",
    "ring_rig": "imupose.synthetic.camera_rigs",
    "simulate_heatmaps": "imupose.synthetic.heatmap_sim",
    "toy_poses": "imupose.synthetic.toy",
}

__all__ = [
    "SN_PCKH_HALF",
    "SN_PCKH_SIXTH",
    "TEST_CLIPS",
    "TRAIN_CLIPS",
    "BodyShape",
    "HeatmapSimConfig",
    "SessionConfig",
    "build_session",
    "sensor_map_yaml",
    "write_recording",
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


__getattr__, __dir__ = lazy_face(__name__, _LAZY, globals())
