"""Training's synthetic scenes use the synthetic world's one rig parser and one motion
placement: the frames are bit for bit those of the placement training had before
(``_naive_from_clips``, kept here as the oracle)."""

from __future__ import annotations

import numpy as np
import pytest

from imupose.formats.bvh import load_motion
from imupose.geometry.camera import cameras_to_arrays
from imupose.imu.simulate import REALISTIC_NOISE, ImuNoiseConfig, simulate_imus
from imupose.skeleton import get_skeleton
from imupose.synthetic.camera_rigs import h36m_cameras
from imupose.synthetic.mocap import clip_file
from imupose.synthetic.rigs import make_rigs
from imupose.training.data import SyntheticScene


def _naive_from_clips(clips, rig_subjects, step, seed, imu_noise):
    """Training's own placement before it used imupose.synthetic.motion.place_motion."""
    rigs = [cameras_to_arrays(h36m_cameras(s)) for s in rig_subjects]
    rng = np.random.default_rng(seed)
    up = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # the clips are Y up
    joints, dirs, rig_idx = [], [], []
    for ci, clip in enumerate(clips):
        motion = load_motion(clip_file(clip, None))
        assert motion.up_axis == 1
        sk = get_skeleton(motion.skeleton)
        a = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(a), np.sin(a)
        Rw = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ up
        x = motion.joints @ Rw.T
        root = x[:, sk.root]
        x[..., :2] -= (root[:, :2].min(0) + root[:, :2].max(0)) / 2
        ankles = [sk.index(n) for n in ("lankle", "rankle")]
        x[..., 2] -= x[:, ankles, 2].min() - 80.0
        limbs = sk.imu_limb_indices
        d = x[:, limbs[:, 1]] - x[:, limbs[:, 0]]
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        noise = REALISTIC_NOISE if imu_noise else ImuNoiseConfig()
        bones = np.einsum("ij,fljk->flik", Rw, motion.bone_rotations)
        imu = simulate_imus(bones, d, motion.frame_time, noise, rng)
        joints.append(x[::step])
        dirs.append(imu.limb_dirs[::step])
        rig_idx.append(np.full(len(x[::step]), ci % len(rigs)))
    return np.concatenate(joints), np.concatenate(dirs), np.concatenate(rig_idx), rigs


@pytest.mark.parametrize("imu_noise", [True, False])
def test_scene_frames_are_those_of_the_old_placement(imu_noise):
    clips = ["002_03", "006_03", "005_03"]
    scene = SyntheticScene.from_clips(clips, None, "h36m:S1, S5", 4, None, 7, imu_noise)
    joints, dirs, rig_idx, rigs = _naive_from_clips(clips, ["S1", "S5"], 4, 7, imu_noise)
    np.testing.assert_array_equal(scene.joints, joints)
    np.testing.assert_array_equal(scene.limb_dirs, dirs)
    np.testing.assert_array_equal(scene.rig_index, rig_idx)
    assert len(scene.rigs) == 2
    for got, want in zip(scene.rigs, rigs):
        for k in ("K", "dist", "R", "t"):
            np.testing.assert_array_equal(got[k], want[k])


def test_training_rings_are_the_scene_builders_rings():
    scene = SyntheticScene.from_clips(["002_03"], None, "ring:3", 40, None, 0, False)
    want = cameras_to_arrays(make_rigs("ring:3")[0])
    for k in ("K", "R", "t"):
        np.testing.assert_array_equal(scene.rigs[0][k], want[k])


def test_the_cache_is_named_by_the_rigs_cameras_too():
    from dataclasses import replace

    from imupose.training.data import _cache_key

    scene = SyntheticScene.from_clips(["002_03"], None, "ring:3", 40, None, 0, False)
    moved = [dict(r, t=r["t"] + 1.0) for r in scene.rigs]
    key = _cache_key(scene, "ring:3", (64, 64), 0, True)
    assert key == _cache_key(scene, "ring:3", (64, 64), 0, True)
    assert key != _cache_key(replace(scene, rigs=moved), "ring:3", (64, 64), 0, True)
