"""Small clean multi-view scenes with known poses (no files, nothing outside the repository)."""

from __future__ import annotations

import pytest

from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.camera_rigs import ring_rig
from imupose.synthetic.toy import clean_bundle, toy_poses


@pytest.fixture(scope="session")
def scene():
    poses = toy_poses(TOTALCAPTURE16, 3, seed=1)  # (3, 16, 3)
    return clean_bundle(TOTALCAPTURE16, poses, ring_rig(4))
