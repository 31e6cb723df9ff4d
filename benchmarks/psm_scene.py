"""The synthetic test scene of the PSM benchmarks (``psm_table2.py``, ``psm_speed.py``).

The test-split CMU clips on the real Human3.6M S9 rig through
:func:`imupose.synthetic.build_synthetic_dataset` (realistic IMU noise: 1.5 deg white
noise, bias walk, heading drift, 1 % dropouts). Heatmaps come from
:mod:`imupose.synthetic.heatmap_sim` (the paper's SimpleBaseline failure statistics).
"""

from __future__ import annotations

import imupose.synthetic as synthetic
from imupose.synthetic import TEST_CLIPS


def heatmap_source() -> str:
    return "imupose.synthetic.heatmap_sim (paper SN statistics)"


def build_scene(clips=TEST_CLIPS, step: int = 8, frames: int = 30, seed: int = 0,
                mocap_dir: str | None = None):
    """A :class:`~imupose.synthetic.scene.SyntheticDataset` of the test clips (``mocap_dir``:
    None = ``$IMUPOSE_MOCAP_DIR``, else the repository's ``data/mocap/cmu``)."""
    config = synthetic.SceneConfig(clips=tuple(clips), mocap_dir=mocap_dir, rig="h36m:S9",
                                   step=step, max_frames=frames, seed=seed)
    return synthetic.build_synthetic_dataset(config, progress=False)
