"""The synthetic test scene of the PSM benchmarks (``psm_table2.py``, ``psm_speed.py``).

The test-split CMU clips on the real Human3.6M S9 rig through
:func:`imupose.synthetic.scene.build_synthetic_dataset` (realistic IMU noise: 1.5 deg white
noise, bias walk, heading drift, 1 % dropouts). Heatmaps come from
:mod:`imupose.synthetic.heatmap_sim` (the paper's SimpleBaseline failure statistics) when that
module exists; until it lands, a stand-in simulator defined here is used and the scripts
say so in their output. The stand-in: a sigma = 2 px Gaussian at the true 2D joint with
0.7 px localisation noise; with probability ``FALLBACK_FAILURE`` (per joint type, tripled
for occluded joints) the peak moves to the mirrored joint or to a random place, leaving a
0.3 ghost at the truth half of the time.
"""

from __future__ import annotations

import importlib.util

import numpy as np

from imupose.heatmaps import gaussian_heatmaps
from imupose.synthetic import scene as synthetic
from imupose.synthetic.splits import TEST_CLIPS

FALLBACK_FAILURE = {"hip": 0.03, "knee": 0.04, "ankle": 0.06, "shoulder": 0.04,
                    "elbow": 0.07, "wrist": 0.10}
FALLBACK_OTHER = 0.02


class _FallbackSim:
    """Stand-in for ``imupose.synthetic.heatmap_sim`` (same call as build_synthetic_dataset's)."""

    @staticmethod
    def simulate_heatmaps(points, visibility, size, skeleton, config=None, rng=None,
                          progress=False):
        rng = rng or np.random.default_rng(0)
        N, V, J, _ = points.shape
        rate = np.array([FALLBACK_FAILURE.get(skeleton.joint_type(j), FALLBACK_OTHER)
                         for j in range(J)])
        rate = np.where(visibility, rate, np.minimum(3 * rate, 0.5))  # (N, V, J)
        fail = rng.random((N, V, J)) < rate
        good = points + rng.normal(0, 0.7, points.shape)
        mirror = points[:, :, skeleton.mirror()] + rng.normal(0, 0.7, points.shape)
        W, H = size
        anywhere = rng.uniform(0, 1, points.shape) * np.array([W - 1, H - 1])
        to_mirror = (rng.random((N, V, J)) < 0.5) & (skeleton.mirror() != np.arange(J))
        wrong = np.where(to_mirror[..., None], mirror, anywhere)
        peak = np.where(fail[..., None], wrong, good)
        amp = np.where(fail, rng.uniform(0.5, 1.0, (N, V, J)), 1.0)
        ghost = fail & (rng.random((N, V, J)) < 0.5)
        hm = gaussian_heatmaps(peak, size, 2.0) * amp[..., None, None]
        hm = hm + gaussian_heatmaps(good, size, 2.0) * (0.3 * ghost)[..., None, None]
        return hm.astype(np.float32)


def heatmap_source() -> str:
    if importlib.util.find_spec("imupose.synthetic.heatmap_sim") is not None:
        return "imupose.synthetic.heatmap_sim (paper SN statistics)"
    return "stand-in simulator of benchmarks/psm_scene.py (heatmap_sim not landed yet)"


def build_scene(clips=TEST_CLIPS, step: int = 8, frames: int = 30, seed: int = 0,
                mocap_dir: str | None = None):
    """A :class:`~imupose.synthetic.scene.SyntheticDataset` of the test clips (``mocap_dir``:
    None = ``$IMUPOSE_MOCAP_DIR``, else the repository's ``data/mocap/cmu``)."""
    if importlib.util.find_spec("imupose.synthetic.heatmap_sim") is None:
        synthetic._heatmap_sim = lambda: _FallbackSim  # only in this benchmark process
    config = synthetic.SceneConfig(clips=tuple(clips), mocap_dir=mocap_dir, rig="h36m:S9",
                                   step=step, max_frames=frames, seed=seed)
    return synthetic.build_synthetic_dataset(config, progress=False)
