"""Bundles on disk for the command tests (generated, never read from outside the repository)."""

import numpy as np
import pytest

from imupose.formats.bundle import save_bundle
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.camera_rigs import h36m_cameras
from imupose.synthetic.toy import clean_bundle, toy_poses


@pytest.fixture(scope="session")
def clean_bundle_path(tmp_path_factory):
    """8 frames, the real Human3.6M S9 rig, 64x64 Gaussian heatmaps (sigma 2)."""
    poses = toy_poses(TOTALCAPTURE16, 8, seed=11)
    bundle = clean_bundle(TOTALCAPTURE16, poses, h36m_cameras("S9"), (64, 64), 2.0)
    path = tmp_path_factory.mktemp("bundles") / "clean.npz"
    save_bundle(path, bundle)
    return path


@pytest.fixture(scope="session")
def clean_arrays(clean_bundle_path):
    with np.load(clean_bundle_path) as f:
        return {k: f[k] for k in f.files}
